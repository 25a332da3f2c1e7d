"""``heritage3d texture``: the indexed model -> a textured, part-labelled mesh.

Surface (screened Poisson of the fused cloud, density trim, cleaning, quadric
decimation to the budget), part label per face (majority of the nearest labelled
model points), view per face (MRF: data term from visibility, resolution, viewing
angle and sharpness, Potts smoothness, graph-cut alpha-expansion), seam levelling
(sparse least squares) and blending, xatlas atlas. Writes, each file atomically::

    WS/exports/textured.glb            one node/mesh/primitive per part instance, named by part
    WS/exports/textured.obj .mtl .png  the same mesh (one group per part) and its atlas
    WS/report/texture.json             parameters, sizes, patches, seam cost, timings
    WS/model/parts.csv/.parquet        + columns texture_area (m^2), texture_primitive

Photos: with ``images`` (a folder of the original photos) and an undistorted
original camera model (PINHOLE / SIMPLE_PINHOLE in ``WS/sparse``), the original
photos at full resolution; otherwise the undistorted dense images
(``WS/dense/images``), which for a distorted camera model are the only photos that
fit a pinhole projection.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Literal

import numpy as np

from .. import logger
from ..core.config import Config, setting
from ..core.errors import InputError
from ..core.workspace import Workspace

BUDGETS = {"ar": (100_000, 2048), "archive": (None, 4096)}
MIN_FACES = 1000


class TextureConfig(Config, name="texture"):
    """Options of ``heritage3d texture``."""

    budget: str | int = setting("ar", "ar (~100 k faces, 2048 atlas), archive (full resolution, 4096 atlas) or a "
                                      "face count (>= 1000).")
    texture_size: int | None = setting(None, "Atlas side in pixels (default: from the budget).")
    views_per_face: int = setting(8, "Candidate views per face (the best by quality).")
    method: Literal["mrf", "best"] = setting(
        "mrf", "mrf: graph-cut view selection with seam levelling; best: best view per face, no levelling.")
    levelling: bool = setting(True, "Global seam levelling (off with --method best).")
    blending: bool = setting(True, "Local blending at seams (off with --method best).")
    images: str | None = setting(None, "The original photos (full resolution; used when their camera model has "
                                       "no distortion; default: the dense images).")
    masks: str = setting("auto", "Statue masks at the surface's outline, so no background pixel textures it: "
                                 "auto (WS/segments when it has probs/), off, or a segments folder.")
    mask_band: int = setting(12, "Masks count within this many photo px of the surface's outline in a view.",
                             cli=False)
    trim_quantile: float = setting(0.1, "Poisson vertices of the lowest density share (and far from the points) "
                                        "are removed.", cli=False)
    min_component: float = setting(0.01, "Surface pieces with fewer faces than this share are removed.", cli=False)
    poisson_depth: int | None = setting(None, "Poisson octree depth (default: one cell per fused voxel, 5..10).",
                                        cli=False)
    visibility_max_size: int = setting(1600, "Visibility is ray cast at most this many px per side.", cli=False)
    depth_tolerance: float = setting(0.02, "Relative: MVS depth this much nearer occludes the face.", cli=False)
    visibility_tolerance: float = setting(0.005, "Relative: the surface's own depth (+ 2 px of slant).", cli=False)
    min_share: float = setting(0.5, "A view must see this share of a face's 4 test points.", cli=False)
    min_cos: float = setting(0.1, "... at a viewing angle below ~84 degrees.", cli=False)
    level_mode: Literal["view", "vertex", "view+vertex"] = setting(
        "view", "Levelling: view (one colour gain per photo, from all its seams), vertex (an offset per seam "
                "vertex; costs detail where photos differ by texture, not exposure) or both.", cli=False)
    sharpness_weight: float = setting(0.5, "Exponent of relative sharpness in the view quality.", cli=False)
    smoothness: float = setting(3.0, "Potts weight per shared edge (data costs are in [0, 1]).", cli=False)
    level_smooth: float = setting(1.0, "Levelling: weight of offset differences along patch edges.", cli=False)
    level_blur_px: float = setting(1.0, "Levelling: Gaussian sigma of the photos sampled at vertices.", cli=False)
    level_robust: float = setting(0.0, "Levelling: drop seam pairs with steps > this x median (0 = keep).",
                                  cli=False)
    padding: int = setting(4, "Atlas texels between charts (and grown around them).", cli=False)
    label_neighbors: int = setting(8, "Model points voting for a face's part.", cli=False)

    def check(self):
        if self.views_per_face < 1:
            raise InputError(f"views_per_face must be >= 1, got {self.views_per_face}")


default_conf = TextureConfig.defaults()  # derived, for reading only


def check_conf(conf: dict | None) -> dict:
    """The full configuration (:class:`TextureConfig`) plus the budget's ``faces`` and
    the atlas size; unknown keys and bad budgets are one-line errors."""
    conf = TextureConfig.resolve(conf)
    faces, size = budget(conf["budget"])
    conf["faces"] = faces
    conf["texture_size"] = int(conf["texture_size"] or size)
    if not 64 <= conf["texture_size"] <= 16384:
        raise InputError(f"--texture-size must be 64..16384, got {conf['texture_size']}")
    return conf


def budget(value) -> tuple[int | None, int]:
    """(target faces or None for full resolution, atlas side) of a budget name or count."""
    if str(value) in BUDGETS:
        return BUDGETS[str(value)]
    try:
        faces = int(value)
    except (TypeError, ValueError):
        raise InputError(f"--budget must be ar, archive or a face count, got {value!r}") from None
    if faces < MIN_FACES:
        raise InputError(f"--budget {faces}: below the minimum of {MIN_FACES} faces")
    return faces, 2048 if faces <= 200_000 else 4096


def photos_of(ws: Workspace, images: Path | None) -> tuple[list, str]:
    """The photos to texture from (see the module doc) and which source was used."""
    import cv2
    import pycolmap

    from ..core.colmap_io import View, camera_matrix, read_views
    from .select import Photo

    if not (ws.sparse / "images.bin").exists() and not (ws.sparse / "images.txt").exists():
        raise InputError(f"{ws.sparse}: no camera model in the workspace (run reconstruct first)")
    dense = read_views(ws.sparse)
    originals = {}
    source = "dense"
    if images is not None:
        images = Path(images)
        if not images.is_dir():
            raise InputError(f"{images}: not a folder of photos")
        orig = ws.root / "sparse"
        if (orig / "images.bin").exists():
            rec = pycolmap.Reconstruction(str(orig))
            distorted = set()
            for img in rec.images.values():
                cam = rec.cameras[img.camera_id]
                if img.name not in dense:
                    continue
                if cam.model.name not in ("PINHOLE", "SIMPLE_PINHOLE"):
                    distorted.add(img.name)
                    continue
                d = dense[img.name]
                originals[img.name] = View(img.name, camera_matrix(cam), d.R, d.t, cam.width, cam.height)
            if distorted:
                logger.warning("texture: %d views have a distorted camera model; their undistorted dense "
                               "images are used", len(distorted))
        else:  # a workspace without an original model (ground truth): dense = original cameras
            originals = dict(dense)
        source = "original" if originals else "dense"
    out = []
    for name, v in sorted(dense.items()):
        view, path = (originals[name], images / name) if name in originals else (v, ws.images / name)
        if not path.exists():
            raise InputError(f"{path}: photo missing (the camera model has {name})")
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(f"{path}: not a readable image")
        if img.shape[:2] != (view.height, view.width):
            raise InputError(f"{path}: photo is {img.shape[1]}x{img.shape[0]}, its camera is "
                             f"{view.width}x{view.height}")
        out.append(Photo(name, view, path, ws.depth_map(name)))
    if not out:
        raise InputError(f"{ws.sparse}: no registered views")
    return out, source


def face_parts(V: np.ndarray, F: np.ndarray, xyz: np.ndarray, part: np.ndarray, k: int):
    """Part id (M,) of each face: the majority among the part ids (N,) of the ``k`` model
    points (N, 3) nearest its centroid; confidence (M,) = that majority's share."""
    from scipy.spatial import cKDTree

    k = min(k, len(xyz))
    _, nn = cKDTree(xyz).query(V[F].mean(1), k=k)
    nn = nn.reshape(len(F), k)
    ids, inv = np.unique(part, return_inverse=True)
    votes = np.zeros((len(F), len(ids)), np.int32)
    np.add.at(votes, (np.repeat(np.arange(len(F)), k), inv[nn].ravel()), 1)
    best = votes.argmax(1)
    return ids[best], votes.max(1) / k


