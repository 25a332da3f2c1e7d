"""Statue masks of the photos for texturing: the segment stage's statue probability
(``SEG/probs/<stem>.npz``, 1 - background), or where it has none for a photo the model's
own labels rendered into it (``WS/model/views``), fitted to each photo's camera. Used at the
surface's silhouette only, where a mesh a little larger than the statue would
otherwise take sky, grass or another object's colour."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .. import logger
from ..core.labels import BACKGROUND, load_probs
from ..core.views import fit_to_view
from ..core.workspace import Workspace


MIN_STATUE_SHARE = 1e-3  # a mask with less of the photo than this found no statue there


def masks_folders(ws: Workspace, masks: str) -> list[Path]:
    """The folders to read statue masks from, in order of preference (``masks``: ``auto``
    = WS/segments when it has probabilities, then the model's label maps WS/model/views;
    ``off``: none; or one segments folder)."""
    from ..core.errors import InputError

    if masks == "off":
        return []
    if masks == "auto":
        return [f for f, ok in ((ws.segments, (ws.segments / "probs").is_dir()),
                                (ws.model / "views", (ws.model / "views").is_dir())) if ok]
    path = Path(masks)
    if not (path / "probs").is_dir():
        raise InputError(f"{path}: no probs/ folder (a segments folder of heritage3d segment)")
    return [path]


def statue_mask(folder: Path, photo, camera=None) -> np.ndarray | None:
    """(H, W) bool statue pixels of ``photo`` (a texture Photo, its view at the photo's
    size), warped from the original photo with its pycolmap ``camera`` when the photo
    is an undistorted view; None when its file is missing or it holds (almost) no statue
    pixel: a segmenter that missed the statue there says nothing about its outline,
    and would cut the whole outline band out of that photo. From a segments folder:
    background probability < 0.5 in ``probs/<stem>.npz``; from WS/model/views: the
    label map ``<stem>.png`` is not background (255)."""
    stem = Path(photo.name).stem
    if (folder / "probs").is_dir():
        path = folder / "probs" / f"{stem}.npz"
        if not path.exists():
            return None
        probs, ids = load_probs(path)
        if BACKGROUND not in ids:
            return None
        statue = 1.0 - probs[list(ids).index(BACKGROUND)]
    else:
        path = folder / f"{stem}.png"
        labels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.exists() else None
        if labels is None:
            return None
        statue = (labels != BACKGROUND).astype(np.float32)
    fitted = fit_to_view(statue[None].astype(np.float32), photo.view, camera, nearest=False, what=str(path))[0]
    mask = fitted >= 0.5
    return mask if mask.mean() >= MIN_STATUE_SHARE else None


def attach_masks(ws: Workspace, photos: list, masks: str) -> int:
    """Set ``photo.mask`` (H, W) bool of each photo from the first folder of
    :func:`masks_folders` that has one for it; returns how many photos got one."""
    from ..core.views import photo_cameras

    folders = masks_folders(ws, masks)
    if not folders:
        return 0
    cams = photo_cameras(ws)
    n = 0
    for ph in photos:
        ph.mask = next((m for f in folders if (m := statue_mask(f, ph, cams.get(ph.name))) is not None), None)
        n += ph.mask is not None
    where = " or ".join(str(f) for f in folders)
    logger.info("texture: statue masks of %d of %d photos from %s", n, len(photos), where)
    if n < len(photos):
        logger.warning("texture: %d of %d photos have no statue mask in %s, or one without the statue "
                       "(depth test only there)", len(photos) - n, len(photos), where)
    return n


def silhouette_background(hit: np.ndarray, mask: np.ndarray, band: int, edge: int = 2) -> np.ndarray:
    """(h, w) bool: pixels within ``band`` px of the surface's silhouette (inside or out
    of ``hit``, the surface's own coverage of the view) that the statue ``mask`` (H, W),
    less its outer ``edge`` px and resized to (h, w), calls background. The mask's own
    edge pixels mix statue and background colours in the photo; inside the surface,
    away from its outline, the mask is not trusted: a segmenter's holes there are not
    the background."""
    h, w = hit.shape
    m = mask.astype(np.uint8)
    if edge > 0:
        m = cv2.erode(m, np.ones((2 * edge + 1, 2 * edge + 1), np.uint8))
    m = cv2.resize(m, (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
    k = np.ones((2 * band + 1, 2 * band + 1), np.uint8)
    inner = cv2.erode(hit.astype(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    return ~inner & ~m
