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

import dataclasses
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .. import logger
from ..core.errors import InputError
from ..core.workspace import Workspace
from ..core.reruns import Rerun, file_record
from .config import TextureConfig

if TYPE_CHECKING:
    from ..index import IndexedModel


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
        orig = ws.sfm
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

    def __init__(self, V, F, photos, cfg: TextureConfig):
        from .select import view_stats
        from .surface import face_adjacency, face_normals

        self.V, self.F, self.photos = V, F, photos
        self.normals, self.areas = face_normals(V, F)
        self.adj, self.edges = face_adjacency(F)
        self.edge_len = np.linalg.norm(V[self.edges[:, 0]] - V[self.edges[:, 1]], axis=1)
        self.stats = view_stats(V, F, self.normals, photos, cfg)
        cos = np.abs(self.normals @ np.stack([p.view.R[2] for p in photos], 1))
        self.layout = cos.argmax(1)  # chart view of faces no photo sees

    def select(self, cfg: TextureConfig, method: str | None = None, exclude=()) -> np.ndarray:
        """View per face (M,), -1 where none sees it."""
        from .select import alpha_expansion, best_view, data_cost

        cost = data_cost(self.stats, cfg, exclude)
        if (method or cfg.method) == "best":
            return best_view(cost)
        # Potts weight per edge relative to the mean edge length: finer meshes have
        # more edges per seam length, and the same boundary should cost the same
        w = self.edge_len / max(self.edge_len.mean(), 1e-30)
        return alpha_expansion(cost, self.adj, w, cfg.smoothness)

    def visible(self, cfg: TextureConfig) -> np.ndarray:
        from .select import INVISIBLE, data_cost

        return data_cost(self.stats, dataclasses.replace(cfg, views_per_face=0)) < INVISIBLE


def texture_surface(ctx: Context, cfg: TextureConfig, vertex_rgb: np.ndarray, method: str | None = None,
                    exclude=(), levelling: bool | None = None, blending: bool | None = None):
    """Select views and bake the atlas; returns (Texture, seconds of selection)."""
    from .atlas import bake

    t0 = time.perf_counter()
    labels = ctx.select(cfg, method, exclude)
    t_sel = time.perf_counter() - t0
    lev = cfg.levelling if levelling is None else levelling
    ble = cfg.blending if blending is None else blending
    tex = bake(ctx.V, ctx.F, labels, ctx.layout, ctx.photos, vertex_rgb, ctx.visible(cfg), cfg,
               levelling=lev, blending=ble)
    return tex, t_sel


def build_surface(model: IndexedModel, cfg: TextureConfig) -> tuple[np.ndarray, np.ndarray]:
    """The decimated, cleaned Poisson surface (V (N, 3), F (M, 3)) of a read model."""
    from .surface import decimate, poisson_surface

    pts = model.points
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64)
    nrm = np.stack([pts["nx"], pts["ny"], pts["nz"]], 1).astype(np.float64)
    if len(xyz) < 100:
        raise InputError(f"model: only {len(xyz)} points, too few for a surface")
    spacing = float(model.manifest.get("voxel_size") or 0) or _spacing(xyz)
    depth = cfg.poisson_depth
    if depth is None and cfg.faces is not None:
        # an octree of depth d over the extent E has cells of E / 2^d, and a surface of
        # area A ~ (points x spacing^2) gets ~2 A / cell^2 faces: no deeper than needed for
        # about the budget before decimation (Poisson time grows ~4x per level)
        extent = float(np.max(xyz.max(0) - xyz.min(0)))
        need = int(np.ceil(np.log2(max(extent / max(spacing, 1e-12), 2))))
        area = len(xyz) * spacing ** 2
        budget_depth = int(np.ceil(0.5 * np.log2(max(0.5 * cfg.faces * extent ** 2 / area, 2))))
        depth = int(np.clip(min(need, budget_depth), 5, 10))
    V, F = poisson_surface(xyz, nrm, spacing, depth, cfg.trim_quantile, cfg.min_component)
    if len(F) == 0:
        raise InputError("model: Poisson reconstruction gave no surface")
    return decimate(V, F, cfg.faces)


