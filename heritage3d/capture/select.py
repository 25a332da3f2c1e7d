"""Scoring frames and choosing a subset: every n-th, best of each n, or diverse.

Every frame gets a sharpness (``sharpness.py``, on the statue's ROI when a mask is
known), a descriptor (a smoothed 32x32 grayscale thumbnail of the same ROI, zero
mean and unit norm: no pretrained network is available offline) and, with a mask,
how much the image border cuts the statue and the statue's area.

``diverse`` (Matuzevičius & Serackis 2022, "best from all"): embed the descriptors in 2-3 D
(Isomap, exact t-SNE or PCA), lay a uniform grid whose cell size makes about
``count`` cells occupied, keep the sharpest frame of each cell. Frames
much blurrier than the sharper of their nearest neighbours in descriptor space are
not eligible, so a cell that only holds blurred frames goes unused rather than
contributing one. Works on unordered photos.

Memory is O(n k) in the number of frames n (k neighbours, landmarks): no (n, n)
matrix is built (a 10-minute 30 fps video is 18 000 frames, 2.6 GB per such
matrix), except by the exact t-SNE, which refuses more than TSNE_MAX frames.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..core.errors import InputError
from .masks import border_contact, mask_box
from .sharpness import roi_patch, sharpness

STRATEGIES = ("nth", "best-of-n", "diverse")
THUMB = 32
SVD_ROWS = 2000  # pca: exact SVD up to this many rows (t-SNE's initialisation), covariance above


@dataclass
class FrameScore:
    index: int
    name: str
    sharpness: float
    descriptor: np.ndarray            # (THUMB*THUMB,) float32, zero mean, unit norm
    box: tuple | None = None          # statue box (x0, y0, x1, y1) when a mask is known
    contact: float | None = None      # border_contact of the statue mask
    area: int | None = None           # statue pixels

    def to_dict(self) -> dict:
        return {"index": self.index, "name": self.name, "sharpness": self.sharpness,
                "box": self.box, "border_contact": self.contact, "statue_area": self.area}


def score_frame(index: int, name: str, bgr: np.ndarray, mask: np.ndarray | None) -> FrameScore:
    """Score one frame BGR (H, W, 3) uint8 with an optional statue mask (H, W) bool."""
    gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    box = mask_box(mask) if mask is not None else None
    # the descriptor is taken from a blurred thumbnail so blur barely moves it
    thumb = cv2.GaussianBlur(roi_patch(gray, box, THUMB), (0, 0), 1.0).ravel()
    thumb = thumb - thumb.mean()
    thumb /= max(float(np.linalg.norm(thumb)), 1e-9)
    return FrameScore(index, name, sharpness(gray, box), thumb.astype(np.float32), box,
                      None if mask is None else border_contact(mask),
                      None if mask is None else int(mask.sum()))


def pca(X: np.ndarray, dims: int) -> np.ndarray:
    """(n, d) -> (n, dims) principal-component scores (sign fixed: largest |loading| > 0).
    Up to SVD_ROWS rows from the SVD; above, from the (d, d) covariance, which needs no
    SVD workspace of the (n, d) size (hundreds of MB at 20 000 x 1024). Equal variances
    (a circle) may give the two a different basis of the same plane."""
    Xc = X - X.mean(0)
    if len(Xc) <= SVD_ROWS:
        V = np.linalg.svd(Xc, full_matrices=False)[2][:dims].T
    else:
        w, V = np.linalg.eigh(Xc.T @ Xc)
        V = V[:, np.argsort(w)[::-1][:dims]]
    signs = np.sign(V[np.abs(V).argmax(0), np.arange(V.shape[1])])
    return Xc @ (V * signs)


def knn(X: np.ndarray, k: int, block_bytes: int = 32 << 20) -> tuple[np.ndarray, np.ndarray]:
    """The k nearest rows (Euclidean, itself included, nearest first; equal distances
    by index) of every row of X (n, d) -> (indices (n, k) int64, distances (n, k)).
    Rows are compared block by block, so memory is O(n k + block), never (n, n)."""
    n = len(X)
    k = min(k, n)
    sq = np.einsum("ij,ij->i", X, X)
    step = max(1, block_bytes // (8 * max(n, 1)))
    idx = np.empty((n, k), np.int64)
    dist = np.empty((n, k))
    for a in range(0, n, step):
        d2 = sq[a:a + step, None] + sq[None] - 2.0 * (X[a:a + step] @ X.T)
        d2[np.arange(len(d2)), np.arange(a, a + len(d2))] = -1.0  # itself first, despite rounding
        part = np.argpartition(d2, k - 1, axis=1)[:, :k] if k < n else np.tile(np.arange(n), (len(d2), 1))
        vals = np.take_along_axis(d2, part, 1)
        order = np.lexsort((part, vals), axis=1)
        idx[a:a + step] = np.take_along_axis(part, order, 1)
        dist[a:a + step] = np.sqrt(np.maximum(np.take_along_axis(vals, order, 1), 0))
    return idx, dist


def _affinities(D2: np.ndarray, perplexity: float) -> np.ndarray:
    """Symmetric t-SNE input affinities from squared distances (n, n), per-point
    Gaussian bandwidth found by bisection to match ``perplexity``."""
    n = len(D2)
    target = np.log(perplexity)
    P = np.zeros((n, n))
    for i in range(n):
        d = np.delete(D2[i], i)
        d = d - d.min()
        lo, hi, beta = 0.0, np.inf, 1.0
        for _ in range(64):
            p = np.exp(-d * beta)
            s = p.sum()
            H = np.log(s) + beta * (d * p).sum() / s  # entropy in nats
            if abs(H - target) < 1e-5:
                break
            if H > target:
                lo, beta = beta, beta * 2 if hi == np.inf else (beta + hi) / 2
            else:
                hi, beta = beta, (beta + lo) / 2
        P[i, np.arange(n) != i] = p / s
    P = (P + P.T) / (2 * n)
    return np.maximum(P, 1e-12)


TSNE_MAX = 2000  # exact t-SNE holds several (n, n) matrices: 2000 frames ~ 32 MB each


def tsne(X: np.ndarray, dims: int = 2, perplexity: float = 30.0, iters: int = 750) -> np.ndarray:
    """Exact t-SNE (van der Maaten & Hinton 2008) of X (n, d) -> (n, dims); PCA
    initialisation, so the result is deterministic. O(n^2) memory and time per step, so
    more than TSNE_MAX rows are an InputError (isomap and pca scale)."""
    n = len(X)
    if n > TSNE_MAX:
        raise InputError(f"embedding tsne is exact and O(n^2): {n} frames is more than {TSNE_MAX}; "
                         "use isomap or pca")
    if n <= dims + 1:
        return pca(X, dims)
    perplexity = min(perplexity, (n - 1) / 3)
    sq = (X ** 2).sum(1)
    P = _affinities(np.maximum(sq[:, None] + sq[None] - 2 * X @ X.T, 0), perplexity)
    Y = pca(X, dims)
    Y = Y / max(Y[:, 0].std(), 1e-12) * 1e-4
    lr = max(n / 12 / 4, 50.0)
    velocity, gains = np.zeros_like(Y), np.ones_like(Y)
    for it in range(iters):
        exag = 12.0 if it < 250 else 1.0
        sqy = (Y ** 2).sum(1)
        num = 1.0 / (1.0 + np.maximum(sqy[:, None] + sqy[None] - 2 * Y @ Y.T, 0))
        np.fill_diagonal(num, 0)
        Q = np.maximum(num / num.sum(), 1e-12)
        W = (exag * P - Q) * num
        grad = 4 * (np.diag(W.sum(1)) - W) @ Y
        gains = np.where(np.sign(grad) != np.sign(velocity), gains + 0.2, gains * 0.8).clip(0.01)
        velocity = (0.5 if it < 250 else 0.8) * velocity - lr * gains * grad
        Y = Y + velocity
        Y -= Y.mean(0)
    return Y


LANDMARKS = 400  # isomap: geodesic distances are kept from this many frames only


def isomap(X: np.ndarray, dims: int = 2, k: int = 8, landmarks: int = LANDMARKS) -> np.ndarray:
    """Isomap (Tenenbaum et al. 2000) of X (n, d) -> (n, dims): classical MDS of the
    shortest-path distances in the k-nearest-neighbour graph. Unlike t-SNE it keeps
    distances, not neighbourhoods: a slow passage (many similar frames) stays small
    instead of being spread over many grid cells. Disconnected parts are placed at
    the largest finite distance from each other.

    Above ``landmarks`` rows it is landmark Isomap (de Silva & Tenenbaum 2003): the
    shortest paths from that many frames, picked farthest-first along the graph, are
    embedded by MDS and every other frame is placed from its distances to them, so
    memory is O(n (k + landmarks)); with n <= landmarks every frame is a landmark and
    the result is plain Isomap."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    n = len(X)
    if n <= dims + 1:
        return pca(X, dims)
    nn, dist = knn(X, min(k, n - 1) + 1)
    rows = np.repeat(np.arange(n), nn.shape[1] - 1)
    G = csr_matrix((dist[:, 1:].ravel(), (rows, nn[:, 1:].ravel())), shape=(n, n))
    G = G.maximum(G.T)
    if n <= landmarks:
        marks = np.arange(n)
        geo = dijkstra(G, directed=False)
    else:
        marks = np.zeros(landmarks, np.int64)  # farthest-first from frame 0: deterministic
        geo = np.empty((landmarks, n))
        near = np.full(n, np.inf)
        for j in range(landmarks):
            geo[j] = dijkstra(G, directed=False, indices=int(marks[j]))
            near = np.minimum(near, np.where(np.isfinite(geo[j]), geo[j], -1.0))
            if j + 1 < landmarks:
                marks[j + 1] = int(np.argmax(np.where(near < 0, np.inf, near)))  # unreached parts first
    finite = np.isfinite(geo)
    geo[~finite] = geo[finite].max()
    sq = geo ** 2  # (m, n) squared geodesic distances from the landmarks
    D = sq[:, marks]
    m = len(marks)
    J = np.eye(m) - 1.0 / m
    w, V = np.linalg.eigh(-0.5 * J @ D @ J)
    order = np.argsort(w)[::-1][:dims]
    lam = np.maximum(w[order], 1e-12)
    Y = -0.5 * ((sq - D.mean(1, keepdims=True)).T @ (V[:, order] / np.sqrt(lam)))
    Y[:, w[order] <= 0] = 0
    return Y * np.sign(Y[np.abs(Y).argmax(0), np.arange(dims)])  # fixed signs: deterministic


