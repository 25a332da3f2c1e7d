"""The segmentation stage's typed configs (no torch import: the CLI builds its options
from them at start-up): ``train``, ``segment`` (predict) and ``evaluate-seg``."""
from __future__ import annotations

from typing import Literal

from ..core.config import Config, setting
from ..core.errors import InputError
from .backbones import BACKBONES


ZOOM_HELP = ("A second pass over a window around the statue the first pass finds, whose detections replace "
             "the first's (parts are a few pixels across in a whole photo at the model's working size); default: "
             "when the model was trained with statue crops.")
HEAD_ZOOM_HELP = ("With the zoomed pass, a third over a window around the most confident face it finds, whose "
                  "faces replace those found there (a head a few pixels across looks like a face from behind too).")


class PredictConfig(Config, name="segment"):
    """Options of ``heritage3d segment`` (the segment stage of ``run``)."""

    score_threshold: float = setting(0.5, "instances.json keeps detections at least this confident.")
    prob_threshold: float = setting(0.05, "Detections at least this confident feed the probability maps.")
    mask_threshold: float = setting(0.5, "Soft-mask value that puts a pixel in an instance mask.")
    zoom: bool | None = setting(None, ZOOM_HELP)
    head_zoom: bool = setting(True, HEAD_ZOOM_HELP)
    batch_size: int = setting(4, "Images per inference batch.", rerun=False)
    device: str = setting("auto", "auto, cpu or cuda.", rerun=False)
    threads: int | None = setting(None, "Torch CPU threads (default: torch's).", rerun=False)
    labels: str | None = setting(None, "Refuse a model trained for another label schema (default: the "
                                       "checkpoint's schema).")
    sheet: bool = setting(False, "Also write OUT/contact_sheet.png: every preview on one page.", cli="flag")
    overwrite: bool = setting(False, "Replace a non-empty OUT.", cli="flag", rerun=False)

    def check(self):
        if self.batch_size < 1:
            raise InputError(f"batch_size must be at least 1, got {self.batch_size}")


