"""Per-face view selection: visibility and quality of every (face, view), then an MRF
(data term + Potts smoothness across shared edges) solved by graph-cut
alpha-expansion (PyMaxflow), or the best single view per face as a baseline."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from ..capture.sharpness import log_kernel
from ..core.colmap_io import View
from ..core.geometry import camera_rays

INVISIBLE = 1e3  # data cost of a view that does not see the face (finite: graph cuts need it)


@dataclass
class Photo:
    """A photo to texture from: its pinhole camera at the photo's resolution and file;
    ``depth`` is the workspace's MVS depth map file (or None), ``mask`` its (H, W) bool
    statue pixels (or None, see :mod:`heritage3d.texture.masks`)."""
    name: str
    view: View
    path: Path
    depth: Path | None = None
    mask: np.ndarray | None = None
    background: np.ndarray | None = None  # set by view_stats: the mask's background at the outline


def read_rgb(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an image file."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise OSError(f"{path}: not a readable image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def raycaster(V: np.ndarray, F: np.ndarray):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(V, np.float32)), o3d.core.Tensor(np.asarray(F, np.uint32)))
    return scene


def cast_view(scene, view: View, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray-cast the mesh into ``view`` at ``scale`` x its resolution. Returns face ids
    (h, w) int64 (-1 = miss), z-depth (h, w) float32 (inf = miss) and barycentric
    (h, w, 2) float32 (weights of vertices 1 and 2 of the face)."""
    import open3d as o3d

    w, h = max(1, round(view.width * scale)), max(1, round(view.height * scale))
    K = np.diag([w / view.width, h / view.height, 1.0]) @ view.K
    d = camera_rays(K, w, h) @ view.R  # world directions with camera z = 1, so t_hit = depth
    rays = np.concatenate([np.broadcast_to(view.center, d.shape), d], -1).astype(np.float32)
    ans = scene.cast_rays(o3d.core.Tensor(rays), nthreads=0)
    fid = ans["primitive_ids"].numpy().astype(np.int64)
    fid[fid == np.iinfo(np.uint32).max] = -1
    return fid, ans["t_hit"].numpy(), ans["primitive_uvs"].numpy()


def _unoccluded(ph: Photo, fid, z, zp, row, col, c, scale: float, cfg) -> np.ndarray:
    """Which probes (depth ``zp`` at buffer pixels ``row``, ``col``) the surface's own
    depth buffer (``fid``, ``z``), the MVS depth map and the statue mask let the view see;
    sets ``ph.background`` from the mask."""
    from ..core.colmap_io import read_array

    h, w = fid.shape
    zbuf = np.where(fid >= 0, z, np.inf)
    # a slanted face's depth changes across the pixel whose centre the buffer holds
    foot = 1.0 / (ph.view.K[0, 0] * scale)
    tol = cfg.visibility_tolerance + 2 * foot / np.maximum(np.repeat(c, 4), 0.1)
    ok = zp <= zbuf[row, col] * (1 + tol)
    if ph.depth is not None and ph.depth.exists():
        mvs = cv2.resize(read_array(ph.depth), (w, h), interpolation=cv2.INTER_NEAREST)[row, col]
        ok &= ~((mvs > 0) & (zp > mvs * (1 + cfg.depth_tolerance)))
    if ph.mask is not None:
        from .masks import silhouette_background

        band = max(1, round(cfg.mask_band * scale))
        ph.background = silhouette_background(fid >= 0, ph.mask, band)
        ok &= ~ph.background[row, col]
    return ok