EMBEDDINGS = ("isomap", "tsne", "pca")


def embed(X: np.ndarray, method: str = "isomap", dims: int = 2) -> np.ndarray:
    """Descriptors (n, d) -> low-dimensional embedding (n, dims)."""
    if method == "isomap":
        return isomap(X, dims)
    if method == "tsne":
        return tsne(X, dims)
    if method == "pca":
        return pca(X, dims)
    raise ValueError(f"embedding must be one of {EMBEDDINGS}, got {method!r}")


def _cells(Y: np.ndarray, h: float) -> np.ndarray:
    return np.floor((Y - Y.min(0)) / h).astype(np.int64)


def grid_cells(Y: np.ndarray, count: int) -> np.ndarray:
    """(n,) cell id of each point of Y (n, dims) in the coarsest uniform grid that has at
    least ``count`` occupied cells (all points apart when n <= count)."""
    n = len(Y)
    if n <= count:
        return np.arange(n)
    extent = float(np.ptp(Y, 0).max()) or 1.0
    lo, hi = extent * 1e-6, extent * 1.01  # occupied(lo) = n, occupied(hi) = 1
    for _ in range(60):
        mid = np.sqrt(lo * hi)
        if len(np.unique(_cells(Y, mid), axis=0)) >= count:
            lo = mid
        else:
            hi = mid
    return np.unique(_cells(Y, lo), axis=0, return_inverse=True)[1].ravel()


