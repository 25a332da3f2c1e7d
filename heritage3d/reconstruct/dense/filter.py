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

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np
from tqdm import tqdm

from ...core.colmap_io import read_array, read_views, write_array
from ...core.geometry import normals_from_depth
from ...core.workspace import Workspace
from ..config import ReconstructConfig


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
    agreeing depths (H, W) float32; 0 where the reference depth is invalid). Only the
    valid reference pixels are checked (a third of them on the benchmark scene), as flat
    float32 arrays; the projections are 3 x 3 homographies of pixel coordinates plus a
    parallax term, so no per-pixel ray array is built."""
    H, W = ref.depth.shape
    vi, ui = np.nonzero(ref.depth > 0)
    d = ref.depth[vi, ui].astype(np.float32)
    uv0 = np.stack([ui + 0.5, vi + 0.5]).astype(np.float32)  # COLMAP pixel coordinates (2, M)
    count = np.zeros(len(d), np.float32)
    total = d.copy()

    def project(G, g, depth, uv):
        """Pixels uv (2, M) at depths (M,) -> (u, v, z) of q = depth * G [u, v, 1] + g."""
        G, g = G.astype(np.float32), g.astype(np.float32)
        q = [depth * (G[i, 0] * uv[0] + G[i, 1] * uv[1] + G[i, 2]) + g[i] for i in range(3)]
        with np.errstate(divide="ignore", invalid="ignore"):
            return q[0] / q[2], q[1] / q[2], q[2]

    for nb in neighbors:
        R_rel = nb.R @ ref.R.T
        u, v, z = project(nb.K @ R_rel @ np.linalg.inv(ref.K), nb.K @ (nb.t - R_rel @ ref.t), d, uv0)
        # the neighbour's own depth at the pixel it lands in (0 outside)
        Hn, Wn = nb.depth.shape
        inside = (z > 0) & (u >= 0) & (u < Wn) & (v >= 0) & (v < Hn)
        dn = np.zeros_like(d)
        dn[inside] = nb.depth[v[inside].astype(np.intp), u[inside].astype(np.intp)]
        # ... and back into the reference
        ur, vr, zr = project(ref.K @ R_rel.T @ np.linalg.inv(nb.K), ref.K @ (ref.t - R_rel.T @ nb.t), dn,
                             np.stack([u, v]))
        with np.errstate(invalid="ignore"):
            good = (dn > 0) & (zr > 0) & ((ur - uv0[0]) ** 2 + (vr - uv0[1]) ** 2 < max_reproj_px ** 2)
            good &= np.abs(zr - d) < max_rel_depth * d
        count += good
        total += np.where(good, zr, 0.0)
    out_count, out_mean = np.zeros((H, W), np.float32), np.zeros((H, W), np.float32)
    out_count[vi, ui] = count
    out_mean[vi, ui] = total / (1 + count)
    return out_count, out_mean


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
    neighbourhood: mixed foreground/background pixels along depth edges. The
    neighbourhoods of the valid pixels only are gathered (M, 9) and sorted along rows."""
    if max_rel <= 0 or not (depth > 0).any():
        return depth
    pad = np.pad(np.where(depth > 0, depth, np.inf).astype(np.float32), 1, constant_values=np.inf)
    H, W = depth.shape
    vi, ui = np.nonzero(depth > 0)
    flat = (vi + 1) * (W + 2) + (ui + 1)  # index into the padded map
    offsets = np.array([di * (W + 2) + dj for di in (-1, 0, 1) for dj in (-1, 0, 1)])
    stack = np.sort(pad.reshape(-1)[flat[:, None] + offsets], 1)
    n = np.isfinite(stack).sum(1)  # invalid (inf) sort last: the median is at (n - 1) // 2
    med = stack[np.arange(len(n)), (n - 1) // 2]
    d = depth[vi, ui]
    out = np.zeros_like(depth, dtype=np.float32)
    keep = np.abs(d - med) <= max_rel * med
    out[vi[keep], ui[keep]] = d[keep]
    return out


def filter_view(ref: DepthView, neighbors: list[DepthView], cfg: ReconstructConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Filtered depth (H, W), normals (H, W, 3) and consistent-view count (H, W) of one view."""
    count, mean = consistency(ref, neighbors, cfg.max_reproj_px, cfg.max_rel_depth)
    depth = np.where(count >= cfg.min_consistent, mean, 0.0).astype(np.float32)
    depth = remove_flying(depth, cfg.flying_rel)
    depth = remove_speckles(depth, cfg.speckle_size, cfg.max_rel_depth)
    count = np.where(depth > 0, count, 0.0).astype(np.float32)
    return depth, normals_from_depth(depth, ref.K), count


def run_filter(cfg: ReconstructConfig, ws: Workspace, plan: dict[str, dict]) -> dict[str, float]:
    """Filter every view's photometric depth against its neighbours (``plan`` as for
    ``mvs.run_dense``; the filter may use more neighbours than the sweep) and write the
    geometric depth, normal and consistency maps. Returns name -> depth coverage
    (share of pixels with a kept depth). Views are filtered ``num_threads`` at a time
    (numpy and OpenCV release the GIL); all raw maps are read first (4 bytes a pixel)."""
    views = read_views(ws.sparse)
    names = sorted(plan)
    needed = sorted(set(names) | {n for p in plan.values() for n in p["filter_neighbors"]})
    maps = {n: DepthView(read_array(ws.raw_depth_map(n)), views[n].K, views[n].R,
                         views[n].t) for n in needed}

    def one(name: str) -> float:
        depth, normals, count = filter_view(maps[name], [maps[n] for n in plan[name]["filter_neighbors"]], cfg)
        for kind, arr in (("depth", depth), ("normal", normals), ("consistency", count)):
            write_array(arr, ws.stereo_map(kind, name))  # atomic itself: never nest it in atomic_file
        return float((depth > 0).mean())

    with ThreadPoolExecutor(cfg.threads) as pool:
        cov = list(tqdm(pool.map(one, names), total=len(names), desc="filter", unit="view", disable=None))
    return dict(zip(names, cov))
