"""COCO instance annotations: label maps -> RLE instances, and back."""
from __future__ import annotations

import numpy as np
from pycocotools import mask as mask_utils

from .. import __version__
from .labels import LabelSchema


def encode_mask(mask: np.ndarray) -> dict:
    """(H, W) bool -> COCO RLE with ``counts`` as str (JSON-serialisable)."""
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    rle["counts"] = rle["counts"].decode("ascii")
    return rle


def decode_mask(segmentation, height: int, width: int) -> np.ndarray:
    """COCO segmentation (RLE, uncompressed RLE or polygons) -> (H, W) bool."""
    if isinstance(segmentation, list):  # polygons
        rles = mask_utils.frPyObjects(segmentation, height, width)
        rle = mask_utils.merge(rles)
    elif isinstance(segmentation.get("counts"), list):  # uncompressed RLE
        rle = mask_utils.frPyObjects(segmentation, height, width)
    else:
        rle = dict(segmentation)
        if isinstance(rle["counts"], str):
            rle["counts"] = rle["counts"].encode("ascii")
    return mask_utils.decode(rle).astype(bool)


def part_masks(labels: np.ndarray, schema: LabelSchema) -> list[tuple[int, np.ndarray]]:
    """(category id, (H, W) bool) of every part of a label map (H, W), then the whole statue
    (every pixel that is not background nor a part outside the statue, such as a plinth)."""
    return [*((p.id, labels == p.id) for p in schema.parts), (schema.statue.id, schema.statue_mask(labels))]


def image_annotations(labels: np.ndarray, image_id: int, schema: LabelSchema, first_id: int = 1) -> list[dict]:
    """One instance per part present in the label map (H, W) uint8, plus one `statue`
    instance for the whole object (every pixel that is not background nor a part outside
    the statue, such as a plinth)."""
    anns = []
    for cat, m in part_masks(labels, schema):
        if not m.any():
            continue
        rle = encode_mask(m)
        anns.append({"id": first_id + len(anns), "image_id": image_id, "category_id": cat,
                     "segmentation": rle, "area": int(m.sum()),
                     "bbox": [float(x) for x in mask_utils.toBbox(rle)], "iscrowd": 0})
    return anns


def coco_dataset(images: list[dict], annotations: list[dict], schema: LabelSchema) -> dict:
    return {"info": {"description": "heritage3d", "version": __version__},
            "images": images, "annotations": annotations, "categories": schema.categories()}