class Context:
    """What view selection needs of a surface (V (N, 3), F (M, 3)) and its photos:
    face normals and areas, edge adjacency, per-(face, view) statistics."""

    def __init__(self, V, F, photos, conf):
        from .select import view_stats
        from .surface import face_adjacency, face_normals

        self.V, self.F, self.photos = V, F, photos
        self.normals, self.areas = face_normals(V, F)
        self.adj, self.edges = face_adjacency(F)
        self.edge_len = np.linalg.norm(V[self.edges[:, 0]] - V[self.edges[:, 1]], axis=1)
        self.stats = view_stats(V, F, self.normals, photos, conf)
        cos = np.abs(self.normals @ np.stack([p.view.R[2] for p in photos], 1))
        self.layout = cos.argmax(1)  # chart view of faces no photo sees

    def select(self, conf: dict, method: str | None = None, exclude=()) -> np.ndarray:
        """View per face (M,), -1 where none sees it."""
        from .select import alpha_expansion, best_view, data_cost

        cost = data_cost(self.stats, conf, exclude)
        if (method or conf["method"]) == "best":
            return best_view(cost)
        # Potts weight per edge relative to the mean edge length: finer meshes have
        # more edges per seam length, and the same boundary should cost the same
        w = self.edge_len / max(self.edge_len.mean(), 1e-30)
        return alpha_expansion(cost, self.adj, w, conf["smoothness"])

    def visible(self, conf: dict) -> np.ndarray:
        from .select import INVISIBLE, data_cost

        return data_cost(self.stats, {**conf, "views_per_face": 0}) < INVISIBLE


