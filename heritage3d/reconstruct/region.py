"""Dense stereo only where the statue is: each view's image window and depth range
bounded by the statue's region (:func:`heritage3d.anatomy.statue.statue_region`, a
vertical cylinder found from the sparse points and where the cameras look), so that the
buildings, cars and sky behind a statue cost no sweep. ``whole_scene`` keeps every
photo's whole frame and its sparse depth range.

The window is the bounding box of the cylinder's projection (the projection of a convex
body in front of the camera is the convex hull of its rims' projections; ``RIM_SAMPLES``
points per rim) widened by ``WINDOW_MARGIN`` of the image's longer side; the depth range
is the cylinder's z-range (z is linear, so the rims bound it too), within the view's
sparse range.
"""
from __future__ import annotations

import numpy as np

from ..anatomy.statue import statue_region

RIM_SAMPLES = 72
WINDOW_MARGIN = 0.03  # x the image's longer side: the rims are sampled, the statue may lean out
MIN_DEPTH_SHARE = 0.05  # a rim point nearer than this x the camera distance: the camera is in the region


def find_region(xyz: np.ndarray, views, share: float) -> dict | None:
    """The statue region (see module docstring) from sparse points (N, 3) and views
    (list of colmap_io.View), or None where the sparse points cannot bound it."""
    return statue_region(xyz, views, region=share)


def rim_points(region: dict, n: int = RIM_SAMPLES) -> np.ndarray:
    """(2 n, 3) points on the bottom and top circles of the region's cylinder."""
    up = np.asarray(region["up"], float)
    a = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = region["radius"] * (np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b)
    c = np.asarray(region["centre"], float)
    return np.concatenate([c + ring + region["bottom"] * up, c + ring + region["top"] * up])


def view_bounds(region: dict, view, near: float, far: float) -> tuple[list[int] | None, float, float]:
    """(window [x0, y0, x1, y1] in px of the view's image, or None for the whole image;
    near, far z-depth) of one view (colmap_io.View) whose sparse depth range is
    [near, far]. The whole image and the sparse range where the camera stands in the
    region, and an empty window (x1 = x0) where the region is out of view."""
    P = (rim_points(region) @ view.R.T) + view.t
    dist = float(np.linalg.norm(view.center - np.asarray(region["centre"], float)))
    if P[:, 2].min() < MIN_DEPTH_SHARE * dist:
        return None, near, far
    uv = (P @ view.K.T)[:, :2] / P[:, 2:3]
    pad = WINDOW_MARGIN * max(view.width, view.height)
    x0, y0 = np.floor(uv.min(0) - pad).astype(int)
    x1, y1 = np.ceil(uv.max(0) + pad).astype(int)
    x0, x1 = int(np.clip(x0, 0, view.width)), int(np.clip(x1, 0, view.width))
    y0, y1 = int(np.clip(y0, 0, view.height)), int(np.clip(y1, 0, view.height))
    z0, z1 = float(P[:, 2].min()), float(P[:, 2].max())
    lo, hi = max(near, z0), min(far, z1)
    if hi <= lo:  # the sparse points of this view miss the region: trust the region's range
        lo, hi = z0, z1
    if x1 <= x0 or y1 <= y0:
        return [x0, y0, x0, y0], lo, hi
    return [x0, y0, x1, y1], lo, hi
