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

import contextlib
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

import cv2
import numpy as np
import pycolmap
from tqdm import tqdm

from ...core.colmap_io import read_views, write_array
from ...core.errors import InputError
from ...core.workspace import Workspace
from ..config import ReconstructConfig
from .sweep import parabola, sweep_strip, top_k_sum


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

    def level(self, w: int, h: int, win: int, device: str | None = None):
        """The locally normalised image (h, w) float32 (numpy, or a torch tensor on
        ``device``) and its K (3, 3), cached because every view serves as a source of
        several reference views."""
        key = (w, h, win, device)
        if key not in self._levels:
            H, W = self.image.shape
            if (w, h, win, None) in self._levels:
                norm, K = self._levels[(w, h, win, None)]
            else:
                img = self.image if (w, h) == (W, H) else cv2.resize(self.image, (w, h), interpolation=cv2.INTER_AREA)
                norm, K = _normalise(img, win), np.diag([w / W, h / H, 1.0]) @ self.K
            if device is not None:
                import torch
                norm = torch.from_numpy(norm).to(device)
            self._levels[key] = (norm, K)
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


def _normalise(img: np.ndarray, k: int) -> np.ndarray:
    """Image (H, W) float32 minus its local mean over its local standard deviation (k x k
    windows): the mean over a window of the product of two such images approximates their NCC."""
    box = lambda a: cv2.boxFilter(a, -1, (k, k), borderType=cv2.BORDER_REFLECT)
    m = box(img)
    sd = np.sqrt(np.maximum(box(img * img) - m * m, 0))
    return (img - m) / (sd + 0.01)


def _halve(size: tuple[int, int], k: int) -> tuple[int, int]:
    """(w, h) halved ``k`` times, rounding up: the sizes of the sweep's pyramid levels."""
    w, h = size
    for _ in range(k):
        w, h = (w + 1) // 2, (h + 1) // 2
    return w, h


def _halvings(full: tuple[int, int], level: tuple[int, int]) -> int:
    """How many halvings of ``full`` (w, h) give ``level``: a source is warped at the
    reference's level of its own pyramid (the reference may be a window of its photo)."""
    k = 0
    while _halve(full, k) != tuple(level) and max(_halve(full, k)) > 1:
        k += 1
    return k


def _source_maps(ref: Frame, srcs: list[Frame], w: int, h: int, win: int, device=None):
    """The reference's normalised image (h, w) and, per source, (normalised image (h, w),
    M (3, 3), b (3,)) such that reference pixel (x, y) at inverse depth rho lands on the
    homogeneous source point M [x, y, 1] + rho b. Both pixel coordinates are array
    indices (pixel centres at integers), so that the +0.5 of COLMAP's convention is folded
    into M and b once instead of into every warp."""
    ref_img, K = ref.level(w, h, win, device)
    to_colmap = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1]])
    to_index = np.array([[1, 0, -0.5], [0, 1, -0.5], [0, 0, 1]])
    k = _halvings(ref.image.shape[::-1], (w, h))
    out = []
    for s in srcs:
        img, Ks = s.level(*_halve(s.image.shape[::-1], k), win, device)
        R_rel = s.R @ ref.R.T
        t_rel = s.t - R_rel @ ref.t
        out.append((img, to_index @ Ks @ R_rel @ np.linalg.inv(K) @ to_colmap, to_index @ Ks @ t_rel))
    return ref_img, out