def texture_surface(ctx: Context, conf: dict, vertex_rgb: np.ndarray, method: str | None = None,
                    exclude=(), levelling: bool | None = None, blending: bool | None = None):
    """Select views and bake the atlas; returns (Texture, seconds of selection)."""
    from .atlas import bake

    t0 = time.perf_counter()
    labels = ctx.select(conf, method, exclude)
    t_sel = time.perf_counter() - t0
    lev = conf["levelling"] if levelling is None else levelling
    ble = conf["blending"] if blending is None else blending
    tex = bake(ctx.V, ctx.F, labels, ctx.layout, ctx.photos, vertex_rgb, ctx.visible(conf), conf,
               levelling=lev, blending=ble)
    return tex, t_sel


def build_surface(model: dict, conf: dict) -> tuple[np.ndarray, np.ndarray]:
    """The decimated, cleaned Poisson surface (V (N, 3), F (M, 3)) of a read model."""
    from .surface import decimate, poisson_surface

    pts = model["points"]
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64)
    nrm = np.stack([pts["nx"], pts["ny"], pts["nz"]], 1).astype(np.float64)
    if len(xyz) < 100:
        raise InputError(f"model: only {len(xyz)} points, too few for a surface")
    spacing = float(model["manifest"].get("voxel_size") or 0) or _spacing(xyz)
    depth = conf["poisson_depth"]
    if depth is None and conf["faces"] is not None:
        # an octree of depth d over the extent E has cells of E / 2^d, and a surface of
        # area A ~ (points x spacing^2) gets ~2 A / cell^2 faces: no deeper than needed for
        # about the budget before decimation (Poisson time grows ~4x per level)
        extent = float(np.max(xyz.max(0) - xyz.min(0)))
        need = int(np.ceil(np.log2(max(extent / max(spacing, 1e-12), 2))))
        area = len(xyz) * spacing ** 2
        budget_depth = int(np.ceil(0.5 * np.log2(max(0.5 * conf["faces"] * extent ** 2 / area, 2))))
        depth = int(np.clip(min(need, budget_depth), 5, 10))
    V, F = poisson_surface(xyz, nrm, spacing, depth, conf["trim_quantile"], conf["min_component"])
    if len(F) == 0:
        raise InputError("model: Poisson reconstruction gave no surface")
    return decimate(V, F, conf["faces"])


