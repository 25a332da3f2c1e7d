"""Reading and writing COLMAP models and dense arrays.

Models go through pycolmap; dense arrays (depth/normal maps) use COLMAP's own
binary format: an ASCII header ``width&height&channels&`` followed by float32
values row by row, the channels of a pixel interleaved — byte-for-byte what
pycolmap's ``DepthMap.write``/``NormalMap.write`` produce (checked by a test).
(Single-channel depth maps are identical in COLMAP 3.x's planar layout.)
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from .errors import InputError
from .io import atomic_file
from .geometry import intrinsics


@dataclass
class View:
    """One registered image: pinhole K (3,3), world-to-camera R (3,3), t (3,), size."""
    name: str
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    @property
    def center(self) -> np.ndarray:
        return -self.R.T @ self.t


def write_model(path: Path, views: list[View], points: np.ndarray | None = None,
                colors: np.ndarray | None = None) -> Path:
    """Write a binary COLMAP model of pinhole views (one camera per distinct K/size)
    and optional 3D points (N, 3) with colours (N, 3) uint8 (no tracks)."""
    rec = pycolmap.Reconstruction()
    cam_ids: dict[tuple, int] = {}
    for image_id, v in enumerate(views, start=1):
        key = (v.width, v.height, *np.round(v.K[[0, 1, 0, 1], [0, 1, 2, 2]], 9))
        if key not in cam_ids:
            cam = pycolmap.Camera(model="PINHOLE", width=v.width, height=v.height,
                                  params=list(key[2:]), camera_id=len(cam_ids) + 1)
            rec.add_camera_with_trivial_rig(cam)
            cam_ids[key] = cam.camera_id
        img = pycolmap.Image(name=v.name, camera_id=cam_ids[key], image_id=image_id)
        pose = pycolmap.Rigid3d(np.hstack([v.R, v.t[:, None]]))
        rec.add_image_with_trivial_frame(img, pose)
    if points is not None:
        colors = np.zeros_like(points, np.uint8) if colors is None else colors
        for p, c in zip(points, colors):
            rec.add_point3D(p, pycolmap.Track(), c)
    path.mkdir(parents=True, exist_ok=True)
    rec.write(str(path))
    return path


def camera_matrix(cam: pycolmap.Camera) -> np.ndarray:
    return np.asarray(cam.calibration_matrix(), float)


def read_views(path: Path) -> dict[str, View]:
    """name -> View for every registered image of a COLMAP model folder."""
    if not (Path(path) / "images.bin").exists() and not (Path(path) / "images.txt").exists():
        raise InputError(f"{path}: not a COLMAP model (no images.bin)")
    try:
        rec = pycolmap.Reconstruction(str(path))
    except (RuntimeError, ValueError, OSError) as exc:  # pycolmap's reader on a short or foreign file
        raise InputError(f"{path}: not a readable COLMAP model ({str(exc).strip().splitlines()[-1][:120]})") from None
    out = {}
    for img in rec.images.values():
        if not img.has_pose:
            continue
        cam = rec.cameras[img.camera_id]
        M = img.cam_from_world().matrix()
        out[img.name] = View(img.name, camera_matrix(cam), M[:, :3].copy(), M[:, 3].copy(),
                             cam.width, cam.height)
    return out


def pinhole_view(name: str, fx, fy, cx, cy, R, t, width, height) -> View:
    return View(name, intrinsics(fx, fy, cx, cy), np.asarray(R, float), np.asarray(t, float),
                int(width), int(height))


def write_array(array: np.ndarray, path: Path) -> Path:
    """Write (H, W) or (H, W, C) float32 in COLMAP's dense array format."""
    a = np.asarray(array, np.float32)
    a = a[..., None] if a.ndim == 2 else a
    h, w, c = a.shape
    with atomic_file(path) as tmp, open(tmp, "wb") as f:  # a killed writer leaves no short map behind
        f.write(f"{w}&{h}&{c}&".encode())
        f.write(np.ascontiguousarray(a).tobytes())
    return path


def read_array(path: Path) -> np.ndarray:
    """Read a COLMAP dense array -> (H, W) float32 for one channel, else (H, W, C)."""
    data = Path(path).read_bytes()
    fields, pos = [], 0
    try:
        for _ in range(3):
            end = data.index(b"&", pos, pos + 16)
            fields.append(int(data[pos:end]))
            pos = end + 1
        w, h, c = fields
        a = np.frombuffer(data, np.float32, count=w * h * c, offset=pos).reshape(h, w, c)
    except ValueError:
        raise InputError(f"{path}: not a COLMAP dense array, or truncated ({len(data)} bytes)") from None
    return a[..., 0].copy() if c == 1 else a.copy()
