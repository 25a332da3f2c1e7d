"""Training augmentations acting on ``(image, target)`` together.

``image``: float32 tensor (3, H, W) in [0, 1]. ``target``: ``boxes`` (N, 4) float32
x1 y1 x2 y2 in pixel-edge coordinates (a mask whose last column is x=29 has x2 = 30),
``labels`` (N,) int64 contiguous model labels, ``masks`` (N, H, W) uint8. Geometric
transforms move the masks and recompute the boxes from them, so boxes stay exact.
"""
from __future__ import annotations

import random

import torch
import torch.nn.functional as F

from .config import TrainConfig


def boxes_from_masks(masks: torch.Tensor) -> torch.Tensor:
    """(N, H, W) masks -> (N, 4) float32 boxes x1 y1 x2 y2 (pixel edges); empty masks -> zeros."""
    n = masks.shape[0]
    boxes = torch.zeros((n, 4), dtype=torch.float32)
    if n == 0:
        return boxes
    cols = masks.any(dim=1)  # (N, W)
    rows = masks.any(dim=2)  # (N, H)
    for i in range(n):
        xs = torch.nonzero(cols[i]).flatten()
        ys = torch.nonzero(rows[i]).flatten()
        if len(xs):
            boxes[i] = torch.tensor([xs[0], ys[0], xs[-1] + 1, ys[-1] + 1], dtype=torch.float32)
    return boxes


def keep_nonempty(target: dict, min_pixels: int = 1) -> dict:
    """Drop instances whose mask has fewer than ``min_pixels`` pixels."""
    keep = target["masks"].flatten(1).sum(1) >= min_pixels if len(target["masks"]) else \
        torch.zeros(0, dtype=torch.bool)
    return {**target, **{k: target[k][keep] for k in ("boxes", "labels", "masks", "area", "iscrowd")
                         if k in target}}


class Compose:
    def __init__(self, transforms):
        self.transforms = list(transforms)

    def __call__(self, image, target):
        for t in self.transforms:
            image, target = t(image, target)
        return image, target


class RandomHorizontalFlip:
    """Mirror the photo; a statue's left hand becomes its right hand in the mirrored
    image, so mirrored labels are swapped (``mirror``: model label -> model label)."""

    def __init__(self, mirror: dict[int, int], p: float = 0.5):
        self.mirror = dict(mirror)
        self.p = p

    def __call__(self, image, target):
        if random.random() >= self.p:
            return image, target
        return hflip(image, target, self.mirror)


def hflip(image: torch.Tensor, target: dict, mirror: dict[int, int]):
    """Deterministic horizontal flip of image (3, H, W), masks, boxes; labels mapped by ``mirror``."""
    w = image.shape[-1]
    target = dict(target)
    if "boxes" in target:
        b = target["boxes"].clone()
        b[:, 0], b[:, 2] = w - target["boxes"][:, 2], w - target["boxes"][:, 0]
        target["boxes"] = b
    if "masks" in target:
        target["masks"] = target["masks"].flip(-1)
    if "labels" in target:
        # ignored instances carry negated labels (data.CocoSegmentation): mirror the label
        target["labels"] = torch.tensor([mirror.get(x, x) if x >= 0 else -mirror.get(-x, -x)
                                         for x in map(int, target["labels"])], dtype=torch.int64)
    return image.flip(-1), target


