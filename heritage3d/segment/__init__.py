"""Segmentation stage: Mask R-CNN part masks and per-pixel class probabilities.

- ``train.main``: fine-tune / train on COCO-labelled photos (``heritage3d train``)
- ``predict.main``: per-view instances + probabilities for fusion (``heritage3d segment``)
- ``evaluate.main``: COCO bbox/segm mAP (``heritage3d evaluate-seg``)
"""
