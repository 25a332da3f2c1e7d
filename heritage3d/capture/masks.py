"""The statue mask of each image, from a segmentation folder or a folder of masks, and
COLMAP keypoint masks made from it (Matuzevičius & Serackis 2022's "feature point selection").

Accepted sources (``kind="auto"`` tells them apart):

- ``seg``: a segment-stage folder with ``probs/<stem>.npz`` (read by
  :func:`heritage3d.core.labels.load_probs`: the channel whose ``label_ids`` entry is 255
  is the background); statue = background probability < 0.5.
- ``labels``: label maps ``<stem>.png`` or ``<image name>.png`` as ``heritage3d synth``
  writes them (part id, 0 body, 255 not statue); statue = value != 255.
- ``binary``: masks of the same names with 0 = background, anything else = statue.

A folder of PNGs is ``labels`` when any of its first 20 files holds values that are
neither a subset of {0, 255} nor of {0, 1} (part ids), else ``binary``; label maps
showing only the body (0) and background (255) need ``kind="labels"``.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from .. import logger
from ..core.errors import InputError
from ..core.io import IMAGE_EXTS, atomic_dir, image_names
from ..core.labels import BACKGROUND, load_probs

KINDS = ("auto", "seg", "labels", "binary")


class MaskSource:
    """Statue masks by image name from a folder (see the module doc for the kinds)."""

    def __init__(self, path: Path, kind: str = "auto"):
        self.path = Path(path)
        if kind not in KINDS:
            raise InputError(f"mask kind must be one of {', '.join(KINDS)}, got {kind!r}")
        if not self.path.is_dir():
            raise InputError(f"{self.path}: mask folder not found")
        if kind == "auto":
            kind = "seg" if (self.path / "probs").is_dir() else self._guess_png_kind()
        self.kind = kind

    def _guess_png_kind(self) -> str:
        files = sorted(self.path.glob("*.png"))
        if not files:
            raise InputError(f"{self.path}: no probs/ folder and no .png masks")
        for f in files[:20]:
            m = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
            values = set(np.unique(m).tolist()) if m is not None else set()
            if not (values <= {0, 255} or values <= {0, 1}):
                return "labels"
        return "binary"

    def _file(self, name: str) -> Path | None:
        stem = Path(name).stem
        cands = [self.path / "probs" / f"{stem}.npz"] if self.kind == "seg" else \
            [self.path / f"{stem}.png", self.path / f"{name}.png"]
        return next((c for c in cands if c.is_file()), None)

    def get(self, name: str, shape: tuple[int, int] | None = None) -> np.ndarray | None:
        """(H, W) bool statue mask of image ``name`` (resized to ``shape`` = (H, W) when
        given), or None when the source has no mask for it."""
        f = self._file(name)
        if f is None:
            return None
        if self.kind == "seg":
            probs, ids = load_probs(f)
            bg = np.flatnonzero(ids == BACKGROUND)
            if len(bg) != 1:
                raise InputError(f"{f}: label_ids {ids.tolist()} must hold the background {BACKGROUND} once")
            mask = probs[bg[0]] < 0.5
        else:
            m = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
            if m is None:
                raise InputError(f"{f}: unreadable mask image")
            mask = m != BACKGROUND if self.kind == "labels" else m > 0
        if shape is not None and mask.shape != tuple(shape):
            mask = cv2.resize(mask.astype(np.uint8), (shape[1], shape[0]),
                              interpolation=cv2.INTER_NEAREST) > 0
        return mask


def mask_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """Bounding box (x0, y0, x1, y1), exclusive end, of a bool mask (H, W); None if empty."""
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    if not len(rows):
        return None
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


def border_contact(mask: np.ndarray) -> float:
    """How much of the statue is cut by the image border, 0..1: the largest, over the
    four sides, share of the statue box's extent along that side where the mask
    (H, W) bool touches the border. 0 when the statue is wholly inside."""
    box = mask_box(mask)
    if box is None:
        return 0.0
    x0, y0, x1, y1 = box
    w, h = x1 - x0, y1 - y0
    return float(max(mask[0].sum() / w, mask[-1].sum() / w, mask[:, 0].sum() / h, mask[:, -1].sum() / h))


def dilate(mask: np.ndarray, px: int) -> np.ndarray:
    """Bool mask (H, W) grown by ``px`` pixels (disc structuring element)."""
    if px <= 0:
        return mask.copy()
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1, 2 * px + 1))
    return cv2.dilate(mask.astype(np.uint8), k) > 0


def keypoint_mask(mask: np.ndarray, dilate_px: int, shape: str = "mask") -> np.ndarray:
    """(H, W) uint8 COLMAP keypoint mask (255 keep, 0 ignore) from a statue mask (H, W)
    bool: the mask grown by ``dilate_px``, or (``shape="box"``, Matuzevičius & Serackis 2022's
    bounding-box selection) its bounding box grown by ``dilate_px``."""
    if shape == "box":
        keep = np.zeros_like(mask)
        box = mask_box(mask)
        if box is not None:
            x0, y0, x1, y1 = box
            H, W = mask.shape
            keep[max(0, y0 - dilate_px):min(H, y1 + dilate_px), max(0, x0 - dilate_px):min(W, x1 + dilate_px)] = True
    elif shape == "mask":
        keep = dilate(mask, dilate_px)
    else:
        raise InputError(f"keypoint mask shape must be mask or box, got {shape!r}")
    return keep.astype(np.uint8) * 255


DEFAULT_MARGIN = 0.2  # of the image's longer side; see dilate_px below


def statue_masks(source: Path, out_dir: Path, dilate_px: int | None = None, images: Path | None = None,
                 kind: str = "auto", overwrite: bool = False, shape: str = "mask") -> Path:
    """Write COLMAP keypoint masks ``out_dir/<image name>.png`` (255 keep, 0 ignore) of the
    statue, dilated by ``dilate_px`` pixels, from a seg / labels / binary ``source``
    (``shape="box"``: the statue's bounding box grown by ``dilate_px`` instead).
    ``dilate_px=None`` takes 20 % of each image's longer side: a tight margin leaves SfM
    too few keypoints and the poses suffer (docs/notes/segment.md).

    With ``images`` (the folder SfM will read) there is one mask per image there, named
    after it and sized like it; images without a statue mask get none (all keypoints
    kept, logged). Without ``images`` the source's own masks are converted and named
    ``<stem>.jpg.png``. Returns ``out_dir``."""
    src = MaskSource(source, kind)
    logger.info("statue masks: %s (%s) %s grown by %s -> %s", source, src.kind, shape,
                f"{dilate_px} px" if dilate_px is not None else f"{DEFAULT_MARGIN:.0%} of the image size", out_dir)
    if images is not None:
        names = image_names(images)
        if not names:
            raise InputError(f"{images}: no images")
    else:
        files = sorted((Path(source) / "probs").glob("*.npz")) if src.kind == "seg" \
            else sorted(Path(source).glob("*.png"))
        names = [f.stem if Path(f.stem).suffix.lower() in IMAGE_EXTS else f.stem + ".jpg" for f in files]
    missing = 0
    with atomic_dir(out_dir, overwrite) as tmp:
        for name in tqdm(names, desc="masks", unit="image", leave=False):
            size = None
            if images is not None:
                im = cv2.imread(str(Path(images) / name), cv2.IMREAD_GRAYSCALE)
                if im is None:
                    raise InputError(f"{Path(images) / name}: unreadable image")
                size = im.shape
            mask = src.get(name, size)
            if mask is None:
                missing += 1
                continue
            margin = dilate_px if dilate_px is not None else round(DEFAULT_MARGIN * max(mask.shape))
            cv2.imwrite(str(tmp / f"{name}.png"), keypoint_mask(mask, margin, shape))
    if missing:
        logger.warning("statue masks: %d of %d images have no mask in %s; their keypoints are all kept",
                       missing, len(names), source)
    return Path(out_dir)