def relative_sharpness(scores: list[FrameScore], k: int = 8) -> np.ndarray:
    """(n,) each frame's sharpness over the 75th percentile of the sharpness of its k
    nearest frames in descriptor space (itself included). Not the median: blurred
    frames' descriptors drift towards each other, so a blurred frame's neighbours are
    often blurred too."""
    D = np.stack([s.descriptor for s in scores])
    s = np.array([f.sharpness for f in scores])
    nn, _ = knn(D, k + 1)  # Euclidean on unit-norm descriptors: the same order as cosine
    return s / np.maximum(np.percentile(s[nn], 75, axis=1), 1e-12)


def _trim_closest(chosen: list[int], Y: np.ndarray, sharp: np.ndarray, count: int) -> list[int]:
    """Drop, one by one, the less sharp frame of the closest pair until ``count`` remain."""
    chosen = list(chosen)
    while len(chosen) > count:
        P = Y[chosen]
        D = ((P[:, None] - P[None]) ** 2).sum(-1)
        np.fill_diagonal(D, np.inf)
        a, b = np.unravel_index(np.argmin(D), D.shape)
        chosen.pop(a if sharp[chosen[a]] < sharp[chosen[b]] else b)
    return chosen


def usable(scores: list[FrameScore], max_contact: float, min_area_ratio: float) -> np.ndarray:
    """(n,) bool: the statue is inside the frame (true everywhere when masks are unknown)."""
    ok = np.ones(len(scores), bool)
    areas = np.array([s.area if s.area is not None else -1 for s in scores], float)
    known = areas >= 0
    if known.any():
        med = np.median(areas[known])
        for i, s in enumerate(scores):
            if s.area is not None:
                ok[i] = s.area > 0 and s.contact <= max_contact and s.area >= min_area_ratio * med
    return ok


