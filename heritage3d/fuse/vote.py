"""Occlusion-aware voting of the fused points in every view, the part/body decision,
the left/right mirror check and the mirror-pair channels of 3D sides."""
from __future__ import annotations

import numpy as np
from tqdm import tqdm

from ..anatomy.frame import mirror_pairs
from ..core.geometry import project
from ..core.labels import LabelSchema
from .config import FuseConfig
from .geometry import ViewData
from .sources import MaskSource, classes_of


def visible_in(vd: ViewData, points: np.ndarray, pts32: np.ndarray, normals: np.ndarray,
               cfg: FuseConfig, voxel: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which of the points (N, 3) (``pts32`` the same as float32) one view sees, and how well.

    A point is seen when it projects inside the image, in front of the camera, onto a
    valid depth pixel within max(depth_tolerance x z, 2 voxels) of its own depth (the
    occlusion test), facing the camera at a cosine >= min_cos (normals (N, 3); points
    without a normal weigh 0.5). Returns point indices (M,), weights (M,) and the flat
    pixel index (M,) row * width + col."""
    v = vd.view
    uv, z = project(pts32, v.K, v.R, v.t)
    idx = np.flatnonzero(z > 1e-6)
    zi = z[idx]
    col, row = np.floor(uv[idx]).astype(np.int64).T
    inside = (col >= 0) & (col < v.width) & (row >= 0) & (row < v.height)
    idx, zi, col, row = idx[inside], zi[inside], col[inside], row[inside]
    d = vd.depth[row, col]
    seen = (d > 0) & (np.abs(zi - d) < np.maximum(cfg.depth_tolerance * zi, 2 * voxel))
    idx, lin = idx[seen], row[seen] * v.width + col[seen]
    ray = v.center - points[idx]
    n = normals[idx]
    cos = (n * ray).sum(1) / np.maximum(np.linalg.norm(ray, axis=1), 1e-12)
    w = np.where(np.abs(n).sum(1) > 0, cos, 0.5)
    ok = w >= cfg.min_cos
    return idx[ok], w[ok].astype(np.float32), lin[ok]


def vote(points: np.ndarray, normals: np.ndarray, views: list[ViewData], source: MaskSource,
         n_classes: int, cfg: FuseConfig, voxel: float, pairs: list[tuple[int, int]] = ()):
    """Occlusion-aware voting of points (N, 3) with normals (N, 3) in every view.

    Returns acc (N, C) float32 weighted class votes, view_class (N, V) uint8:
    the class index each view's probabilities favour at the point (255 = not seen
    or the view has no masks), and view_pick (N, V) uint8: the class each view alone
    would give the point by the fused rule (:func:`decide` with ``part_share`` on the
    view's votes, mirror ``pairs`` merged), which names the views supporting a label."""
    N = len(points)
    acc = np.zeros((N, n_classes), np.float32)
    view_class = np.full((N, len(views)), 255, np.uint8)
    view_pick = np.full((N, len(views)), 255, np.uint8)
    pts32 = points.astype(np.float32)
    for vi, vd in enumerate(tqdm(views, desc="vote", unit="view", leave=False)):
        probs = source.probs(vd.view, vd.photo)
        if probs is None:
            continue
        idx, w, lin = visible_in(vd, points, pts32, normals, cfg, voxel)
        p = probs.reshape(len(probs), -1)[:, lin].T  # (M, C)
        acc[idx] += w[:, None] * p
        view_class[idx, vi] = p.argmax(1)
        view_pick[idx, vi] = decide(merge_pairs(p, pairs), cfg.part_share)
    return acc, view_class, view_pick


def decide(acc: np.ndarray, part_share: float) -> np.ndarray:
    """Class index (N,) of each point from its weighted votes acc (N, C), channels
    background, body, parts: the argmax, except that a body winner takes its best part
    when that part has at least ``part_share`` of the part + body votes.

    A view that misses a part votes body there, and segmenters (and annotators) miss
    parts far more often than they invent them, so a part needs only a minority against
    body (measured in benchmarks/fuse.py)."""
    cls = acc.argmax(1)
    if part_share >= 0.5 or acc.shape[1] < 3:
        return cls
    best = 2 + acc[:, 2:].argmax(1)
    votes = acc[np.arange(len(acc)), best]
    promote = (cls == 1) & (votes > 0) & (votes >= part_share * (votes + acc[:, 1]))
    cls[promote] = best[promote]
    return cls


def mirror_permutation(schema: LabelSchema) -> np.ndarray:
    """(C,) channel index of each fusion class's mirror partner (left <-> right)."""
    classes = classes_of(schema)
    where = {int(c): i for i, c in enumerate(classes)}
    mm = schema.mirror_map()
    return np.array([where.get(mm.get(int(c), int(c)), i) for i, c in enumerate(classes)])


def swapped_views(view_class: np.ndarray, consensus: np.ndarray, perm: np.ndarray,
                  min_points: int = 20, ratio: float = 2.0) -> list[int]:
    """Views whose left/right labels agree with the consensus (N,) much better mirrored:
    among the points where the view (view_class (N, V)) and the consensus both say a
    mirrored class, mirrored agreement > ratio x direct agreement."""
    mirrored = perm != np.arange(len(perm))
    out = []
    for v in range(view_class.shape[1]):
        vc = view_class[:, v]
        m = (vc != 255) & mirrored[np.minimum(vc, len(perm) - 1)] & mirrored[consensus]
        own = int((vc[m] == consensus[m]).sum())
        mirror = int((perm[vc[m]] == consensus[m]).sum())
        if own + mirror >= min_points and mirror > ratio * own:
            out.append(v)
    return out


def unswap(acc, view_class, points, normals, views, source, perm, cfg: FuseConfig, voxel, swapped,
           view_pick=None) -> None:
    """Replace, in place, the votes of the `swapped` views by their mirrored votes."""
    pts32 = points.astype(np.float32)
    for vi in swapped:
        probs = source.probs(views[vi].view, views[vi].photo)
        idx, w, lin = visible_in(views[vi], points, pts32, normals, cfg, voxel)
        p = probs.reshape(len(probs), -1)[:, lin].T
        acc[idx] += w[:, None] * (p[:, perm] - p)
        view_class[idx, vi] = perm[view_class[idx, vi]]
        if view_pick is not None:
            view_pick[idx, vi] = perm[view_pick[idx, vi]]


def sides_mode(cfg: FuseConfig, schema: LabelSchema) -> str:
    """``3d`` or ``2d``: the configured mode, else 3d when the schema has mirror pairs."""
    return cfg.sides or ("3d" if mirror_pairs(schema) else "2d")


def pair_channels(schema: LabelSchema) -> list[tuple[int, int]]:
    """(left, right) fusion channel indices of the schema's mirror pairs."""
    where = {int(c): i for i, c in enumerate(classes_of(schema))}
    return [(where[a], where[b]) for a, b in mirror_pairs(schema)]


def merge_pairs(acc: np.ndarray, pairs: list[tuple[int, int]]) -> np.ndarray:
    """Votes (N, C) with each mirror pair's right channel added into its left one (and
    zeroed): the side-free part vote that 3D sides start from."""
    out = acc.copy()
    for a, b in pairs:
        out[:, a] += out[:, b]
        out[:, b] = 0
    return out