def view_stats(V: np.ndarray, F: np.ndarray, normals: np.ndarray, photos: list[Photo], cfg) -> dict:
    """Visibility and quality of every (face, view) for faces F (M, 3) of vertices V and
    unit normals (M, 3). Occlusion: the surface's own depth map in each view (ray cast
    at up to ``visibility_max_size`` px) is compared with the depth of 4 points of the
    face (its centroid and its corners pulled 20 % towards it); a point is also occluded
    where the workspace's MVS depth map sees something more than ``depth_tolerance``
    nearer (an occluder missing from the mesh), and where the photo's statue mask says
    background within ``mask_band`` px of the surface's outline in the view (a surface a
    little larger than the statue would take the sky's colour there). Per-point tests rather than counting
    ray hits: faces of an ``ar`` mesh cover only a few pixels, and hit counts of such
    faces are 0 in views that do see them, which breaks patches apart.
    Returns (M, L) float32 arrays: ``share`` (of the 4 test points unoccluded; 0 for
    back faces), ``area`` (projected area in photo pixels x share), ``cos`` (cosine of the viewing angle,
    >= 0), ``sharp`` (squared LoG response, the capture stage's sharpness kernel, of the
    photo around the face's centroid, 5x5 px mean)."""
    from ..core.geometry import project

    scene = raycaster(V, F)
    M, L = len(F), len(photos)
    area, sharp = np.zeros((M, L), np.float32), np.zeros((M, L), np.float32)
    cos, shares = np.zeros((M, L), np.float32), np.zeros((M, L), np.float32)
    centroid = V[F].mean(1)
    # Poisson's faces are consistently oriented; make the normals point outwards
    if ((centroid - centroid.mean(0)) * normals).sum() < 0:
        normals = -normals
    probes = np.concatenate([centroid[:, None], 0.8 * V[F] + 0.2 * centroid[:, None]], 1).reshape(-1, 3)
    kernel = log_kernel()
    for j, ph in enumerate(tqdm(photos, desc="texture: visibility", unit="view", leave=False)):
        v = ph.view
        scale = min(1.0, cfg.visibility_max_size / max(v.width, v.height))
        fid, z, _ = cast_view(scene, v, scale)
        h, w = fid.shape
        uv, zp = project(probes, v.K, v.R, v.t)
        col = np.floor(uv[:, 0] * w / v.width).astype(np.int64)
        row = np.floor(uv[:, 1] * h / v.height).astype(np.int64)
        inside = (zp > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
        col, row = np.clip(col, 0, w - 1), np.clip(row, 0, h - 1)
        to_cam = v.center - centroid
        c = (normals * to_cam).sum(1) / np.linalg.norm(to_cam, axis=1)
        ok = inside & _unoccluded(ph, fid, z, zp, row, col, c, scale, cfg)
        share = ok.reshape(M, 4).mean(1)
        uvf = uv.reshape(M, 4, 2)[:, 1:]  # pulled corners: area x 0.64 of the face's
        a = 0.5 * np.abs(np.cross(uvf[:, 1] - uvf[:, 0], uvf[:, 2] - uvf[:, 0])) / 0.64
        front = c > 0
        area[:, j] = np.where(front, a * share, 0.0)
        shares[:, j] = np.where(front, share, 0.0)
        cos[:, j] = np.clip(c, 0, 1)
        grey = cv2.cvtColor(read_rgb(ph.path), cv2.COLOR_RGB2GRAY)
        grey = cv2.resize(grey, (w, h), interpolation=cv2.INTER_AREA)
        resp = cv2.filter2D(grey.astype(np.float32) / 255, cv2.CV_32F, kernel, borderType=cv2.BORDER_REFLECT) ** 2
        resp = cv2.blur(resp, (5, 5))
        sharp[:, j] = resp[row.reshape(M, 4)[:, 0], col.reshape(M, 4)[:, 0]]
    return {"area": area, "cos": cos, "sharp": sharp, "share": shares}


def data_cost(stats: dict, cfg, exclude: list[int] = ()) -> np.ndarray:
    """(M, L) float32 data cost in [0, 1] (INVISIBLE where the view does not see the
    face): 1 - quality / best quality of the face, quality = projected area x cos(angle)
    x (sharpness relative to the face's sharpest view) ** ``sharpness_weight``. Only
    the ``views_per_face`` best views of a face stay candidates; ``exclude`` (view
    indices) are never candidates (leave-one-out)."""
    area, cos, sharp = stats["area"], stats["cos"], stats["sharp"]
    # visibility from the occlusion test alone: a sliver of 0.01 px is still seen, and
    # calling it unseen splits the patch around it
    vis = (stats["share"] >= cfg.min_share) & (cos >= cfg.min_cos) & (area > 0)
    if len(exclude):
        vis[:, list(exclude)] = False
    rel = sharp / np.maximum(np.where(vis, sharp, 0).max(1, keepdims=True), 1e-12)
    q = np.where(vis, area * cos * np.clip(rel, 1e-3, 1) ** cfg.sharpness_weight, 0.0)
    k = cfg.views_per_face
    if k and k < q.shape[1]:
        kth = -np.partition(-q, k - 1, axis=1)[:, k - 1:k]
        q = np.where(q >= kth, q, 0.0)
    best = q.max(1, keepdims=True)
    cost = np.where(q > 0, 1.0 - q / np.maximum(best, 1e-30), INVISIBLE)
    return cost.astype(np.float32)


def best_view(cost: np.ndarray) -> np.ndarray:
    """(M,) the cheapest view of each face (the baseline without smoothness); -1 where
    no view sees the face."""
    lab = cost.argmin(1)
    lab[cost[np.arange(len(cost)), lab] >= INVISIBLE] = -1
    return lab


def energy(cost: np.ndarray, labels: np.ndarray, adj: np.ndarray, weights: np.ndarray, lam: float) -> float:
    """MRF energy: sum of data costs + lam x summed weights of edges whose faces differ."""
    lab = np.maximum(labels, 0)
    return float(cost[np.arange(len(cost)), lab].sum() + lam * weights[lab[adj[:, 0]] != lab[adj[:, 1]]].sum())


def alpha_expansion(cost: np.ndarray, adj: np.ndarray, weights: np.ndarray, lam: float,
                    init: np.ndarray | None = None, max_rounds: int = 3) -> np.ndarray:
    """Labels (M,) minimising sum_f cost[f, l_f] + lam * sum_(f,g) w_fg [l_f != l_g] by
    graph-cut alpha-expansion (Boykov-Veksler-Zabih; Potts is a metric, so every
    expansion move is an exact min cut). cost (M, L); adj (E, 2) face pairs with weights
    (E,). Stops when a round over all labels lowers the energy by < 1e-6 relative.
    Faces no view sees get -1."""
    import maxflow

    M, L = cost.shape
    lab = best_view(cost) if init is None else init.copy()
    lab = np.maximum(lab, 0)
    p, q = adj[:, 0], adj[:, 1]
    w = lam * np.asarray(weights, np.float64)
    rows = np.arange(M)
    e = energy(cost, lab, adj, weights, lam)
    candidates = [a for a in range(L) if (cost[:, a] < INVISIBLE).any()]
    for _ in range(max_rounds):
        e_round = e
        for a in candidates:
            # only faces that can take `a` are nodes; the others keep their label (x = 0)
            sub = cost[:, a] < INVISIBLE
            idx = np.full(M, -1)
            idx[sub] = np.arange(int(sub.sum()))
            # binary move, x = 1 switches a face to `a`. Pairwise Potts term of an edge
            # (p, q): E00 = A, E01 = B, E10 = C, E11 = 0, written (Kolmogorov & Zabih 2004)
            # as A + (C - A) x_p - C x_q + (B + C - A)(1 - x_p) x_q; B + C - A >= 0 (metric)
            A = w * (lab[p] != lab[q])
            B = w * (lab[p] != a)
            C = w * (a != lab[q])
            u0 = cost[sub, lab[sub]].astype(np.float64)
            u1 = cost[sub, a].astype(np.float64)
            u1[lab[sub] == a] = u0[lab[sub] == a]
            ip, iq = idx[p], idx[q]
            both, only_p, only_q = (ip >= 0) & (iq >= 0), (ip >= 0) & (iq < 0), (ip < 0) & (iq >= 0)
            np.add.at(u1, ip[both], (C - A)[both])
            np.add.at(u1, iq[both], -C[both])
            np.add.at(u1, ip[only_p], (C - A)[only_p])  # x_q = 0: E = A + (C - A) x_p
            np.add.at(u1, iq[only_q], (B - A)[only_q])  # x_p = 0: E = A + (B - A) x_q
            pair = (B + C - A)[both]
            g = maxflow.Graph[float](len(u0), int(both.sum()))
            nodes = g.add_nodes(len(u0))
            lo = np.minimum(u0, u1)
            g.add_grid_tedges(nodes, u1 - lo, u0 - lo)
            g.add_edges(ip[both], iq[both], pair, np.zeros(len(pair)))
            g.maxflow()
            new = lab.copy()
            new[np.flatnonzero(sub)[g.get_grid_segments(nodes)]] = a
            e_new = energy(cost, new, adj, weights, lam)
            if e_new < e - 1e-9:
                lab, e = new, e_new
        if e_round - e <= 1e-6 * max(abs(e_round), 1.0):
            break
    lab[cost[rows, lab] >= INVISIBLE] = -1
    return lab
