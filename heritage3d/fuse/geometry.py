"""Per-view geometry for fusion: filtered depth, normals, colours and world points."""
from __future__ import annotations

import cv2
import numpy as np

from ..core.colmap_io import View, read_array
from ..core.errors import InputError
from ..core.geometry import normals_from_depth, pixels_to_points
from ..core.workspace import Workspace


class ViewData:
    """Depth (H, W) float32 (0 invalid, consistency-filtered), normals and colours of one
    view; ``photo``: the pycolmap camera of its original photo (None: the view is the photo)."""

    def __init__(self, ws: Workspace, view: View, min_consistency: int, photo=None):
        self.view, self.ws, self.photo = view, ws, photo
        path = ws.depth_map(view.name)
        if not path.exists():
            raise InputError(f"{path}: missing depth map (run reconstruct first)")
        d = read_array(path)
        if d.shape != (view.height, view.width):
            raise InputError(f"{path}: depth map is {d.shape[1]}x{d.shape[0]}, "
                             f"camera {view.name} is {view.width}x{view.height}")
        d = np.where(np.isfinite(d) & (d > 0), d, 0).astype(np.float32)
        cpath = ws.consistency_map(view.name)
        if cpath.exists() and min_consistency > 0:
            d[read_array(cpath) < min_consistency] = 0
        self.depth = d

    def normals_world(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """World-frame unit normals (M, 3) at pixels (rows (M,), cols (M,)): the normal
        map's, else estimated from the depth map (:func:`heritage3d.core.geometry.normals_from_depth`)."""
        path = self.ws.normal_map(self.view.name)
        if path.exists():
            n = read_array(path)[rows, cols].astype(np.float64)
        else:
            # radius 1 and no normal across 5 % jumps: a wider window blanks small parts, and
            # normals averaged across silhouettes make false ground planes for the statue frame
            n = normals_from_depth(self.depth, self.view.K, radius=1, max_jump=0.05)[rows, cols]
            n = n.astype(np.float64)
        return n @ self.view.R  # camera -> world: R^T n, row-vector form

    def colors(self) -> np.ndarray:
        img = cv2.imread(str(self.ws.images / self.view.name), cv2.IMREAD_COLOR)
        if img is None:
            return np.full((self.view.height, self.view.width, 3), 128, np.uint8)
        if img.shape[:2] != (self.view.height, self.view.width):
            img = cv2.resize(img, (self.view.width, self.view.height), interpolation=cv2.INTER_AREA)
        return img[..., ::-1]


def points_of(vd: ViewData, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """World points (M, 3) float64 of depth pixels (rows (M,), cols (M,)) of one view."""
    v = vd.view
    return pixels_to_points(rows, cols, vd.depth[rows, cols], v.K, v.R, v.t)


def auto_voxel(views: list[ViewData], factor: float) -> float:
    """`factor` x the median footprint of one pixel (median depth / focal length)."""
    fp = [np.median(vd.depth[vd.depth > 0]) / vd.view.K[0, 0] for vd in views if (vd.depth > 0).any()]
    if not fp:
        raise InputError("every depth map is empty (run reconstruct first)")
    return float(factor * np.median(fp))