class RandomScale:
    """Zoom in or out by a factor in [lo, hi] keeping the canvas size: zooming in crops a
    random window, zooming out pastes the smaller photo at a random place on a grey canvas.
    (The model resizes every input to its ``min_size``, so only a zoom changes object scale.)"""

    def __init__(self, lo: float = 0.75, hi: float = 1.25, min_pixels: int = 4):
        self.lo, self.hi, self.min_pixels = lo, hi, min_pixels

    def __call__(self, image, target):
        s = random.uniform(self.lo, self.hi)
        _, h, w = image.shape
        nh, nw = max(1, round(h * s)), max(1, round(w * s))
        if (nh, nw) == (h, w):
            return image, target
        img = F.interpolate(image[None], size=(nh, nw), mode="bilinear", align_corners=False)[0]
        masks = target["masks"]
        if len(masks):
            masks = F.interpolate(masks[None].float(), size=(nh, nw), mode="nearest")[0].to(torch.uint8)
        else:
            masks = torch.zeros((0, nh, nw), dtype=torch.uint8)
        if s > 1:  # crop
            y0, x0 = random.randint(0, nh - h), random.randint(0, nw - w)
            img = img[:, y0:y0 + h, x0:x0 + w]
            masks = masks[:, y0:y0 + h, x0:x0 + w]
        else:  # paste on a canvas of the photo's mean colour
            y0, x0 = random.randint(0, h - nh), random.randint(0, w - nw)
            canvas = image.mean(dim=(1, 2), keepdim=True).expand(3, h, w).clone()
            canvas[:, y0:y0 + nh, x0:x0 + nw] = img
            img = canvas
            full = torch.zeros((masks.shape[0], h, w), dtype=torch.uint8)
            full[:, y0:y0 + nh, x0:x0 + nw] = masks
            masks = full
        target = {**target, "masks": masks.contiguous()}
        target["boxes"] = boxes_from_masks(target["masks"])
        target["area"] = target["masks"].flatten(1).sum(1).float()
        return img.contiguous(), keep_nonempty(target, self.min_pixels)


def crop(image: torch.Tensor, target: dict, window: tuple[int, int, int, int], min_pixels: int):
    """Image (3, H, W) and target cut to ``window`` (x0, y0, x1, y1) pixels; instances
    left with fewer than ``min_pixels`` pixels are dropped."""
    x0, y0, x1, y1 = window
    target = {**target, "masks": target["masks"][:, y0:y1, x0:x1].contiguous()}
    target["boxes"] = boxes_from_masks(target["masks"])
    target["area"] = target["masks"].flatten(1).sum(1).float()
    return image[:, y0:y1, x0:x1].contiguous(), keep_nonempty(target, min_pixels)


class RandomStatueCrop:
    """With probability ``p``, crop the photo to a window around the statue: its box grown
    by a random share in [lo, hi] of its size on each side (clipped to the photo). This is
    the view of ``segment``'s zoomed second pass, on which the parts are several times
    larger than in the whole photo. (That pass's window also takes in the plinth; these
    crops leave it out, which trained better: docs/notes/segment.md.)"""

    def __init__(self, statue_label: int, p: float = 0.5, lo: float = 0.05, hi: float = 0.35,
                 min_pixels: int = 4):
        self.statue_label, self.p, self.lo, self.hi, self.min_pixels = statue_label, p, lo, hi, min_pixels

    def __call__(self, image, target):
        statue = torch.nonzero(target["labels"] == self.statue_label).flatten()
        # p = 1 (inside OneOf, which has drawn already) draws nothing: the random stream of the
        # default recipe is the one it had before OneOf
        if not len(statue) or (self.p < 1 and random.random() >= self.p):
            return image, target
        x0, y0, x1, y1 = target["boxes"][statue[random.randrange(len(statue))]].tolist()
        _, h, w = image.shape
        grow = lambda size: random.uniform(self.lo, self.hi) * size  # noqa: E731
        bw, bh = x1 - x0, y1 - y0
        x0, x1 = max(0, int(x0 - grow(bw))), min(w, round(x1 + grow(bw)))
        y0, y1 = max(0, int(y0 - grow(bh))), min(h, round(y1 + grow(bh)))
        return crop(image, target, (x0, y0, x1, y1), self.min_pixels)