class TrainConfig(Config, name="train"):
    """Options of ``heritage3d train`` (the model architecture included)."""

    backbone: Literal[tuple(BACKBONES)] = setting(
        "resnet50", "FPN backbone: EfficientNet-Lite (ImageNet weights packaged) or ResNet.")
    norm: Literal["frozen_bn", "gn"] = setting(
        "frozen_bn", "Backbone norm layers: frozen_bn (pretrained weights) or gn (GroupNorm, from scratch; "
                     "EfficientNet-Lite: frozen_bn only).")
    head_norm: Literal["gn", "none"] | None = setting(
        None, "FPN and mask-head norm (default: gn with --norm gn, none with frozen_bn); GroupNorm needs no "
              "batch statistics, so it suits small CPU batches.")
    trainable_layers: int = setting(3, "Backbone stages trained (0..5, 5 = all).")
    fpn_channels: int = setting(256, "FPN channels.")
    box_head_dim: int = setting(1024, "Box head width.")
    mask_head_channels: list[int] = setting([256, 256, 256, 256], "Mask head conv channels, one per layer.")
    anchor_sizes: list[int] = setting([32, 64, 128, 256, 512], "RPN anchor sizes in px, one per FPN level (5).")
    rpn_pre_nms_top_n_train: int = setting(2000, "RPN proposals before NMS, training.", cli=False)
    rpn_post_nms_top_n_train: int = setting(2000, "RPN proposals after NMS, training.", cli=False)
    rpn_pre_nms_top_n_test: int = setting(1000, "RPN proposals before NMS, inference.", cli=False)
    rpn_post_nms_top_n_test: int = setting(1000, "RPN proposals after NMS, inference.", cli=False)
    rpn_batch_size_per_image: int = setting(256, "RPN anchors sampled per image.", cli=False)
    box_batch_size_per_image: int = setting(512, "RoIs sampled per image for the box head.", cli=False)
    box_detections_per_img: int = setting(100, "Detections kept per image.", cli=False)
    box_context: float = setting(
        0.0, "> 0: the box head also sees a window this many times the box around it (the body beside a hand "
             "tells its side); 0: torchvision's plain box head.")
    image_size: int = setting(800, "Shorter image side the model works at.")
    max_size: int | None = setting(None, "Longer image side cap (default 5/3 x --image-size).")
    weights: str = setting(
        "none", "imagenet (backbone only: packaged for efficientnet_lite0/1/2, from torchvision for ResNets), "
                "default (fine-tune the default segmenter, its architecture included), coco (torchvision COCO "
                "Mask R-CNN, resnet50, needs internet), none (from scratch), or PATH to a heritage3d checkpoint.")
    labels: str | None = setting(None, "Label schema file (default: the bundled one).")
    epochs: int = setting(12, "Training epochs.")
    batch_size: int = setting(2, "Images per iteration.")
    optimizer: Literal["sgd", "adamw"] = setting("sgd", "Optimizer.")
    lr: float = setting(0.02, "Peak learning rate after warm-up.")
    momentum: float = setting(0.9, "SGD momentum.", cli=False)
    weight_decay: float = setting(1e-4, "Weight decay.", cli=False)
    schedule: Literal["cosine", "step", "constant"] = setting("cosine", "Learning-rate schedule after warm-up.",
                                                              cli=False)
    lr_steps: list[int] = setting([8, 11], "step schedule: epochs where the learning rate drops x0.1.", cli=False)
    warmup_iters: int = setting(200, "Linear warm-up iterations.", cli=False)
    clip_grad: float = setting(10.0, "Max gradient norm (0: no clipping).", cli=False)
    amp: bool = setting(True, "Mixed precision (CUDA only).", cli=False)
    hflip: float = setting(0.5, "Probability of a mirror flip (left/right labels swapped).", cli=False)
    statue_crop: float = setting(
        0.0, "Probability of training on a window around the statue (what segment's zoom pass sees).", cli=False)
    head_crop: float = setting(
        0.0, "Probability of training on a window around a face (what segment's head pass sees; "
        "with statue_crop, the two add up to at most 1).", cli=False)
    scale_jitter: list[float] | None = setting([0.75, 1.25], "Zoom range [min, max], or null.", cli=False)
    color_jitter: float = setting(0.3, "Brightness/contrast/saturation strength (hue a tenth of it).",
                                  cli=False)
    val_split: float = setting(0.2, "Share of training images held out when no validation file is given.")
    eval_every: int = setting(1, "COCO mAP every N epochs (and always after the last).", cli=False)
    keep_checkpoints: int = setting(2, "epoch_<NNN>.pth files kept.", cli=False)
    device: str = setting("auto", "auto, cpu or cuda.", rerun=False)
    workers: int = setting(0, "Data-loading worker processes.", rerun=False)
    threads: int | None = setting(None, "Torch CPU threads (default: torch's choice).", rerun=False)
    seed: int = setting(0, "Random seed.")
    resume: bool | str = setting(False, "Continue the run in --out from its checkpoint.pth (or a checkpoint "
                                        "path in a config file).", cli="flag")
    overwrite: bool = setting(False, "Replace an existing run in --out.", cli="flag", rerun=False)
    progress: bool = setting(True, "Progress bars (-q hides them).", cli=False, rerun=False)

    def check(self):
        for k in ("epochs", "batch_size", "image_size"):
            if getattr(self, k) < 1:
                raise InputError(f"{k} must be positive, got {getattr(self, k)}")
        if not self.lr > 0:
            raise InputError(f"lr must be positive, got {self.lr}")
        if not (0 <= self.statue_crop and 0 <= self.head_crop and self.statue_crop + self.head_crop <= 1):
            raise InputError(f"statue_crop and head_crop must be probabilities adding up to at most 1, got "
                             f"{self.statue_crop} and {self.head_crop}")


class EvaluateSegConfig(Config, name="evaluate-seg"):
    """Options of ``heritage3d evaluate-seg``."""

    batch_size: int = setting(4, "Images per inference batch.", rerun=False)
    device: str = setting("auto", "auto, cpu or cuda.", rerun=False)
    threads: int | None = setting(None, "Torch CPU threads (default: torch's).", rerun=False)
    labels: str | None = setting(None, "Label schema the model must have been trained for (default: the "
                                       "checkpoint's).")
    mask_threshold: float = setting(0.5, "Soft-mask value that puts a pixel in a mask.")
    zoom: bool | None = setting(None, ZOOM_HELP)
    head_zoom: bool = setting(True, HEAD_ZOOM_HELP)