def _spacing(xyz: np.ndarray) -> float:
    from scipy.spatial import cKDTree

    d, _ = cKDTree(xyz).query(xyz[:: max(1, len(xyz) // 2000)], k=2)
    return float(np.median(d[:, 1]))


RECORD = "texture.json"  # in WS/report: the options, the model's digest and the report


def _rerun(ws: Workspace, cfg: TextureConfig) -> Rerun:
    return Rerun.of("texture", ws.report / RECORD, ws.exports / "textured.glb", cfg,
                    {"model": file_record(ws.model / "manifest.json")})


def main(cfg: TextureConfig | dict | None, workspace: Path, overwrite: bool = False) -> Path:
    """Texture the indexed model of ``workspace`` (see the module doc); returns
    ``WS/exports/textured.glb``. A mesh made with the same options from the same model
    is kept; other options are refused unless ``overwrite``."""
    from ..index import read_model

    cfg = _effective(TextureConfig.from_dict(cfg))
    ws = Workspace(workspace)
    model = read_model(ws.model)  # no model: the one-line error before the record is read
    rerun = _rerun(ws, cfg)
    plan = rerun.plan(overwrite, output_exists=rerun.output.exists())
    saved = rerun.saved() or {}
    # the record is in WS/report: files deleted since are made again, not reported as there
    files = saved.get("files") or {}
    if plan == "same" and saved.get("complete") and files and all((ws.exports / f).exists() for f in files):
        logger.info("texture: %s is up to date (same options and model)", rerun.output)
        return rerun.output
    photos = photos_of(ws, cfg.images)  # bad photos: refused before the record changes
    rerun.save(complete=False)  # a killed run leaves this: its rerun redoes the mesh
    glb, _, _, report = _texture(cfg, ws, model, *photos)
    rerun.save(complete=True, **report)
    return glb


def _effective(cfg: TextureConfig) -> TextureConfig:
    """``method: best`` is the baseline: one view per face, so no levelling and no blending."""
    return dataclasses.replace(cfg, levelling=False, blending=False) if cfg.method == "best" else cfg


def run(cfg: TextureConfig | dict | None, workspace: Path) -> tuple[Path, Context, np.ndarray, dict]:
    """:func:`main` without the rerun record: always computes. Also returns the
    view-selection context, the surface's vertex colours from the fused cloud (for
    benchmarks that re-texture the surface) and the report."""
    from ..index import read_model

    cfg = _effective(TextureConfig.from_dict(cfg))
    ws = Workspace(workspace)
    model = read_model(ws.model)
    return _texture(cfg, ws, model, *photos_of(ws, cfg.images))


def _texture(cfg: TextureConfig, ws: Workspace, model: IndexedModel, photos: list, source: str):
    """The surface, view selection, atlas and files of :func:`run`."""
    from scipy.spatial import cKDTree

    from .masks import attach_masks

    t0 = time.perf_counter()
    masked = attach_masks(ws, photos, cfg.masks)
    logger.info("texture %s: %d photos (%s, %d with statue masks), budget %s, atlas %d", ws.root, len(photos),
                source, masked, cfg.budget, cfg.atlas_size)
    times = {}
    V, F = build_surface(model, cfg)
    times["surface"] = time.perf_counter() - t0
    pts = model.points
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], 1)
    face_part, face_conf = face_parts(V, F, xyz, pts["scalar_part"], cfg.label_neighbors)
    t = time.perf_counter()
    ctx = Context(V, F, photos, cfg)
    times["visibility"] = time.perf_counter() - t
    rgb = np.stack([pts["red"], pts["green"], pts["blue"]], 1).astype(np.float64)
    vertex_rgb = rgb[cKDTree(xyz).query(V)[1]]
    t = time.perf_counter()
    tex, times["selection"] = texture_surface(ctx, cfg, vertex_rgb)
    times["bake"] = time.perf_counter() - t - times["selection"]
    glb, written, parts, area = _write(ws, model, V, tex, ctx, face_part, times)
    per_part = {name: {"faces": int(len(f)), "area": area[pid],
                       "mean_confidence": float(face_conf[face_part == pid].mean())} for pid, name, _, f in parts}
    report = {"workspace": str(ws.root), "photos": source, "views": len(photos), "masked_views": masked,
              "parameters": cfg.to_dict(), **_surface_report(V, F, tex, ctx), "parts": per_part,
              "files": {p.name: p.stat().st_size for p in written}}
    times["total"] = time.perf_counter() - t0
    report["seconds"] = {k: round(v, 2) for k, v in times.items()}
    logger.info("texture: %d faces, %d patches, seam cost %.0f, %.1f s -> %s", len(F), report["patches"],
                report["seam_cost"], times["total"], glb)
    return glb, ctx, vertex_rgb, report


def _write(ws: Workspace, model: IndexedModel, V, tex, ctx: Context, face_part, times: dict):
    """The GLB, the OBJ and the part table's texture columns; returns (glb, files, parts, area per part)."""
    from ..core.io import atomic_file
    from .write import png_bytes, split_parts, write_glb, write_obj

    t = time.perf_counter()
    table = model.parts
    names = dict(zip(table["part_id"].astype(int), table["name"]))
    parts = split_parts(tex.faces, face_part, names)  # faces keep their order through the atlas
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
    return glb, written, parts, area


def _surface_report(V, F, tex, ctx: Context) -> dict:
    """Sizes, patches, seams and the atlas figures of a textured surface (``texture.json``)."""
    from .atlas import patches, seam_cost

    return {"vertices": int(len(V)), "faces": int(len(F)), "unseen_faces": int((tex.labels < 0).sum()),
            "views_used": int(len(set(tex.labels[tex.labels >= 0].tolist()))),
            "patches": patches(F, ctx.adj, tex.labels), **seam_cost(tex, V, F, ctx.adj, ctx.edges), **tex.info}