def _strips(h: int, w: int, threads: int, pixels: int = 16_000) -> list[tuple[int, int]]:
    """Row ranges of about ``pixels`` pixels (the working set of a strip then fits a core's
    L2 cache), at least one per thread."""
    n = max(threads, -(-h * w // pixels))
    edges = np.linspace(0, h, min(n, h) + 1).round().astype(int)
    return list(zip(edges[:-1], edges[1:]))


def _sweep_cpu(ref: Frame, srcs: list[Frame], w: int, h: int, win: int, hyps: np.ndarray,
               inv0: np.ndarray | None, best_k: int, threads: int):
    """:func:`sweep_strip` over all strips of the level, ``threads`` strips at a time
    (numpy and OpenCV release the GIL; OpenCV's own threads are off meanwhile, against
    oversubscription). -> (index, offset, cost), each (h, w) float32."""
    ref_img, maps = _source_maps(ref, srcs, w, h, win)
    out = [np.empty((h, w), np.float32) for _ in range(3)]

    def one(rows):
        for o, r in zip(out, sweep_strip(ref_img, maps, rows, win, hyps, inv0, best_k)):
            o[rows[0]:rows[1]] = r

    cv_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        if threads == 1:
            list(map(one, _strips(h, w, 1)))
        else:
            with ThreadPoolExecutor(threads) as pool:
                list(pool.map(one, _strips(h, w, threads)))
    finally:
        cv2.setNumThreads(cv_threads)
    return tuple(out)


def _sweep_torch(ref: Frame, srcs: list[Frame], w: int, h: int, win: int, hyps: np.ndarray,
                 inv0: np.ndarray | None, best_k: int, device: str, budget: int = 3_000_000):
    """The same sweep as :func:`_sweep_cpu` in torch on whole images (CUDA; on the CPU only
    to test it), hypotheses in chunks of about ``budget`` pixels."""
    import torch
    import torch.nn.functional as F

    ref_img, maps = _source_maps(ref, srcs, w, h, win, device)
    t = lambda a: torch.as_tensor(np.asarray(a, np.float32), device=device)
    xs, ys = t(np.arange(w))[None, None], t(np.arange(h))[None, :, None]
    base = t(0.0 if inv0 is None else inv0)
    k = min(best_k, len(maps))
    costs = []
    c = max(1, min(len(hyps), budget // (h * w)))
    for i in range(0, len(hyps), c):
        inv = base + t(hyps[i:i + c])[:, None, None]  # (N, h, w) or (N, 1, 1)
        scores = []
        for img, M, b in maps:
            q = [M[j, 0] * xs + M[j, 1] * ys + M[j, 2] + float(b[j]) * inv for j in range(3)]
            z = q[2].clamp_min(1e-6)
            u, v = q[0] / z, q[1] / z
            grid = torch.stack([(u + 0.5) * (2.0 / w) - 1.0, (v + 0.5) * (2.0 / h) - 1.0], -1)
            grid = grid.expand(len(inv), h, w, 2)
            warped = F.grid_sample(img.expand(len(inv), 1, h, w), grid, mode="bilinear",
                                   padding_mode="zeros", align_corners=False)
            prod = warped * ref_img
            scores.append(F.avg_pool2d(prod, win, stride=1, padding=win // 2, count_include_pad=False)[:, 0])
        costs.append(top_k_sum(scores, k, torch.minimum, torch.maximum) / k)
    cost = torch.cat(costs)  # (N, h, w)
    best, idx = cost.max(0)
    n = len(hyps)
    at = lambda j: cost.gather(0, j.clamp(0, n - 1)[None])[0]
    interior = (idx > 0) & (idx < n - 1)
    off = parabola(torch.where(interior, at(idx - 1), best), best, torch.where(interior, at(idx + 1), best))
    return tuple(a.float().cpu().numpy() for a in (idx, off, best))


def _no_grad(use_torch: bool):
    """torch.no_grad() for the torch sweep; nothing for the CPU one, which does not import
    torch (a worker process of run_dense then starts several times faster)."""
    if use_torch:
        import torch
        return torch.no_grad()
    return contextlib.nullcontext()


def estimate_depth(ref: Frame, srcs: list[Frame], near: float, far: float, cfg: ReconstructConfig,
                   device: str = "cpu", torch_ops: bool | None = None,
                   pyramid_of: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Depth (H, W) float32 z-depth (0 = no estimate) and NCC score (H, W) of ``ref``
    from its neighbour frames ``srcs``, searched in [near, far] (scene units).
    ``torch_ops`` forces the torch code path (the CUDA one) also on the CPU;
    ``pyramid_of`` (W, H): the pyramid has as many levels as that image's would (a
    window of a photo is swept at the photo's scales, not coarser ones)."""
    if not srcs:
        z = np.zeros(ref.image.shape, np.float32)
        return z, z.copy()
    H, W = ref.image.shape
    levels, size = [(W, H)], pyramid_of or (W, H)
    while max(size) > cfg.coarse_size:
        w, h = levels[-1]
        levels.append(((w + 1) // 2, (h + 1) // 2))
        size = ((size[0] + 1) // 2, (size[1] + 1) // 2)
    levels = levels[::-1]
    win, best_k, D = cfg.ncc_window, cfg.best_k, cfg.num_planes
    inv_near, inv_far = 1.0 / near, 1.0 / far
    step = (inv_near - inv_far) / (D - 1)
    use_torch = device != "cpu" if torch_ops is None else torch_ops
    if use_torch:
        sweep = partial(_sweep_torch, device=device)
    else:
        sweep = partial(_sweep_cpu, threads=cfg.threads)

    with _no_grad(use_torch):
        w, h = levels[0]
        planes = np.linspace(inv_far, inv_near, D).astype(np.float32)
        idx, off, score = sweep(ref, srcs, w, h, win, planes, None, best_k)
        inv = (inv_far + (idx + off) * step).astype(np.float32)
        radius = cfg.refine_radius * step
        n_hyp = cfg.refine_hypotheses
        for w, h in levels[1:]:
            # median against sweep outliers, then bilinear upsampling in inverse depth
            inv = cv2.resize(cv2.medianBlur(inv, 3), (w, h), interpolation=cv2.INTER_LINEAR)
            offs = np.linspace(-radius, radius, n_hyp).astype(np.float32)
            idx, off, score = sweep(ref, srcs, w, h, win, offs, inv, best_k)
            inv = (inv - radius + (idx + off) * (2 * radius / (n_hyp - 1))).astype(np.float32)
            radius = radius / 2
    ok = (inv >= inv_far) & (inv <= inv_near) & (score >= cfg.min_ncc)
    depth = np.where(ok, 1.0 / np.maximum(inv, 1e-12), 0.0).astype(np.float32)
    return depth, np.where(ok, score, 0.0).astype(np.float32)


def crop(frame: Frame, window: list[int]) -> Frame:
    """The frame's image window [x0, y0, x1, y1] (px) as a frame of its own (K shifted)."""
    x0, y0, x1, y1 = window
    K = frame.K.copy()
    K[0, 2] -= x0
    K[1, 2] -= y0
    return Frame(np.ascontiguousarray(frame.image[y0:y1, x0:x1]), K, frame.R, frame.t)


WINDOW_SEAM = 8  # px swept beyond a window's rows, so that its edge rows see their whole NCC window


def estimate_view(ref: Frame, srcs: list[Frame], p: dict, cfg: ReconstructConfig, device: str = "cpu") -> np.ndarray:
    """Depth (H, W) float32 of ``ref`` (0 = none) in its plan entry ``p``'s depth range
    ("near", "far", swept with "planes" coarse planes where given) and image windows ("windows" [[x0, y0, x1, y1], ...], disjoint in
    rows; None or absent: the whole image); pixels outside the windows are not swept and
    stay 0. Each window is swept with WINDOW_SEAM more rows above and below, at the
    photo's own pyramid scales."""
    windows = p.get("windows")
    if p.get("planes"):
        cfg = replace(cfg, num_planes=int(p["planes"]))
    if windows is None:
        return estimate_depth(ref, srcs, p["near"], p["far"], cfg, device)[0]
    H, W = ref.image.shape
    depth = np.zeros((H, W), np.float32)
    for x0, y0, x1, y1 in windows:
        if x1 <= x0 or y1 <= y0:
            continue
        a, e = max(0, y0 - WINDOW_SEAM), min(H, y1 + WINDOW_SEAM)
        d = estimate_depth(crop(ref, [x0, a, x1, e]), srcs, p["near"], p["far"], cfg, device, pyramid_of=(W, H))[0]
        depth[y0:y1, x0:x1] = d[y0 - a:y1 - a]
    return depth


def load_frame(path: Path, view) -> Frame:
    """Grey float32 frame of an undistorted image and its ``colmap_io.View``."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError(f"{path}: cannot read undistorted image")
    if img.shape != (view.height, view.width):
        raise InputError(f"{path}: size {img.shape[1]}x{img.shape[0]} does not match its camera "
                         f"{view.width}x{view.height}")
    return Frame(img.astype(np.float32) / 255.0, view.K, view.R, view.t)


def _depth_maps(cfg: ReconstructConfig, ws: Workspace, plan: dict[str, dict], names: list[str], device: str,
                bar=None) -> int:
    """Raw depth maps of ``names`` (in this order, so that neighbouring views share the
    frame cache), each written atomically; ``bar`` (tqdm) counts them. Returns how many."""
    views = read_views(ws.sparse)
    cache: OrderedDict[str, Frame] = OrderedDict()
    keep = max(4 * cfg.num_neighbors, 16)

    def frame(name: str) -> Frame:
        if name not in cache:
            cache[name] = load_frame(ws.images / name, views[name])
            while len(cache) > keep:
                cache.popitem(last=False)[1].release()
        cache.move_to_end(name)
        return cache[name]

    for name in names:
        p = plan[name]
        depth = estimate_view(frame(name), [frame(n) for n in p["neighbors"]], p, cfg, device)
        write_array(depth, ws.raw_depth_map(name))  # atomic itself: never nest it in atomic_file
        if bar is not None:
            bar.update()
    return len(names)


def _worker(cfg: ReconstructConfig, ws: Workspace, plan: dict[str, dict], names: list[str], device: str) -> int:
    """:func:`_depth_maps` in a worker process: one thread there, OpenCV's included."""
    cv2.setNumThreads(1)
    return _depth_maps(replace(cfg, num_threads=1), ws, plan, names, device)


def _can_start_workers() -> bool:
    """Whether worker processes may be started here: not from a daemonic process (a Dask
    worker may not have children), and only when the caller's ``__main__`` will not run
    again in them. Workers are spawned, not forked (forked from a caller whose OpenCV or
    torch thread pools were running, they hung), and a spawned worker re-imports the
    caller's main script: one without a ``__main__`` guard would run again in each."""
    import multiprocessing as mp
    import sys

    if mp.current_process().daemon:
        return False
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    if path is None or getattr(main, "__spec__", None) is not None:
        return True  # interactive, or python -m: nothing runs again
    try:
        return "__main__" in Path(path).read_text(errors="ignore")
    except OSError:
        return False


def run_dense(cfg: ReconstructConfig, ws: Workspace, plan: dict[str, dict], device: str) -> int:
    """Raw depth of every view in ``plan`` ({name: {"neighbors": [...], "near", "far", and
    optionally "windows": [[x0, y0, x1, y1], ...], the only pixels swept, or None}})
    into ``WS/dense/stereo/depth_maps/<name>.photometric.bin``; views whose file exists are
    skipped (resume). Returns the number of views computed.

    On the CPU with several threads, the views are split into runs of consecutive names
    swept by one worker process each, one thread per process: threads on the strips of
    one view contend for the interpreter (docs/benchmarks.md has the timings)."""
    todo = [n for n in sorted(plan) if not ws.raw_depth_map(n).exists()]
    workers = min(cfg.threads, len(todo))
    with tqdm(total=len(todo), desc="depth", unit="view", disable=None) as bar:
        if device != "cpu" or workers < 2 or not _can_start_workers():  # threads on the strips
            return _depth_maps(cfg, ws, plan, todo, device, bar)
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        runs = [list(r) for r in np.array_split(np.array(todo, dtype=object), workers) if len(r)]
        from ...core.lock import die_with_parent
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=die_with_parent) as pool:
            for done in as_completed([pool.submit(_worker, cfg, ws, plan, r, device) for r in runs]):
                bar.update(done.result())
    return len(todo)
