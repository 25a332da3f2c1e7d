"""Dense stereo only where the statue is: each view's image windows and depth range
bounded by the statue's region (:func:`heritage3d.anatomy.statue.statue_region`, a stack
of vertical cylinders found from the sparse points and where the cameras look), so that
the buildings, cars and sky behind a statue cost no sweep. ``whole_scene`` keeps every
photo's whole frame and its sparse depth range.

Each cylinder's projection is bounded by the projections of its rims (a convex body in
front of the camera projects to the convex hull of its rims' projections; ``RIM_SAMPLES``
points per rim), widened by ``WINDOW_MARGIN`` of the image's longer side. The rows of the
image are then cut into ``ROW_CHUNKS`` runs, each with the columns that any cylinder
covers there (neighbouring runs that differ little are merged, each window costs seams):
a slim figure on a wide boulder gets a narrow window above a wide one. The
depth range is the region's z-range (z is linear, so the rims bound it too), within the
view's sparse range.
"""
from __future__ import annotations

import numpy as np

from ...anatomy.statue import statue_region

RIM_SAMPLES = 72
WINDOW_MARGIN = 0.02  # x the image's longer side: the rims are sampled, the statue may lean out
ROW_CHUNKS = 8  # windows per view at most; a window needs rows enough for the coarsest sweep level
MERGE_SHARE = 0.1  # x the image width: neighbouring runs whose columns differ less are one window
MIN_DEPTH_SHARE = 0.05  # a rim point nearer than this x the camera distance: the camera is in the region


def find_region(xyz: np.ndarray, views, share: float) -> dict | None:
    """The statue region (see module docstring) from sparse points (N, 3) and views
    (list of colmap_io.View), or None where the sparse points cannot bound it."""
    return statue_region(xyz, views, region=share)


def rim_points(region: dict, bottom: float, top: float, radius: float, offset=(0.0, 0.0, 0.0),
               n: int = RIM_SAMPLES) -> np.ndarray:
    """(2 n, 3) points on the bottom and top circles of one cylinder of the region (its
    axis ``offset`` (3,) from the region's centre)."""
    up = np.asarray(region["up"], float)
    a = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = radius * (np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b)
    c = np.asarray(region["centre"], float) + np.asarray(offset, float)
    return np.concatenate([c + ring + bottom * up, c + ring + top * up])


def view_bounds(region: dict, view, near: float, far: float) -> tuple[list[list[int]] | None, float, float]:
    """(windows [[x0, y0, x1, y1], ...] in px of the view's image, disjoint in rows, or
    None for the whole image; near, far z-depth) of one view (colmap_io.View) whose
    sparse depth range is [near, far]. The whole image and the sparse range where the
    camera stands in the region; no window where the region is out of view."""
    boxes, zs = [], []
    dist = float(np.linalg.norm(view.center - np.asarray(region["centre"], float)))
    pad = WINDOW_MARGIN * max(view.width, view.height)
    for bottom, top, radius, offset in region["bands"]:
        P = (rim_points(region, bottom, top, radius, offset) @ view.R.T) + view.t
        if P[:, 2].min() < MIN_DEPTH_SHARE * dist:
            return None, near, far
        uv = (P @ view.K.T)[:, :2] / P[:, 2:3]
        boxes.append(np.concatenate([uv.min(0) - pad, uv.max(0) + pad]))
        zs += [P[:, 2].min(), P[:, 2].max()]
    z0, z1 = float(min(zs)), float(max(zs))
    lo, hi = max(near, z0), min(far, z1)
    if hi <= lo:  # the sparse points of this view miss the region: trust the region's range
        lo, hi = z0, z1
    return _row_windows(np.array(boxes), view.width, view.height), lo, hi


def _row_windows(boxes: np.ndarray, w: int, h: int) -> list[list[int]]:
    """Boxes (K, 4) [x0, y0, x1, y1] (float px) -> up to ROW_CHUNKS windows, disjoint
    in rows, each spanning the columns that the boxes cover in its rows."""
    b = np.column_stack([np.clip(np.floor(boxes[:, 0]), 0, w), np.clip(np.floor(boxes[:, 1]), 0, h),
                         np.clip(np.ceil(boxes[:, 2]), 0, w), np.clip(np.ceil(boxes[:, 3]), 0, h)]).astype(int)
    b = b[(b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1])]
    if not len(b):
        return []
    y0, y1 = int(b[:, 1].min()), int(b[:, 3].max())
    edges = np.linspace(y0, y1, ROW_CHUNKS + 1).round().astype(int)
    out = []
    for a, e in zip(edges[:-1], edges[1:]):
        hit = b[(b[:, 1] < e) & (b[:, 3] > a)]
        if e <= a or not len(hit):
            continue
        x0, x1 = int(hit[:, 0].min()), int(hit[:, 2].max())
        last = out[-1] if out else None
        if last and last[3] == a and abs(last[0] - x0) + abs(last[2] - x1) < MERGE_SHARE * w:
            last[0], last[2], last[3] = min(last[0], x0), max(last[2], x1), int(e)  # one window, no seam
        else:
            out.append([x0, int(a), x1, int(e)])
    return out
