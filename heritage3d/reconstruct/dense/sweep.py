"""Kernels of the CPU plane sweep (:mod:`.mvs`): the per-strip cost volume over depth
hypotheses, the best-k mean of source scores by sorting networks, the running best
hypothesis with its parabola refinement, and homography warps of the coarse planes.

Arrays are (h, w) float32 strips of one pyramid level; see :func:`sweep_strip`.
"""
from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np


@lru_cache(maxsize=None)
def sorting_network(n: int) -> tuple[tuple[int, int], ...]:
    """Comparators (i, j), i < j, of Batcher's merge-exchange sort of n items (Knuth's
    algorithm 5.2.2M): after them, min goes to i and max to j, the items are ascending."""
    pairs = []
    if n < 2:
        return ()
    t = (n - 1).bit_length()
    p = 1 << (t - 1)
    while p > 0:
        q, r, d = 1 << (t - 1), 0, p
        while d > 0:
            pairs += [(i, i + d) for i in range(n - d) if i & p == r]
            d, q, r = q - p, q >> 1, p
        p >>= 1
    return tuple(pairs)


def top_k_sum(xs: list, k: int, lo, hi):
    """Elementwise sum of the k largest of the equally shaped arrays ``xs`` with the
    elementwise ``lo`` (minimum) and ``hi`` (maximum) of numpy or torch. Sorts the first k
    and the next k (sorting networks), then keeps max(a_i, b_(k-1-i)), the k largest of
    both (a bitonic split): 24 min/max for the best 4 of 8 instead of 64 for insertion."""
    if k >= len(xs):
        return sum(xs)

    def sort(a: list) -> list:
        for i, j in sorting_network(len(a)):
            a[i], a[j] = lo(a[i], a[j]), hi(a[i], a[j])
        return a

    top, rest = sort(list(xs[:k])), list(xs[k:])
    while rest:
        blk, rest = sort(rest[:k]), rest[k:]
        m = len(blk)  # a short block: its missing (smallest) entries count as -inf
        top = [hi(top[i], blk[m - 1 - i]) if i < m else top[i] for i in range(k)]
        if rest:
            top = sort(top)
    return sum(top)


def parabola(c_m, c_0, c_p):
    """Offset in [-0.5, 0.5] steps of the maximum of a parabola through three costs
    at -1, 0, +1 (0 where they are flat or not concave)."""
    den = c_m - 2 * c_0 + c_p
    ok = den < -1e-9
    off = 0.5 * (c_m - c_p) / (den * ok + (~ok) * -1.0)
    off = off * ok
    return off.clip(-0.5, 0.5) if isinstance(off, np.ndarray) else off.clamp(-0.5, 0.5)


class RunningBest:
    """Running arg-max over the hypotheses' costs (H, W) float32 (numpy, updated in
    place), keeping the costs just before and after the best one for the parabola."""

    def __init__(self, shape):
        self.best = np.full(shape, -np.inf, np.float32)
        self.idx = np.zeros(shape, np.float32)
        self.prev = np.full(shape, -np.inf, np.float32)
        self.next = np.full(shape, -np.inf, np.float32)
        self.last = None
        self.i = 0

    def add(self, c: np.ndarray) -> None:
        if self.last is not None:
            np.copyto(self.next, c, where=self.idx == self.i - 1)
        better = c > self.best
        np.copyto(self.best, c, where=better)
        np.copyto(self.idx, np.float32(self.i), where=better)
        if self.last is not None:
            np.copyto(self.prev, self.last, where=better)
        self.last = c
        self.i += 1

    def result(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(index (H, W) as float, sub-step offset in [-0.5, 0.5], best cost)."""
        interior = (self.idx > 0) & (self.idx < self.i - 1)
        prev = np.where(interior, self.prev, self.best)
        nxt = np.where(interior, self.next, self.best)
        return self.idx, parabola(prev, self.best, nxt), self.best


def warp_homography(img: np.ndarray, H: np.ndarray, w: int, h: int) -> np.ndarray | None:
    """img sampled (bilinear, 0 outside) at H [x, y, 1] for the (h, w) output pixels; None
    where the plane passes behind the source camera inside the strip (the projective
    warp would mirror it; z = H[2] . [x, y, 1] is linear, so the corners tell)."""
    z = H[2, 0] * np.array([0, w - 1, 0, w - 1]) + H[2, 1] * np.array([0, 0, h - 1, h - 1]) + H[2, 2]
    if (z <= 1e-6).any():
        return None
    return cv2.warpPerspective(img, H, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def sweep_strip(ref_img: np.ndarray, srcs: list, rows: tuple[int, int], win: int, hyps: np.ndarray,
                 inv0: np.ndarray | None, best_k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The best of the inverse-depth hypotheses for the reference rows ``rows`` (r0, r1):
    fronto-parallel planes ``hyps`` (N,) when ``inv0`` is None (a homography per plane and
    source), else per-pixel hypotheses ``inv0`` (h, w) + ``hyps`` (N,). Each source's
    warp, product with the reference and box filter run on the strip plus win // 2 rows
    above and below, so that the strip's NCC equals the whole image's while its arrays
    stay in the cache. -> (index, offset, cost), each (r1 - r0, w) float32."""
    h, w = ref_img.shape
    r0, r1 = rows
    a, e = max(0, r0 - win // 2), min(h, r1 + win // 2)
    hs, crop = e - a, slice(r0 - a, r1 - a)
    ref = ref_img[a:e]
    k = min(best_k, len(srcs))
    box = lambda x: cv2.boxFilter(x, -1, (win, win), borderType=cv2.BORDER_REFLECT)[crop]
    run = RunningBest((r1 - r0, w))
    xs = np.arange(w, dtype=np.float32)
    ys = np.arange(a, e, dtype=np.float32)[:, None]

    def point(M, b, rho):  # homogeneous source points (3 x (hs, w)) at inverse depths rho, float32
        M, b = M.astype(np.float32), b.astype(np.float32)
        return [M[i, 0] * xs + (M[i, 1] * ys + M[i, 2]) + b[i] * rho for i in range(3)]

    def remap(img, q):  # q: temporaries, overwritten
        z = np.maximum(q[2], 1e-6, out=q[2])  # behind the source: far outside, so 0
        np.reciprocal(z, out=z)
        return cv2.remap(img, np.multiply(q[0], z, out=q[0]), np.multiply(q[1], z, out=q[1]), cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT)

    if inv0 is None:
        shift = np.array([[1.0, 0, 0], [0, 1, a], [0, 0, 1]])
        for rho in hyps:
            scores = []
            for img, M, b in srcs:
                H = (M + np.outer(b, [0, 0, rho])) @ shift
                warped = warp_homography(img, H, w, hs)
                if warped is None:
                    warped = remap(img, point(M, b, np.float32(rho)))
                scores.append(box(warped * ref))
            run.add(top_k_sum(scores, k, np.minimum, np.maximum) / k)
    else:
        base = [point(M, b, inv0[a:e]) for _, M, b in srcs]  # at the hypotheses' centre
        for d in hyps:
            scores = []
            for (img, M, b), q in zip(srcs, base):
                shifted = [q[i] + np.float32(b[i] * d) for i in range(3)]
                scores.append(box(remap(img, shifted) * ref))
            run.add(top_k_sum(scores, k, np.minimum, np.maximum) / k)
    return run.result()
