"""The voxel merge of fusion: back-projected depth pixels -> one point per voxel, with
the views each point came from as a bit set (np.packbits order)."""
from __future__ import annotations

import numpy as np
from tqdm import tqdm

from ..core.errors import InputError
from .config import FuseConfig
from .geometry import ViewData, points_of
from .sources import MaskSource


_OFF = 1 << 20


def voxel_keys(points: np.ndarray, size: float) -> np.ndarray:
    """(M, 3) -> (M,) int64 keys of voxels of edge `size` (21 bits per axis)."""
    ijk = np.floor(points / size).astype(np.int64) + _OFF
    if (ijk < 0).any() or (ijk >= 2 * _OFF).any():
        raise InputError(f"points span more than {2 * _OFF} voxels of {size:g}; raise voxel_size")
    return (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]


def _reduce(keys: np.ndarray, sums: dict[str, np.ndarray], ors: dict[str, np.ndarray]):
    """Merge rows with equal keys: add the `sums`, bitwise-or the `ors`."""
    if len(keys) == 0:  # reduceat cannot take an empty input
        return keys, sums, ors
    order = np.argsort(keys, kind="stable")
    k = keys[order]
    starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
    out_s = {n: np.add.reduceat(a[order], starts, axis=0) for n, a in sums.items()}
    out_o = {n: np.bitwise_or.reduceat(a[order], starts, axis=0) for n, a in ors.items()}
    return k[starts], out_s, out_o


class VoxelCloud:
    """Running voxel merge: position/normal/colour sums, pixel counts, source-view bits."""

    def __init__(self, n_views: int):
        self.nbytes = (n_views + 7) // 8
        self.keys = np.zeros(0, np.int64)
        self.sums = {"xyz": np.zeros((0, 3)), "nrm": np.zeros((0, 3)), "rgb": np.zeros((0, 3)),
                     "n": np.zeros(0, np.int64)}
        self.ors = {"src": np.zeros((0, self.nbytes), np.uint8)}

    def add(self, keys, xyz, nrm, rgb, view_index: int | np.ndarray):
        src = np.zeros((len(keys), self.nbytes), np.uint8)
        vi = np.broadcast_to(np.asarray(view_index), (len(keys),))
        src[np.arange(len(keys)), vi // 8] = (1 << (7 - vi % 8)).astype(np.uint8)  # np.packbits order
        self.keys = np.concatenate([self.keys, keys])
        new = {"xyz": xyz, "nrm": nrm, "rgb": rgb.astype(np.float64), "n": np.ones(len(keys), np.int64)}
        self.sums = {k: np.concatenate([self.sums[k], new[k]]) for k in self.sums}
        self.ors = {"src": np.concatenate([self.ors["src"], src])}

    def compact(self):
        self.keys, self.sums, self.ors = _reduce(self.keys, self.sums, self.ors)

    def result(self) -> dict[str, np.ndarray]:
        self.compact()
        n = self.sums["n"][:, None]
        nrm = self.sums["nrm"]
        nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        return {"xyz": self.sums["xyz"] / n, "normal": nrm,
                "rgb": np.clip(self.sums["rgb"] / n + 0.5, 0, 255).astype(np.uint8),
                "pixels": self.sums["n"], "sources": self.ors["src"]}


def candidate_pixels(vd: ViewData, probs: np.ndarray):
    """rows, cols and best class index of the view's valid depth pixels that its own
    probabilities do not call background (channel 0)."""
    hard = probs.argmax(0)
    rows, cols = np.nonzero((vd.depth > 0) & (hard != 0))
    return rows, cols, hard[rows, cols]


def accumulate(cfg: FuseConfig, views: list[ViewData], source: MaskSource, voxel: float,
               naive: bool) -> tuple[dict[int, "VoxelCloud"], list[str]]:
    """Voxel clouds of the views' candidate pixels: {0: cloud} for vote, {class: cloud}
    for naive (one voxel grid per label: the per-label union), and the names of
    the views without masks. ``voxel`` is the voxel edge in scene units."""
    clouds: dict[int, VoxelCloud] = {}
    missing = []
    for start in tqdm(range(0, len(views), cfg.view_chunk), desc=f"fuse ({cfg.method})",
                      unit="chunk", leave=False):
        for vi in range(start, min(start + cfg.view_chunk, len(views))):
            vd = views[vi]
            probs = source.probs(vd.view, vd.photo)
            if probs is None:
                missing.append(vd.view.name)
                continue
            rows, cols, cls = candidate_pixels(vd, probs)
            xyz = points_of(vd, rows, cols)
            nrm, rgb = vd.normals_world(rows, cols), vd.colors()[rows, cols]
            for c in (np.unique(cls) if naive else [0]):
                sel = cls == c if naive else slice(None)
                cloud = clouds.setdefault(int(c), VoxelCloud(len(views)))
                cloud.add(voxel_keys(xyz[sel], voxel), xyz[sel], nrm[sel], rgb[sel], vi)
        for cloud in clouds.values():  # bounds memory to one chunk of raw pixels
            cloud.compact()
    return clouds, missing
