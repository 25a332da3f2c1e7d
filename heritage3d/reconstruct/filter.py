"""Depth-map filtering: geometric consistency across views, speckle and edge cleanup, normals.

A depth survives only where at least ``min_consistent`` neighbour views confirm
it (COLMAP's geom_consistency / the seed's depth-map merging): the reference
pixel, back-projected with its depth, lands in the neighbour at a pixel whose own
depth, back-projected and projected again, returns within ``max_reproj_px`` of the
start and within ``max_rel_depth`` of its depth. The kept depth is the mean of
the agreeing estimates. Conventions: COLMAP's; depth (H, W) float32 camera z,
0 = invalid; K (3, 3), world-to-camera R (3, 3), t (3,).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from ..colmap_io import read_array, read_views, write_array
from ..geometry import camera_rays
from ..io import atomic_file


@dataclass
class DepthView:
    """A view's depth map (H, W) float32 (0 = invalid) and pinhole camera."""
    depth: np.ndarray
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray


def consistency(ref: DepthView, neighbors: list[DepthView], max_reproj_px: float = 1.0,
                max_rel_depth: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """(count (H, W) float32 of neighbours confirming each reference depth, mean of the
    agreeing depths (H, W) float32; 0 where the reference depth is invalid)."""
    H, W = ref.depth.shape
    rows, cols = np.nonzero(ref.depth > 0)
    d = ref.depth[rows, cols].astype(np.float64)
    u0, v0 = cols + 0.5, rows + 0.5
    cam = np.stack([u0, v0, np.ones_like(u0)], 1) @ np.linalg.inv(ref.K).T * d[:, None]
    world = (cam - ref.t) @ ref.R
    count = np.zeros(len(d))
    total = d.copy()
    for nb in neighbors:
        h, w = nb.depth.shape
        pc = world @ nb.R.T + nb.t
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (pc @ nb.K.T)[:, :2] / z[:, None]
        ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        ok &= np.isfinite(uv).all(1)
        idx = np.nonzero(ok)[0]
        ui = uv[idx, 0].astype(int)
        vi = uv[idx, 1].astype(int)
        dn = nb.depth[vi, ui].astype(np.float64)
        has = dn > 0
        idx, dn, uvn = idx[has], dn[has], uv[idx[has]]
        # the neighbour's own surface point at that pixel, seen from the reference
        pn = np.concatenate([uvn, np.ones((len(idx), 1))], 1) @ np.linalg.inv(nb.K).T * dn[:, None]
        back = ((pn - nb.t) @ nb.R) @ ref.R.T + ref.t
        zr = back[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uvr = (back @ ref.K.T)[:, :2] / zr[:, None]
        err = np.hypot(uvr[:, 0] - u0[idx], uvr[:, 1] - v0[idx])
        good = (zr > 0) & (err < max_reproj_px) & (np.abs(zr - d[idx]) < max_rel_depth * d[idx])
        count[idx[good]] += 1
        total[idx[good]] += zr[good]
    cmap = np.zeros((H, W), np.float32)
    mean = np.zeros((H, W), np.float32)
    cmap[rows, cols] = count
    mean[rows, cols] = total / (1 + count)
    return cmap, mean


def remove_speckles(depth: np.ndarray, max_size: int, max_rel_diff: float = 0.01) -> np.ndarray:
    """Zero the connected regions (neighbours differing by < max_rel_diff in depth)
    smaller than max_size pixels. Works on log-depth in int16 units of 0.1 %."""
    if max_size <= 0 or not (depth > 0).any():
        return depth
    q = np.full(depth.shape, -32768, np.int16)
    valid = depth > 0
    q[valid] = np.clip(np.round(np.log(depth[valid]) * 1000), -32000, 32000).astype(np.int16)
    cv2.filterSpeckles(q, -32768, int(max_size), int(round(max_rel_diff * 1000)))
    return np.where(q == -32768, 0.0, depth).astype(np.float32)


def remove_flying(depth: np.ndarray, max_rel: float) -> np.ndarray:
    """Zero pixels more than max_rel (relative) off the median of their valid 3x3
    neighbourhood: mixed foreground/background pixels along depth edges."""
    if max_rel <= 0:
        return depth
    d = np.where(depth > 0, depth, np.nan)
    pad = np.pad(d, 1, constant_values=np.nan)
    H, W = d.shape
    stack = np.stack([pad[i:i + H, j:j + W] for i in range(3) for j in range(3)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN windows
        med = np.nanmedian(stack, 0)
    bad = np.abs(depth - med) > max_rel * med
    return np.where((depth > 0) & ~bad, depth, 0.0).astype(np.float32)


def normals_from_depth(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32 unit normals in the camera frame, facing the camera, from
    central differences of the back-projected depth (one-sided at gaps); 0 where
    the depth is invalid."""
    H, W = depth.shape
    P = camera_rays(K, W, H) * depth[..., None]
    valid = depth > 0
    Pn = np.where(valid[..., None], P, np.nan)

    def diff(axis: int) -> np.ndarray:
        fwd = np.roll(Pn, -1, axis) - Pn
        bwd = Pn - np.roll(Pn, 1, axis)
        out = np.where(np.isfinite(fwd), fwd, bwd)
        both = np.isfinite(fwd) & np.isfinite(bwd)
        return np.where(both, 0.5 * (fwd + bwd), out)

    n = np.cross(diff(1), diff(0))
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    ok = valid & np.isfinite(norm[..., 0]) & (norm[..., 0] > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / norm
    # fallback where the surface is a lone pixel: face the camera along the ray
    ray = P / np.maximum(np.linalg.norm(P, axis=-1, keepdims=True), 1e-12)
    n = np.where(ok[..., None], n, -ray)
    flip = (n * P).sum(-1) > 0
    n[flip] *= -1
    n[~valid] = 0
    return n.astype(np.float32)


def filter_view(ref: DepthView, neighbors: list[DepthView], conf: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Filtered depth (H, W), normals (H, W, 3) and consistent-view count (H, W) of one view."""
    count, mean = consistency(ref, neighbors, conf["max_reproj_px"], conf["max_rel_depth"])
    depth = np.where(count >= conf["min_consistent"], mean, 0.0).astype(np.float32)
    depth = remove_flying(depth, conf["flying_rel"])
    depth = remove_speckles(depth, conf["speckle_size"], conf["max_rel_depth"])
    count = np.where(depth > 0, count, 0.0).astype(np.float32)
    return depth, normals_from_depth(depth, ref.K), count


def run_filter(conf: dict, dense: Path, plan: dict[str, dict]) -> dict[str, float]:
    """Filter every view's photometric depth against its neighbours (``plan`` as for
    ``mvs.run_dense``; the filter may use more neighbours than the sweep) and write the
    geometric depth, normal and consistency maps. Returns name -> depth coverage
    (share of pixels with a kept depth)."""
    views = read_views(dense / "sparse")
    stereo = dense / "stereo"
    cache: dict[str, DepthView] = {}

    def load(name: str) -> DepthView:
        if name not in cache:
            v = views[name]
            cache[name] = DepthView(read_array(stereo / "depth_maps" / f"{name}.photometric.bin"), v.K, v.R, v.t)
        return cache[name]

    coverage = {}
    for name in tqdm(sorted(plan), desc="filter", unit="view", disable=None):
        nbs = [load(n) for n in plan[name]["filter_neighbors"]]
        depth, normals, count = filter_view(load(name), nbs, conf)
        for sub, arr in (("depth_maps", depth), ("normal_maps", normals), ("consistency_maps", count)):
            path = stereo / sub / f"{name}.geometric.bin"
            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_file(path) as tmp:
                write_array(arr, tmp)
        coverage[name] = float((depth > 0).mean())
    return coverage
