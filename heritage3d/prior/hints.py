"""Where the figure should be in each view, once SfM has run: the figure's centre
triangulated from the views where the prior found it, its height from their scale, the
world's up from the cameras (the statue frame's rule, :func:`..anatomy.frame.camera_up`),
all projected back into every view as a crop (:class:`Roi`).

Views whose own figure disagrees with that crop (a passer-by, a figure read upside
down) and views where none was found are searched again inside it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..anatomy.frame import camera_up
from ..core.colmap_io import View
from ..core.geometry import project
from .blaze import Pose, Roi, aligned_roi


@dataclass
class FigureFrame:
    """The figure in the world: centre (3,), unit up (3,), height (scene units)."""

    center: np.ndarray
    up: np.ndarray
    height: float


def _ray(v: View, uv: np.ndarray) -> np.ndarray:
    d = v.R.T @ np.linalg.solve(v.K, [uv[0], uv[1], 1.0])
    return d / np.linalg.norm(d)


def triangulate(centers: np.ndarray, dirs: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The point (3,) nearest, in weighted least squares, to the rays centres (N, 3) + s dirs (N, 3)."""
    A, b = np.zeros((3, 3)), np.zeros(3)
    for c, d, w in zip(centers, dirs, weights):
        P = np.eye(3) - np.outer(d, d)
        A += w * P
        b += w * P @ c
    return np.linalg.lstsq(A, b, rcond=None)[0]


def figure_frame(views: dict[str, View], poses: dict[str, Pose], min_views: int = 3) -> FigureFrame | None:
    """The figure's frame from the hip centres and sizes of ``poses`` (by view name),
    outlying views dropped (twice, at 3 x the median miss); None with fewer than
    ``min_views`` agreeing views."""
    names = [n for n in poses if n in views]
    if len(names) < min_views:
        return None
    centers = np.stack([views[n].center for n in names])
    dirs = np.stack([_ray(views[n], poses[n].landmarks[33]) for n in names])
    keep = np.ones(len(names), bool)
    for _ in range(3):
        x = triangulate(centers[keep], dirs[keep], np.ones(keep.sum()))
        miss = np.linalg.norm(np.cross(x - centers, dirs), axis=1)
        keep = miss <= 3 * max(np.median(miss[keep]), 1e-9)
        if keep.sum() < min_views:
            return None
    heights = []
    for n in np.array(names)[keep]:
        v, p = views[n], poses[n]
        z = (v.R @ x + v.t)[2]
        px = 2 * np.linalg.norm(p.landmarks[34] - p.landmarks[33])  # full-body circle diameter
        heights.append(px / v.K[0, 0] * z)
    return FigureFrame(x, camera_up([views[n] for n in names])[0], float(np.median(heights)))


def hint(view: View, frame: FigureFrame, scale: float = 1.25) -> Roi | None:
    """The figure's crop in ``view``: centred on its projected centre, up along the
    projected up, ``scale`` x its projected height wide; None when it is behind the camera."""
    pts = np.stack([frame.center, frame.center + frame.up * frame.height / 2])
    uv, z = project(pts.astype(np.float64), view.K, view.R, view.t)
    if (z <= 0).any():
        return None
    size = 2 * scale * np.linalg.norm(uv[1] - uv[0])
    return aligned_roi(uv[0], uv[1], size)


def agrees(pose: Pose, roi: Roi, max_shift: float = 0.2, max_turn: float = np.pi / 6) -> bool:
    """Whether a figure found alone matches the SfM crop: its hip centre within
    ``max_shift`` x the crop of the crop's centre, its up within ``max_turn``."""
    shift = np.linalg.norm(pose.landmarks[33] - [roi.cx, roi.cy]) / roi.size
    turn = abs((pose.next_roi().rotation - roi.rotation + np.pi) % (2 * np.pi) - np.pi)
    return shift <= max_shift and turn <= max_turn
