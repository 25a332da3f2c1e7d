"""Seam levelling: colour steps between patches at the vertices they share, removed by
per-view gains (:func:`view_gains`) or per-vertex offsets (:func:`level`)."""
from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve


def level(S_vertex: np.ndarray, S_label: np.ndarray, faces: np.ndarray, colour: np.ndarray,
          smooth: float = 1.0, reg: float = 1e-3, robust: float = 0.0,
          valid: np.ndarray | None = None) -> np.ndarray:
    """Seam levelling (global colour adjustment, as in Waechter et al. 2014): additive
    offsets g (S, 3) per split vertex (surface vertex ``S_vertex`` in the patch of view
    ``S_label``) minimising, by sparse least squares,
      sum over seam vertices, pairs of its copies s, t: |(c_s + g_s) - (c_t + g_t)|^2
      + smooth * sum over patch edges (s, t): |g_s - g_t|^2 + reg * |g|^2,
    with c (S, 3) the colour of each copy's vertex in its view. With ``robust`` > 0,
    seam pairs whose colour step exceeds ``robust`` x the median step are left out;
    ``valid`` (S,) bool marks the copies that have a colour (others join no seam
    pair). Interpolated over the
    faces, the offsets remove the colour step at seams with a smooth correction."""
    S = len(S_vertex)
    pairs = seam_pairs(S_vertex)
    if valid is not None:  # copies without a photo colour (unseen faces) have no step to match
        pairs = pairs[valid[pairs[:, 0]] & valid[pairs[:, 1]]]
    if robust and len(pairs):
        # a pair far from the typical step is a misaligned or occluded sample, not an
        # exposure difference: left out (its vertex still follows its neighbours)
        d = np.abs(colour[pairs[:, 0]] - colour[pairs[:, 1]]).mean(1)
        pairs = pairs[d <= robust * max(np.median(d), 1.0)]
    e = np.unique(np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), 1), axis=0)
    n1, n2 = len(pairs), len(e)
    w = np.sqrt(smooth)
    rows = np.r_[np.arange(n1), np.arange(n1), n1 + np.arange(n2), n1 + np.arange(n2), n1 + n2 + np.arange(S)]
    cols = np.r_[pairs[:, 0], pairs[:, 1], e[:, 0], e[:, 1], np.arange(S)]
    vals = np.r_[np.ones(n1), -np.ones(n1), np.full(n2, w), np.full(n2, -w), np.full(S, np.sqrt(reg))]
    A = sparse.csr_matrix((vals, (rows, cols)), shape=(n1 + n2 + S, S))
    b = np.zeros((n1 + n2 + S, colour.shape[1]))
    b[:n1] = colour[pairs[:, 1]] - colour[pairs[:, 0]]
    g = spsolve((A.T @ A).tocsc(), A.T @ b)
    return np.asarray(g, np.float64).reshape(S, -1)


def seam_pairs(S_vertex: np.ndarray) -> np.ndarray:
    """Every pair (P, 2) of split-vertex indices that are copies of one surface vertex
    (``S_vertex`` (S,): the surface vertex of each copy)."""
    S = len(S_vertex)
    order = np.argsort(S_vertex, kind="stable")
    sv = S_vertex[order]
    start = np.flatnonzero(np.r_[True, sv[1:] != sv[:-1]])
    counts = np.diff(np.r_[start, S])
    pairs = []
    for k in range(2, counts.max(initial=1) + 1):
        grp = order[start[counts == k, None] + np.arange(k)]
        for i in range(k):
            for j in range(i + 1, k):
                pairs.append(grp[:, [i, j]])
    return np.concatenate(pairs) if pairs else np.zeros((0, 2), np.int64)


def view_gains(S_vertex: np.ndarray, S_view: np.ndarray, colour: np.ndarray, views: int,
               valid: np.ndarray | None = None, reg: float = 1e-2, iters: int = 5) -> np.ndarray:
    """Per-view colour gains (views, 3), multiplicative, from the seams: the log colours of
    the copies s, t of each seam vertex (seen in views ``S_view`` s and t) should agree
    after gain, log c_s + a_{view s} = log c_t + a_{view t}; robust least squares (Huber,
    iteratively reweighted, scale from the median residual) with a small pull of every
    log gain to 0 (the geometric mean stays ~1). Exposure and white balance differ by
    view; texture misalignment at single seams does not move a gain shared by thousands."""
    pairs = seam_pairs(S_vertex)
    if valid is not None:
        pairs = pairs[valid[pairs[:, 0]] & valid[pairs[:, 1]]]
    a = np.zeros((views, colour.shape[1]))
    vs, vt = S_view[pairs[:, 0]], S_view[pairs[:, 1]]
    keep = vs != vt
    pairs, vs, vt = pairs[keep], vs[keep], vt[keep]
    if not len(pairs):
        return np.exp(a)
    d = np.log(np.maximum(colour[pairs[:, 1]], 1.0)) - np.log(np.maximum(colour[pairs[:, 0]], 1.0))
    n = len(pairs)
    rows = np.r_[np.arange(n), np.arange(n), n + np.arange(views)]
    cols = np.r_[vs, vt, np.arange(views)]
    for c in range(colour.shape[1]):
        w = np.ones(n)
        for _ in range(iters):
            sw = np.sqrt(w)
            A = sparse.csr_matrix((np.r_[sw, -sw, np.full(views, np.sqrt(reg * n / views))], (rows, cols)),
                                  shape=(n + views, views))
            b = np.r_[sw * d[:, c], np.zeros(views)]
            a[:, c] = spsolve((A.T @ A).tocsc(), A.T @ b)
            r = np.abs(d[:, c] - (a[vs, c] - a[vt, c]))
            k = 1.345 * max(1.4826 * np.median(r), 1e-3)
            w = np.where(r <= k, 1.0, k / np.maximum(r, 1e-12))
    return np.exp(a)