def select_nth(n: int, count: int) -> list[int]:
    """Evenly spaced positions 0..n-1 (every n/count-th frame)."""
    return sorted({int(i * n / count) for i in range(count)}) if count < n else list(range(n))


def select_best_of_n(scores: list[FrameScore], count: int, ok: np.ndarray, duplicate_ratio: float) -> list[int]:
    """The sharpest usable frame of each of ``count`` runs of consecutive frames, then
    near-duplicates dropped (descriptor distance to the nearest other selected frame
    below ``duplicate_ratio`` times the median such distance; the sharper one stays)."""
    n = len(scores)
    sharp = np.array([s.sharpness for s in scores])
    bounds = select_nth(n, count) + [n]
    chosen = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        run = [i for i in range(a, b) if ok[i]]
        if run:
            chosen.append(max(run, key=lambda i: (sharp[i], -i)))
    return drop_near_duplicates(chosen, scores, duplicate_ratio)


def drop_near_duplicates(chosen: list[int], scores: list[FrameScore], ratio: float) -> list[int]:
    if ratio <= 0 or len(chosen) < 3:
        return chosen
    chosen = list(chosen)
    sharp = np.array([s.sharpness for s in scores])
    D0 = np.stack([scores[i].descriptor for i in chosen])
    dist0 = np.sqrt(np.maximum(2 - 2 * D0 @ D0.T, 0))
    np.fill_diagonal(dist0, np.inf)
    threshold = ratio * float(np.median(dist0.min(1)))
    while len(chosen) > 2:
        D = np.stack([scores[i].descriptor for i in chosen])
        dist = np.sqrt(np.maximum(2 - 2 * D @ D.T, 0))
        np.fill_diagonal(dist, np.inf)
        a, b = np.unravel_index(np.argmin(dist), dist.shape)
        if dist[a, b] >= threshold:
            break
        chosen.pop(a if sharp[chosen[a]] < sharp[chosen[b]] else b)
    return chosen


def select_diverse(scores: list[FrameScore], count: int, ok: np.ndarray, method: str = "isomap",
                   dims: int = 2, min_relative_sharpness: float = 0.5,
                   cell_sharpness_ratio: float = 1.0) -> tuple[list[int], np.ndarray]:
    """Diverse sharp frames (see the module doc) -> (chosen positions, embedding (n, dims)).
    In each cell the frame nearest the cell's centroid among those at least
    ``cell_sharpness_ratio`` x as sharp as the cell's sharpest is kept (1.0: the
    sharpest, paper 002's rule, the default: sharpness matters more to the poses than
    even spacing; lower values space the frames more evenly)."""
    sharp = np.array([s.sharpness for s in scores])
    eligible = ok & (relative_sharpness(scores) >= min_relative_sharpness)
    if not eligible.any():
        eligible = ok
    idx = np.flatnonzero(eligible)
    X = np.stack([scores[i].descriptor for i in idx])  # float32: (n, d) is the largest array
    Y = embed(X, method, dims)
    cells = grid_cells(Y, count)
    chosen = []
    for c in np.unique(cells):
        inside = cells == c
        members, Yc = idx[inside], Y[inside]
        d = ((Yc - Yc.mean(0)) ** 2).sum(1)
        d[sharp[members] < cell_sharpness_ratio * sharp[members].max()] = np.inf
        chosen.append(int(members[np.argmin(d)]))
    full = _full_embedding(Y, idx, len(scores))
    return sorted(_trim_closest(sorted(chosen), full, sharp, count)), full


def _full_embedding(Y: np.ndarray, idx: np.ndarray, n: int) -> np.ndarray:
    """Embedding rows for all n frames (NaN for frames that were not embedded)."""
    full = np.full((n, Y.shape[1]), np.nan)
    full[idx] = Y
    return full
