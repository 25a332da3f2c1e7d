"""Texture patches, blending at seams, and the packed texture atlas (levelling: level.py).

A *patch* is a connected set of faces textured from one view. Vertices are split
per patch, so each patch is its own UV chart: the chart is the patch's projection
into its photo (no distortion, the photo's own resolution), packed with xatlas.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import sparse

from .. import logger
from ..core.geometry import project
from .level import level, view_gains
from .select import Photo, read_rgb

_ROW = 4096  # cv2.remap refuses maps with a side >= 32767: sample in rows of this width


def sample(img: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear samples (N, C) float32 of image (H, W, C) at pixel positions xy (N, 2)
    in the +0.5 pixel-centre convention (edges replicated)."""
    n = len(xy)
    if n == 0:
        return np.zeros((0, img.shape[2]), np.float32)
    rows = -(-n // _ROW)
    m = np.zeros((rows * _ROW, 2), np.float32)
    m[:n] = xy - 0.5
    out = cv2.remap(img, m[:, 0].reshape(rows, _ROW), m[:, 1].reshape(rows, _ROW), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(rows * _ROW, -1)[:n].astype(np.float32)


@dataclass
class Texture:
    """A textured mesh: corner vertices ``vmap`` (U,) index the surface vertices, ``uv``
    (U, 2) in [0, 1] (v down, glTF's convention), ``faces`` (M, 3) index the corners,
    ``image`` (H, W, 3) uint8 sRGB atlas; ``labels`` (M,) the view of each face (-1 =
    unseen, coloured from the fused cloud)."""
    vmap: np.ndarray
    uv: np.ndarray
    faces: np.ndarray
    image: np.ndarray
    labels: np.ndarray
    info: dict = field(default_factory=dict)


def patches(F: np.ndarray, adj: np.ndarray, labels: np.ndarray) -> int:
    """Number of patches: connected components of faces F (M, 3) over adjacent pairs
    adj (E, 2) with the same label."""
    from scipy.sparse.csgraph import connected_components

    same = adj[labels[adj[:, 0]] == labels[adj[:, 1]]]
    g = sparse.coo_matrix((np.ones(len(same)), (same[:, 0], same[:, 1])), shape=(len(F),) * 2)
    return int(connected_components(g, directed=False)[0])


def _split(F: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split vertices per label: (vertex (S,), label (S,), faces (M, 3) into them)."""
    keys = np.stack([F.ravel(), np.repeat(labels, 3)], 1)
    u, inv = np.unique(keys, axis=0, return_inverse=True)
    return u[:, 0], u[:, 1], inv.reshape(-1, 3)


def _texel_scale(uv_px: np.ndarray, faces: np.ndarray, size: int, padding: int) -> float:
    """Texels per pixel that fill about 90 % of a size x size atlas with the charts of
    (uv_px (S, 2), faces (M, 3)): chart area scales with its square, the padding on
    both sides of the chart outlines linearly. xatlas's own estimate from a resolution
    overshoots and costs more packings, each a slow step on large meshes."""
    e1, e2 = uv_px[faces[:, 1]] - uv_px[faces[:, 0]], uv_px[faces[:, 2]] - uv_px[faces[:, 0]]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), 1).astype(np.int64)
    _, first, count = np.unique(e[:, 0] * len(uv_px) + e[:, 1], return_index=True, return_counts=True)
    rim = e[first[count == 1]]
    outline = np.linalg.norm(uv_px[rim[:, 0]] - uv_px[rim[:, 1]], axis=1).sum()
    b, c = 2 * padding * outline, -0.9 * size * size  # area t^2 + b t + c = 0
    return float((-b + np.sqrt(b * b - 4 * area * c)) / (2 * max(area, 1e-12)))


def _pack(uv_px: np.ndarray, faces: np.ndarray, size: int, padding: int):
    """xatlas packing of the charts of a UV mesh (uv_px (S, 2) in pixels, faces (M, 3));
    returns (vmap (U,), faces (M, 3), uv (U, 2) in [0, 1], (width, height) <= size)."""
    import xatlas

    tpu = _texel_scale(uv_px, faces, size, padding)
    for _ in range(6):  # the estimate can overshoot the size a little
        atlas = xatlas.Atlas()
        atlas.add_uv_mesh(uv_px.astype(np.float32), faces.astype(np.uint32))
        po = xatlas.PackOptions()
        po.padding, po.bilinear, po.rotate_charts = padding, True, True
        po.texels_per_unit = tpu
        atlas.generate(pack_options=po)
        w, h = atlas.width, atlas.height
        if max(w, h) <= size and atlas.atlas_count == 1:
            break
        tpu = atlas.texels_per_unit * 0.97 * size / max(w, h, size + 1)
    vmap, idx, uv = atlas.get_mesh(0)
    return vmap.astype(np.int64), idx.astype(np.int64), uv.astype(np.float64), (int(w), int(h)), atlas.chart_count


def raster(uv: np.ndarray, faces: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Which face covers each texel centre of a (height, width) atlas: face ids (H, W)
    int64 (-1 = none) and barycentric (H, W, 3) float32, by ray casting the flat UV mesh."""
    import open3d as o3d

    from .select import raycaster

    P = np.c_[uv[:, 0] * width, uv[:, 1] * height, np.zeros(len(uv))]
    scene = raycaster(P, faces)
    fid = np.empty((height, width), np.int64)
    bary = np.empty((height, width, 3), np.float32)
    step = max(1, (1 << 22) // width)
    xs = np.arange(width) + 0.5
    for y0 in range(0, height, step):
        ys = np.arange(y0, min(height, y0 + step)) + 0.5
        gx, gy = np.meshgrid(xs, ys)
        rays = np.zeros(gx.shape + (6,), np.float32)
        rays[..., 0], rays[..., 1], rays[..., 2], rays[..., 5] = gx, gy, 1.0, -1.0
        ans = scene.cast_rays(o3d.core.Tensor(rays), nthreads=0)
        f = ans["primitive_ids"].numpy().astype(np.int64)
        f[f == np.iinfo(np.uint32).max] = -1
        b = ans["primitive_uvs"].numpy()
        fid[y0:y0 + len(ys)] = f
        bary[y0:y0 + len(ys)] = np.stack([1 - b[..., 0] - b[..., 1], b[..., 0], b[..., 1]], -1)
    return fid, bary


def pad(image: np.ndarray, filled: np.ndarray, px: int) -> np.ndarray:
    """Grow the filled texels (H, W) bool of image (H, W, 3) outwards by ``px`` texels
    (each empty texel within ``px`` takes its nearest filled texel's colour), so bilinear
    filtering and mip-maps do not bleed the empty background into the charts."""
    if filled.all() or not filled.any():
        return image
    dist, lab = cv2.distanceTransformWithLabels((~filled).astype(np.uint8), cv2.DIST_L2, 3,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    # labels number the filled (zero) pixels in scan order
    src = np.flatnonzero(filled.ravel())
    grow = (~filled) & (dist <= px)
    out = image.copy()
    out[grow] = image.reshape(-1, image.shape[2])[src[lab[grow] - 1]]
    return out


def on_background(photo: Photo, xy: np.ndarray) -> np.ndarray:
    """(N,) bool: photo pixel positions xy (N, 2) that ``photo.background`` (the statue
    mask's background near the surface's outline, at the visibility scale; see
    select.view_stats) marks; all False without one."""
    bg = photo.background
    if bg is None or len(xy) == 0:
        return np.zeros(len(xy), bool)
    h, w = bg.shape
    col = np.clip((xy[:, 0] * w / photo.view.width).astype(np.int64), 0, w - 1)
    row = np.clip((xy[:, 1] * h / photo.view.height).astype(np.int64), 0, h - 1)
    return bg[row, col]


def _project32(P: np.ndarray, view) -> np.ndarray:
    """Pixel positions (N, 2) float32 of world points (N, 3) float32 in a pinhole view."""
    M = (view.K @ np.c_[view.R, view.t]).astype(np.float32)
    h = P @ M[:, :3].T + M[:, 3]
    return h[:, :2] / h[:, 2:3]


@dataclass
class _Charts:
    """The atlas layout of a bake: split vertices ``sv`` (S,) with their chart key ``sl``
    (S,; view, or L + view for unseen faces) and faces ``sf`` (M, 3) into them; the
    packed corners (``vmap``, ``uv``, ``cf``), the atlas side and chart count; and per
    covered texel its face ``tf``, barycentric ``tb`` and 3D point ``P``."""
    sv: np.ndarray
    sl: np.ndarray
    sf: np.ndarray
    vmap: np.ndarray
    uv: np.ndarray
    cf: np.ndarray
    size: int
    charts: int
    hit: np.ndarray
    tf: np.ndarray
    tb: np.ndarray
    P: np.ndarray
    t_pack: float


def _layout(V, F, labels, layout, photos, cfg) -> _Charts:
    """Split the surface into one chart per patch (its projection into its view), pack
    the charts into a square power-of-two atlas (mip-maps, older viewers: the packed area
    in its corner) and find the face and 3D point of every texel."""
    import time

    t0 = time.perf_counter()
    seen = labels >= 0
    chart = np.where(seen, labels, layout)
    L = len(photos)
    key = np.where(seen, chart, L + chart)  # unseen faces are their own patches: never levelled with photos
    sv, sl, sf = _split(F, key)
    sview = sl % L
    uv_px = np.zeros((len(sv), 2))
    for j in np.unique(sview):
        s = sview == j
        xy, _ = project(V[sv[s]], photos[j].view.K, photos[j].view.R, photos[j].view.t)
        uv_px[s] = xy
    uv_px[:, 0] += sl * (uv_px[:, 0].max() - uv_px[:, 0].min() + 16)  # keep views apart
    T = cfg.atlas_size
    vmap, cf, uv, (W, H), charts = _pack(uv_px, sf, T, cfg.padding)
    t_pack = time.perf_counter() - t0
    uv = uv * [W / T, H / T]
    fid, bary = raster(uv, cf, T, T)
    hit = fid >= 0
    tf, tb = fid[hit], bary[hit]
    V32 = V.astype(np.float32)
    P = sum(V32[F[tf, k]] * tb[:, k:k + 1] for k in range(3))  # 3D point of each texel (float32)
    return _Charts(sv, sl, sf, vmap, uv, cf, T, charts, hit, tf, tb, P, t_pack)


def _partners(V, F, labels, visible, c: _Charts, L: int):
    """Seam partner of each face (M,; -1 none): the most common other view among its
    corners' copies, if it sees the face; and the blend weight (M, 3) of each corner
    (1/2 at seam vertices, 0 inside)."""
    M, seen = len(F), labels >= 0
    partner, beta = np.full(M, -1), np.zeros((M, 3))
    present = sparse.csr_matrix((np.ones(len(c.sv), bool), (c.sv, c.sl)), shape=(len(V), 2 * L))
    votes = sum(present[F[:, k]].toarray().astype(np.int16) for k in range(3))
    votes[:, L:] = 0  # unseen faces' pseudo-views do not blend
    votes[seen, labels[seen]] = 0
    votes[~seen] = 0
    cand = votes.argmax(1)
    ok = (votes[np.arange(M), cand] > 0) & visible[np.arange(M), np.minimum(cand, L - 1)]
    partner[ok] = cand[ok]
    for k in range(3):
        beta[ok, k] = 0.5 * np.asarray(present[F[ok, k], cand[ok]]).ravel()
    return partner, beta


def _samples(V, labels, partner, photos, c: _Charts, cfg):
    """Per split vertex the blurred photo colour (levelling) and per texel the colour of
    its own view and of its seam partner's, with whether each is background at the
    statue's outline (the mask's say); one photo at a time."""
    L, tl, tp = len(photos), labels[c.tf], partner[c.tf]
    s_col = np.zeros((len(c.sv), 3))
    own, other = np.zeros((len(c.tf), 3), np.float32), np.zeros((len(c.tf), 3), np.float32)
    own_bg, other_bg = np.zeros(len(c.tf), bool), np.zeros(len(c.tf), bool)
    for j in range(L):
        need_s, need_t, need_p = (c.sl == j), (tl == j), (tp == j)
        if not (need_s.any() or need_t.any() or need_p.any()):
            continue
        img = read_rgb(photos[j].path).astype(np.float32)
        v = photos[j].view
        if need_s.any():
            blur = cv2.GaussianBlur(img, (0, 0), cfg.level_blur_px)
            xy, _ = project(V[c.sv[need_s]], v.K, v.R, v.t)
            s_col[need_s] = sample(blur, xy)
        for need, out, bg in ((need_t, own, own_bg), (need_p, other, other_bg)):
            if need.any():
                xy = _project32(c.P[need], v)
                out[need] = sample(img, xy)
                bg[need] = on_background(photos[j], xy)
    return s_col, own, other, own_bg, other_bg


def _seam_offsets(F, partner, g, c: _Charts, L: int):
    """The partner's levelling offsets (M, 3, 3) at each face's corners: its copies of
    those vertices (the face's own where the partner has none)."""
    key = c.sv * 2 * L + c.sl
    order = np.argsort(key)
    gp = np.zeros((len(F), 3, 3))
    pf = np.flatnonzero(partner >= 0)
    for k in range(3):
        want = F[pf, k] * 2 * L + partner[pf]
        pos = np.clip(np.searchsorted(key[order], want), 0, len(key) - 1)
        found = key[order][pos] == want
        gp[pf, k] = np.where(found[:, None], g[order[pos]], g[c.sf[pf, k]])
    return gp


def bake(V: np.ndarray, F: np.ndarray, labels: np.ndarray, layout: np.ndarray, photos: list[Photo],
         vertex_rgb: np.ndarray, visible: np.ndarray, cfg, levelling: bool = True,
         blending: bool = True) -> Texture:
    """Texture atlas of faces F (M, 3) of vertices V (N, 3) textured from views
    ``labels`` (M,) (-1: unseen, coloured by ``vertex_rgb`` (N, 3), the fused cloud's
    colours). ``layout`` (M,) is the view whose projection gives each face's chart
    (= labels where seen); ``visible`` (M, L) bool says which views see a face (for
    blending). With ``levelling``, ``cfg.level_mode`` says how: per-photo gains
    (:func:`view_gains`), the seam offsets of :func:`level`, or both; with
    ``blending`` faces at a seam are blended with the neighbouring patch's view
    (weight 1/2 at seam vertices, 0 at inner vertices)."""
    import time

    t0 = time.perf_counter()
    L = len(photos)
    c = _layout(V, F, labels, layout, photos, cfg)
    partner, beta = _partners(V, F, labels, visible, c, L) if blending else (np.full(len(F), -1), np.zeros((len(F), 3)))
    s_col, own, other, own_bg, other_bg = _samples(V, labels, partner, photos, c, cfg)
    tf, tb, tl, tp = c.tf, c.tb, labels[c.tf], partner[c.tf]
    # an own texel on background takes the seam partner's photo if that sees statue there,
    # else the fused cloud's colour, like a face no photo sees
    swap = own_bg & (tp >= 0) & ~other_bg
    cloud = (tl < 0) | (own_bg & ~swap)
    own[cloud] = (vertex_rgb[F[tf[cloud]]] * tb[cloud][..., None]).sum(1)
    g, gain, t_level = np.zeros((len(c.sv), 3)), None, 0.0
    photo_s, sview = c.sl < L, c.sl % L
    if levelling and cfg.level_mode in ("view", "view+vertex"):
        t1 = time.perf_counter()
        gain = view_gains(c.sv, sview, s_col, L, valid=photo_s).astype(np.float32)
        seen_t, has_pt = (tl >= 0) & ~cloud, tp >= 0
        own[seen_t] *= gain[tl[seen_t]]
        other[has_pt] *= gain[tp[has_pt]]
        s_col[photo_s] *= gain[sview[photo_s]]
        t_level += time.perf_counter() - t1
        logger.info("texture: view gains %.3f..%.3f", gain.min(), gain.max())
    if levelling and cfg.level_mode in ("vertex", "view+vertex"):
        t1 = time.perf_counter()
        g = level(c.sv, c.sl, c.sf, np.where(photo_s[:, None], s_col, 0.0), cfg.level_smooth,
                  robust=cfg.level_robust, valid=photo_s)
        g[~photo_s] = 0
        t_level += time.perf_counter() - t1
    g32 = g.astype(np.float32)
    col = own + sum(g32[c.sf[tf, k]] * tb[:, k:k + 1] for k in range(3))
    has_p = tp >= 0
    if has_p.any():
        gp = _seam_offsets(F, partner, g, c, L)
        wb = np.where(other_bg[has_p], 0.0, (beta[tf[has_p]] * tb[has_p]).sum(1))
        wb[swap[has_p]] = 1.0
        other_l = other[has_p] + (gp[tf[has_p]] * tb[has_p][..., None]).sum(1)
        col[has_p] = (1 - wb)[:, None] * col[has_p] + wb[:, None] * other_l
    T = c.size
    image = np.zeros((T, T, 3), np.float32)
    image[c.hit] = col
    image = np.clip(np.round(pad(image, c.hit, cfg.padding + 2)), 0, 255).astype(np.uint8)
    info = {"charts": int(c.charts), "atlas": [T, T], "texels_used": float(c.hit.mean()),
            "texels_off_background": int(own_bg.sum()),
            "view_gains": None if gain is None else np.round(gain, 4).tolist(),
            "seconds": {"pack": round(c.t_pack, 2), "level": round(t_level, 2),
                        "bake": round(time.perf_counter() - t0, 2)}}
    logger.info("texture: atlas %dx%d, %d charts, %.0f %% of texels used", T, T, c.charts, 100 * c.hit.mean())
    return Texture(c.sv[c.vmap], c.uv, c.cf, image, labels.copy(), info)


def uv_at(tex: Texture, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Atlas positions (N, 2) in pixels of points given by face (N,) and barycentric (N, 3)."""
    H, W = tex.image.shape[:2]
    uv = (tex.uv[tex.faces[face]] * bary[..., None]).sum(1)
    return uv * [W, H]


def render(tex: Texture, scene, view, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Render the textured mesh (``scene``: its surface's ray caster) into ``view``:
    (h, w, 3) float32 RGB and the (h, w) bool mask of pixels that hit it."""
    from .select import cast_view

    fid, _, b = cast_view(scene, view, scale)
    hit = fid >= 0
    bary = np.stack([1 - b[..., 0] - b[..., 1], b[..., 0], b[..., 1]], -1)[hit]
    out = np.zeros(fid.shape + (3,), np.float32)
    out[hit] = sample(tex.image.astype(np.float32), uv_at(tex, fid[hit], bary))
    return out, hit


def seam_cost(tex: Texture, V: np.ndarray, F: np.ndarray, adj: np.ndarray, edges: np.ndarray) -> dict:
    """Colour jump across the seams of a texture: for every edge (shared by faces adj
    (E, 2), vertices edges (E, 2)) whose faces have different labels, the mean absolute
    RGB difference (0-255) between the two sides, sampled in the atlas 10 % inside each
    face at the edge's midpoint. Returns the sum over seam edges, their count and mean."""
    seam = tex.labels[adj[:, 0]] != tex.labels[adj[:, 1]]
    if not seam.any():
        return {"seam_cost": 0.0, "seam_edges": 0, "seam_mean": 0.0}
    img = tex.image.astype(np.float32)
    side = []
    for k in (0, 1):
        f = adj[seam, k]
        corners = F[f]
        b = np.where(corners == edges[seam, 0, None], 0.45, 0.0) + np.where(corners == edges[seam, 1, None], 0.45, 0.0)
        b = np.where(b == 0, 0.1, b)
        side.append(sample(img, uv_at(tex, f, b)))
    jump = np.abs(side[0] - side[1]).mean(1)
    return {"seam_cost": float(jump.sum()), "seam_edges": int(seam.sum()), "seam_mean": float(jump.mean())}