def _spacing(xyz: np.ndarray) -> float:
    from scipy.spatial import cKDTree

    d, _ = cKDTree(xyz).query(xyz[:: max(1, len(xyz) // 2000)], k=2)
    return float(np.median(d[:, 1]))


def main(conf: dict | None, workspace: Path) -> Path:
    """Texture the indexed model of ``workspace`` (see the module doc); returns
    ``WS/exports/textured.glb``."""
    return run(conf, workspace)[0]


def run(conf: dict | None, workspace: Path) -> tuple[Path, Context, np.ndarray]:
    """:func:`main`, also returning the view-selection context and the surface's
    vertex colours from the fused cloud (for benchmarks that re-texture the surface)."""
    from ..index import read_model
    from ..core.io import atomic_file, write_json
    from .atlas import patches, seam_cost
    from .write import png_bytes, split_parts, write_glb, write_obj

    conf = check_conf(conf)
    ws = Workspace(workspace)
    t0 = time.perf_counter()
    model = read_model(ws.model)
    photos, source = photos_of(ws, conf["images"])
    from .masks import attach_masks

    masked = attach_masks(ws, photos, conf["masks"])
    logger.info("texture %s: %d photos (%s, %d with statue masks), budget %s, atlas %d", ws.root, len(photos),
                source, masked, conf["budget"], conf["texture_size"])
    times = {}
    V, F = build_surface(model, conf)
    times["surface"] = time.perf_counter() - t0
    pts = model["points"]
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], 1)
    face_part, face_conf = face_parts(V, F, xyz, pts["scalar_part"], conf["label_neighbors"])
    t = time.perf_counter()
    ctx = Context(V, F, photos, conf)
    times["visibility"] = time.perf_counter() - t
    rgb = np.stack([pts["red"], pts["green"], pts["blue"]], 1).astype(np.float64)
    from scipy.spatial import cKDTree
    vertex_rgb = rgb[cKDTree(xyz).query(V)[1]]
    t = time.perf_counter()
    tex, times["selection"] = texture_surface(ctx, conf, vertex_rgb)
    times["bake"] = time.perf_counter() - t - times["selection"]

    t = time.perf_counter()
    table = model["parts"]
    names = dict(zip(table["part_id"].astype(int), table["name"]))
    corner_part = face_part  # faces keep their order through the atlas
    parts = split_parts(tex.faces, corner_part, names)
    positions = V[tex.vmap]
    png = png_bytes(tex.image)  # encoded once for both files
    glb = write_glb(ws.exports / "textured.glb", positions, tex.uv, parts, tex.image, png)
    written = [glb, *write_obj(ws.exports / "textured.obj", positions, tex.uv, parts, tex.image, png)]
    times["write"] = time.perf_counter() - t

    # part table: the textured surface area of each part and its GLB primitive
    area = {pid: float(ctx.areas[face_part == pid].sum()) for pid, *_ in parts}
    prim = {pid: f"exports/textured.glb#/meshes/{i}/primitives/0" for i, (pid, *_) in enumerate(parts)}
    table = table.copy()
    table["texture_area"] = [area.get(int(p), 0.0) for p in table["part_id"]]
    table["texture_primitive"] = [prim.get(int(p), "") for p in table["part_id"]]
    with atomic_file(ws.model / "parts.csv") as tmp:
        table.to_csv(tmp, index=False, float_format="%.6g")
    with atomic_file(ws.model / "parts.parquet") as tmp:
        table.to_parquet(tmp, index=False)

    seam = seam_cost(tex, V, F, ctx.adj, ctx.edges)
    times["total"] = time.perf_counter() - t0
    report = {"workspace": str(ws.root), "photos": source, "views": len(photos), "masked_views": masked,
              "parameters": {k: (str(v) if isinstance(v, Path) else v) for k, v in conf.items()},
              "vertices": int(len(V)), "faces": int(len(F)),
              "unseen_faces": int((tex.labels < 0).sum()),
              "views_used": int(len(set(tex.labels[tex.labels >= 0].tolist()))),
              "patches": patches(F, ctx.adj, tex.labels), **seam, **tex.info,
              "parts": {names.get(pid, str(pid)): {"faces": int(len(f)), "area": area[pid],
                                                   "mean_confidence": float(face_conf[face_part == pid].mean())}
                        for pid, _, _, f in parts},
              "files": {p.name: p.stat().st_size for p in written},
              "seconds": {k: round(v, 2) for k, v in times.items()}}
    write_json(ws.report / "texture.json", report)
    logger.info("texture: %d faces, %d patches, seam cost %.0f, %.1f s -> %s", len(F), report["patches"],
                seam["seam_cost"], times["total"], glb)
    return glb, ctx, vertex_rgb