class RandomHeadCrop:
    """Crop the photo to a window around a random face: ``grow`` (drawn in [lo, hi]) x the
    face box's larger side tall, at least 1 / ``max_zoom`` of the photo, with the photo's
    aspect ratio, its centre jittered by a tenth of its size. This is the view of
    ``segment``'s head pass (:func:`heritage3d.segment.predict.head_window`, grow 2.5),
    where a face is several times larger than in the statue window; photos without a
    face are left as they are."""

    def __init__(self, face_label: int, lo: float = 2.0, hi: float = 3.5, max_zoom: float = 8.0,
                 min_pixels: int = 4):
        self.face_label, self.lo, self.hi, self.max_zoom, self.min_pixels = face_label, lo, hi, max_zoom, min_pixels

    def __call__(self, image, target):
        faces = torch.nonzero(target["labels"] == self.face_label).flatten()
        if not len(faces):
            return image, target
        x0, y0, x1, y1 = target["boxes"][faces[random.randrange(len(faces))]].tolist()
        _, h, w = image.shape
        wh = min(h, max(random.uniform(self.lo, self.hi) * max(x1 - x0, y1 - y0), h / self.max_zoom))
        ww = min(w, wh * w / h)
        cx = (x0 + x1) / 2 + random.uniform(-0.1, 0.1) * ww
        cy = (y0 + y1) / 2 + random.uniform(-0.1, 0.1) * wh
        wx0 = int(min(max(cx - ww / 2, 0), w - ww))
        wy0 = int(min(max(cy - wh / 2, 0), h - wh))
        wx1, wy1 = min(w, wx0 + max(1, round(ww))), min(h, wy0 + max(1, round(wh)))
        return crop(image, target, (wx0, wy0, wx1, wy1), self.min_pixels)


class OneOf:
    """Apply at most one of ``choices`` ((probability, transform) pairs, probabilities
    summing to at most 1): the statue and head windows are alternative views."""

    def __init__(self, choices):
        self.choices = [(float(p), t) for p, t in choices if p > 0]

    def __call__(self, image, target):
        u = random.random()
        for p, t in self.choices:
            if u < p:
                return t(image, target)
            u -= p
        return image, target


class ColorJitter:
    """Photometric jitter: brightness, contrast, saturation (factors 1 ± value) and hue (± value)."""

    def __init__(self, brightness=0.3, contrast=0.3, saturation=0.3, hue=0.03):
        self.b, self.c, self.s, self.h = brightness, contrast, saturation, hue

    def __call__(self, image, target):
        from torchvision.transforms.v2 import functional as TF

        ops = [(TF.adjust_brightness, self.b), (TF.adjust_contrast, self.c), (TF.adjust_saturation, self.s)]
        random.shuffle(ops)
        for op, v in ops:
            if v:
                image = op(image, random.uniform(1 - v, 1 + v))
        if self.h:
            image = TF.adjust_hue(image, random.uniform(-self.h, self.h))
        return image.clamp(0, 1), target


def build_transforms(cfg: TrainConfig, mirror: dict[int, int], statue_label: int | None = None,
                     face_label: int | None = None) -> Compose | None:
    """The training augmentations of ``cfg``: ``hflip`` (probability), ``statue_crop`` and
    ``head_crop`` (probabilities of one window or the other; they need the model labels
    ``statue_label`` and ``face_label``), ``scale_jitter`` ([lo, hi] or None) and
    ``color_jitter`` (strength or 0)."""
    ts = []
    if cfg.hflip:
        ts.append(RandomHorizontalFlip(mirror, cfg.hflip))
    windows = []
    if cfg.statue_crop and statue_label is not None:
        windows.append((cfg.statue_crop, RandomStatueCrop(statue_label, 1.0)))
    if cfg.head_crop and face_label is not None:
        windows.append((cfg.head_crop, RandomHeadCrop(face_label)))
    if windows:
        ts.append(OneOf(windows))
    if cfg.scale_jitter:
        lo, hi = cfg.scale_jitter
        ts.append(RandomScale(lo, hi))
    if cfg.color_jitter:
        v = cfg.color_jitter
        ts.append(ColorJitter(v, v, v, v / 10))
    return Compose(ts) if ts else None
