"""Multi-view stereo on the CPU (or CUDA): coarse-to-fine plane sweep with NCC.

Why this method: it is a handful of vectorised tensor operations per depth
hypothesis (warp every source view, box-filtered NCC, keep the mean of the best
``best_k`` sources so that a view occluded at a pixel does not spoil it), so it
runs in torch on 2 CPU cores and unchanged on a GPU, and it uses all neighbour
views at once instead of pairwise rectified stereo. A sweep over inverse depth
at a coarse level (<= ``coarse_size`` px) finds the depth; each finer pyramid
level searches a shrinking interval around the upsampled estimate and a
parabola through the best three costs gives the sub-step depth.

Conventions: COLMAP's (world-to-camera R, t; pixel centres at +0.5; depth is
camera z). Images are (H, W) float32 grey in [0, 1]; K is (3, 3) for that size.
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import torch
import torch.nn.functional as F
from tqdm import tqdm

from ..colmap_io import read_views, write_array
from ..errors import InputError
from ..geometry import camera_rays
from ..io import atomic_file


@dataclass
class Frame:
    """One view at full dense resolution: grey image (H, W) float32 in [0, 1],
    pinhole K (3, 3), world-to-camera R (3, 3), t (3,)."""
    image: np.ndarray
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray

    def __post_init__(self):
        self._levels: dict = {}

    def level(self, bk: "Backend", w: int, h: int, win: int):
        """The locally normalised image (h, w) on the backend's device and its K (3, 3),
        cached because every view serves as a source of several reference views."""
        key = (w, h, win, bk.device, bk.cpu)
        if key not in self._levels:
            H, W = self.image.shape
            img = self.image if (w, h) == (W, H) else cv2.resize(self.image, (w, h), interpolation=cv2.INTER_AREA)
            norm = _normalise(bk, bk.asarray(img), win)
            self._levels[key] = (norm, np.diag([w / W, h / H, 1.0]) @ self.K)
        return self._levels[key]

    def release(self) -> None:
        self._levels.clear()


def select_neighbors(rec: pycolmap.Reconstruction, num: int, angle0: float = 12.0,
                     min_angle: float = 2.0) -> dict[int, list[int]]:
    """image_id -> up to ``num`` neighbour image_ids, ranked by a score summed over shared
    sparse points: a Gaussian in the triangulation angle peaking at ``angle0`` degrees
    (sigma 4 deg below, 16 deg above), zero under ``min_angle`` (no baseline)."""
    centers = {iid: img.projection_center() for iid, img in rec.images.items() if img.has_pose}
    score: dict[tuple[int, int], float] = {}
    for p in rec.points3D.values():
        ids = sorted({el.image_id for el in p.track.elements if el.image_id in centers})
        if len(ids) < 2:
            continue
        rays = np.array([centers[i] for i in ids]) - p.xyz
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        ang = np.degrees(np.arccos(np.clip(rays @ rays.T, -1, 1)))
        sigma = np.where(ang < angle0, 4.0, 16.0)
        w = np.exp(-((ang - angle0) ** 2) / (2 * sigma ** 2)) * (ang >= min_angle)
        a, b = np.triu_indices(len(ids), 1)
        for i, j, s in zip(a, b, w[a, b]):
            if s > 0:
                key = (ids[i], ids[j])
                score[key] = score.get(key, 0.0) + float(s)
    ranked: dict[int, list[tuple[float, int]]] = {iid: [] for iid in centers}
    for (i, j), s in score.items():
        ranked[i].append((s, j))
        ranked[j].append((s, i))
    return {iid: [j for _, j in sorted(r, reverse=True)[:num]] for iid, r in ranked.items()}


class Backend:
    """The few array primitives the sweep needs: numpy + OpenCV on the CPU (SIMD box
    filter and remap, several times faster there than torch's), torch on CUDA."""

    def __init__(self, device: str = "cpu", torch_ops: bool | None = None):
        self.device = device
        self.cpu = device == "cpu" if torch_ops is None else not torch_ops

    def asarray(self, a: np.ndarray):
        a = np.ascontiguousarray(a, np.float32)
        return a if self.cpu else torch.from_numpy(a).to(self.device)

    def numpy(self, a) -> np.ndarray:
        return a if self.cpu else a.cpu().numpy()

    def full(self, shape, value):
        return np.full(shape, value, np.float32) if self.cpu else torch.full(shape, value, device=self.device)

    def maximum(self, a, b):
        return np.maximum(a, b) if self.cpu else torch.maximum(a, b)

    def minimum(self, a, b):
        return np.minimum(a, b) if self.cpu else torch.minimum(a, b)

    def where(self, c, a, b):
        return np.where(c, a, b) if self.cpu else torch.where(c, a, b)

    def sqrt(self, a):
        return np.sqrt(np.maximum(a, 0)) if self.cpu else a.clamp_min(0).sqrt()

    def box(self, x, k: int):
        """Mean over k x k windows of every (H, W) slice of x (..., H, W)."""
        if self.cpu:
            a = x.reshape(-1, *x.shape[-2:])
            return np.stack([cv2.boxFilter(s, -1, (k, k), borderType=cv2.BORDER_REFLECT) for s in a]).reshape(x.shape)
        y = F.avg_pool2d(x.reshape(-1, 1, *x.shape[-2:]), k, stride=1, padding=k // 2, count_include_pad=False)
        return y.reshape(x.shape)

    def warp(self, img, u, v):
        """Bilinear samples (N, H, W) of img (h, w) at pixel coordinates u, v (N, H, W)
        (COLMAP convention, centres at +0.5); 0 outside the image."""
        if self.cpu:
            return np.stack([cv2.remap(img, a - 0.5, b - 0.5, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
                             for a, b in zip(u, v)])
        h, w = img.shape
        grid = torch.stack([u * (2.0 / w) - 1.0, v * (2.0 / h) - 1.0], -1)
        return F.grid_sample(img.expand(u.shape[0], 1, h, w), grid, mode="bilinear", padding_mode="zeros",
                             align_corners=False)[:, 0]

    def upsample(self, a, w: int, h: int):
        """(h0, w0) -> (h, w), bilinear."""
        if self.cpu:
            return cv2.resize(a, (w, h), interpolation=cv2.INTER_LINEAR)
        return F.interpolate(a[None, None], size=(h, w), mode="bilinear", align_corners=False)[0, 0]

    def take(self, values, idx):
        """values (N,) indexed by idx (H, W)."""
        return values[idx]


def _normalise(bk: Backend, img, k: int):
    """Image (H, W) minus its local mean over its local standard deviation (k x k windows):
    the mean over a window of the product of two such images approximates their NCC."""
    m = bk.box(img, k)
    sd = bk.sqrt(bk.box(img * img, k) - m * m)
    return (img - m) / (sd + 0.01)


class _Level:
    """Reference and source arrays at one pyramid level."""

    def __init__(self, bk: Backend, ref: Frame, srcs: list[Frame], w: int, h: int, win: int):
        self.bk, self.win, self.w, self.h = bk, win, w, h
        self.ref, K = ref.level(bk, w, h, win)
        rays = camera_rays(K, w, h).reshape(-1, 3).T
        self.srcs = []
        for s in srcs:
            img, Ks = s.level(bk, w, h, win)
            R_rel = s.R @ ref.R.T
            t_rel = s.t - R_rel @ ref.t
            A = (Ks @ R_rel @ rays).reshape(3, h, w)
            b = Ks @ t_rel
            self.srcs.append((bk.asarray(A), [float(x) for x in b], img))

    def cost(self, inv, best_k: int):
        """Aggregated NCC (N, H, W), higher is better, of inverse-depth hypotheses
        ``inv`` (N, H, W) or (N, 1, 1): mean over the best ``best_k`` sources."""
        bk = self.bk
        scores = []
        for A, b, img in self.srcs:
            z = bk.maximum(A[2] + b[2] * inv, 1e-6) if bk.cpu else (A[2] + b[2] * inv).clamp_min(1e-6)
            u = (A[0] + b[0] * inv) / z
            v = (A[1] + b[1] * inv) / z
            scores.append(bk.box(bk.warp(img, u, v) * self.ref, self.win))
        return _mean_best(bk, scores, min(best_k, len(scores)))


def _mean_best(bk: Backend, scores: list, k: int):
    """Elementwise mean of the k largest of the arrays (a small sorting network;
    much cheaper than a top-k over a stacked axis on the CPU)."""
    if k == len(scores):
        return sum(scores) / k
    top = [bk.full(scores[0].shape, -np.inf) for _ in range(k)]
    for x in scores:
        for j in range(k):
            hi = bk.maximum(top[j], x)
            x = bk.minimum(top[j], x)
            top[j] = hi
    return sum(top) / k


class _Best:
    """Running arg-max over hypothesis slices (H, W), keeping the costs of the
    hypotheses just before and after the best one for the sub-step parabola."""

    def __init__(self, bk: Backend, shape):
        self.bk = bk
        self.best = bk.full(shape, -np.inf)
        self.idx = bk.full(shape, 0)
        self.prev = bk.full(shape, -np.inf)
        self.next = bk.full(shape, -np.inf)
        self.last = None
        self.i = 0

    def add(self, cost) -> None:
        bk = self.bk
        for c in cost:
            if self.last is not None:
                self.next = bk.where(self.idx == self.i - 1, c, self.next)
            better = c > self.best
            self.best = bk.where(better, c, self.best)
            self.idx = bk.where(better, float(self.i), self.idx)
            if self.last is not None:
                self.prev = bk.where(better, self.last, self.prev)
            self.last = c
            self.i += 1

    def offset(self):
        """(index (H, W) as float, sub-step offset in [-0.5, 0.5]; 0 at the first/last hypothesis)."""
        interior = (self.idx > 0) & (self.idx < self.i - 1)
        prev = self.bk.where(interior, self.prev, self.best)
        nxt = self.bk.where(interior, self.next, self.best)
        return self.idx, _parabola(prev, self.best, nxt)


def _parabola(c_m, c_0, c_p):
    """Offset in [-0.5, 0.5] steps of the maximum of a parabola through three costs
    at -1, 0, +1 (0 where they are flat or not concave)."""
    den = c_m - 2 * c_0 + c_p
    ok = den < -1e-9
    off = 0.5 * (c_m - c_p) / (den * ok + (~ok) * -1.0)
    off = off * ok
    return off.clip(-0.5, 0.5) if isinstance(off, np.ndarray) else off.clamp(-0.5, 0.5)


def _chunks(n: int, pixels: int, budget: int = 3_000_000) -> int:
    return max(1, min(n, budget // max(pixels, 1)))


def estimate_depth(ref: Frame, srcs: list[Frame], near: float, far: float, conf: dict,
                   device: str = "cpu", torch_ops: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Depth (H, W) float32 z-depth (0 = no estimate) and NCC score (H, W) of ``ref``
    from its neighbour frames ``srcs``, searched in [near, far] (scene units).
    ``torch_ops`` forces the torch code path (the CUDA one) also on the CPU."""
    if not srcs:
        z = np.zeros(ref.image.shape, np.float32)
        return z, z.copy()
    H, W = ref.image.shape
    levels = [(W, H)]
    while max(levels[-1]) > conf["coarse_size"]:
        w, h = levels[-1]
        levels.append(((w + 1) // 2, (h + 1) // 2))
    levels = levels[::-1]
    win, best_k, D = int(conf["ncc_window"]), int(conf["best_k"]), int(conf["num_planes"])
    inv_near, inv_far = 1.0 / near, 1.0 / far
    step = (inv_near - inv_far) / (D - 1)

    bk = Backend(device, torch_ops)
    with torch.no_grad():
        w, h = levels[0]
        lv = _Level(bk, ref, srcs, w, h, win)
        planes = np.linspace(inv_far, inv_near, D).astype(np.float32)
        run = _Best(bk, (h, w))
        c = _chunks(D, h * w)
        for i in range(0, D, c):
            run.add(lv.cost(bk.asarray(planes[i:i + c, None, None]), best_k))
        idx, off = run.offset()
        inv = inv_far + (idx + off) * step
        score = run.best
        radius = conf["refine_radius"] * step
        n_hyp = int(conf["refine_hypotheses"])
        for w, h in levels[1:]:
            # median against sweep outliers, then bilinear upsampling in inverse depth
            inv = bk.upsample(bk.asarray(cv2.medianBlur(bk.numpy(inv).astype(np.float32), 3)), w, h)
            lv = _Level(bk, ref, srcs, w, h, win)
            offs = np.linspace(-radius, radius, n_hyp).astype(np.float32)
            run = _Best(bk, (h, w))
            c = _chunks(n_hyp, h * w)
            for i in range(0, n_hyp, c):
                run.add(lv.cost(inv[None] + bk.asarray(offs[i:i + c, None, None]), best_k))
            idx, off = run.offset()
            sub = 2 * radius / (n_hyp - 1)
            inv = inv - radius + (idx + off) * sub
            score = run.best
            radius = radius / 2
        inv = bk.numpy(inv)
        score = bk.numpy(score)
    ok = (inv >= inv_far) & (inv <= inv_near) & (score >= conf["min_ncc"])
    depth = np.where(ok, 1.0 / np.maximum(inv, 1e-12), 0.0).astype(np.float32)
    return depth, np.where(ok, score, 0.0).astype(np.float32)


def load_frame(path: Path, view) -> Frame:
    """Grey float32 frame of an undistorted image and its ``colmap_io.View``."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError(f"{path}: cannot read undistorted image")
    if img.shape != (view.height, view.width):
        raise InputError(f"{path}: size {img.shape[1]}x{img.shape[0]} does not match its camera "
                         f"{view.width}x{view.height}")
    return Frame(img.astype(np.float32) / 255.0, view.K, view.R, view.t)


def run_dense(conf: dict, dense: Path, plan: dict[str, dict], device: str) -> int:
    """Raw depth of every view in ``plan`` ({name: {"neighbors": [...], "near", "far"}})
    into ``dense/stereo/depth_maps/<name>.photometric.bin``; views whose file exists are
    skipped (resume). Returns the number of views computed."""
    views = read_views(dense / "sparse")
    cache: OrderedDict[str, Frame] = OrderedDict()
    keep = max(4 * int(conf["num_neighbors"]), 16)

    def frame(name: str) -> Frame:
        if name not in cache:
            cache[name] = load_frame(dense / "images" / name, views[name])
            while len(cache) > keep:
                cache.popitem(last=False)[1].release()
        cache.move_to_end(name)
        return cache[name]

    done = 0
    out_dir = dense / "stereo" / "depth_maps"
    todo = [n for n in sorted(plan) if not (out_dir / f"{n}.photometric.bin").exists()]
    for name in tqdm(todo, desc="depth", unit="view", disable=None):
        p = plan[name]
        srcs = [frame(n) for n in p["neighbors"]]
        depth, _ = estimate_depth(frame(name), srcs, p["near"], p["far"], conf, device)
        path = out_dir / f"{name}.photometric.bin"
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_file(path) as tmp:
            write_array(depth, tmp)
        done += 1
    return done
