"""Per-pixel maps of the original photos brought onto the workspace's undistorted views.

Reconstruct undistorts the photos into pinhole views (``WS/images``, ``WS/sparse``) and
keeps the photos' own cameras, distortion included, in ``WS/sparse`` (the distorted
model). Masks and label maps made on the photos are warped the same way here, so the
fuse, anatomy and evaluate stages all see them exactly where the depth maps are.
"""
from __future__ import annotations

import cv2
import numpy as np

from .colmap_io import View
from .errors import InputError
from .geometry import camera_rays
from .workspace import Workspace

_MAPS: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def photo_cameras(ws: Workspace) -> dict:
    """image name -> pycolmap camera of the original photo, from ``WS/sparse`` (the
    reconstruct stage's distorted model) when it is there, else {}."""
    import pycolmap

    path = ws.sfm
    if not (path / "images.bin").exists():
        return {}
    rec = pycolmap.Reconstruction(str(path))
    return {img.name: rec.cameras[img.camera_id] for img in rec.images.values()}


def undistort_map(cam, view: View) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap maps (H, W) float32: for each pixel of the pinhole view, where its ray
    lands in the photo of pycolmap camera `cam` (integer = pixel centre)."""
    key = (int(cam.model.value), tuple(np.asarray(cam.params).round(9)), cam.width, cam.height,
           tuple(view.K.ravel().round(9)), view.width, view.height)
    if key not in _MAPS:
        rays = camera_rays(view.K, view.width, view.height).reshape(-1, 3)
        uv = np.asarray(cam.img_from_cam(rays, check_cheirality=False)) - 0.5
        _MAPS.clear()  # one camera at a time is the usual case; keeps memory bounded
        _MAPS[key] = tuple(uv[:, i].reshape(view.height, view.width).astype(np.float32) for i in (0, 1))
    return _MAPS[key]


def fit_to_view(a: np.ndarray, view: View, cam=None, nearest: bool = True, what: str = "masks",
                fill: float = 0) -> np.ndarray:
    """Per-pixel maps of an original photo (C, h, w) -> the workspace view (C, H, W).

    When the photo's pycolmap camera `cam` is known and has the maps' size, they are
    warped exactly like reconstruct undistorted the photo (each view pixel's ray
    projected through the photo's camera, distortion included; pixels outside the
    photo get `fill`); otherwise they are resized when only the resolution differs,
    and a different aspect ratio is an InputError naming `what`."""
    if a.ndim != 3:
        raise ValueError(f"fit_to_view: maps must be (C, h, w), got {a.shape}")
    h, w = a.shape[1:]
    if (w, h) == (view.width, view.height):
        return a
    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    if cam is not None and (cam.width, cam.height) == (w, h):
        mx, my = undistort_map(cam, view)
        return np.stack([cv2.remap(c, mx, my, interp, borderMode=cv2.BORDER_CONSTANT, borderValue=fill)
                         for c in a])
    if abs(w / h - view.width / view.height) > 0.01:
        raise InputError(f"{what}: mask size {w}x{h} does not match image {view.name} "
                         f"({view.width}x{view.height})")
    return np.stack([cv2.resize(c, (view.width, view.height), interpolation=interp) for c in a])
