"""``heritage3d export``: the indexed model -> PLY, LAS/LAZ, E57, STL/3MF, GLB, IIIF and
an archive deposit in ``WS/exports/``.

=========  =================================================================
ply        ``exports/points.ply``: the labelled cloud of the selected parts
las        ``exports/points.las``: LAS 1.4 point format 7 (RGB), classification =
           label id, a classification-lookup VLR naming each class (LAS allows
           letters, digits and spaces: ``left_hand`` is stored as ``left hand``),
           extra bytes ``confidence`` (float32), ``views`` (uint16), ``part`` (int32)
laz        ``exports/points.laz``: the same LAS 1.4, LASzip-compressed (lazrs)
e57        ``exports/points.e57``: one Data3D per part instance, the views as
           Images2D, the statue frame as coordinate metadata (:mod:`.e57`)
stl, 3mf   ``exports/parts/<part>.stl|.3mf``: one watertight mesh per part instance
glb        ``exports/model.glb``: part meshes in their label colours (nodes named by
           part) and the body as a coloured point cloud, for AR viewers
iiif       ``exports/iiif/manifest.json``: IIIF Presentation 3, the parts on every
           photo as Web Annotations (:mod:`.iiif`; writes ``glb`` too, linked)
deposit    ``exports/deposit/`` and ``deposit.zip``: a BagIt bag of the exports with
           ``metadata.json`` and a README (:mod:`.deposit`), rebuilt on each request
=========  =================================================================

Units: the model is taken to be in metres times ``scale`` (``heritage3d synth``
scenes are metric; an SfM model is only known up to scale unless it was scaled),
and written in ``units`` (m, cm or mm).
"""
from __future__ import annotations

import shutil
from pathlib import Path
from typing import Literal

import numpy as np

from .. import logger
from ..core.config import Config, setting
from ..core.errors import InputError
from ..index import IndexedModel, read_model
from ..core.io import atomic_file, write_ply
from ..core.mesh import part_mesh
from ..core.reruns import Rerun, file_record
from ..core.workspace import Workspace

FORMATS = ("ply", "las", "laz", "e57", "stl", "3mf", "glb", "iiif", "deposit")  # written in this order
UNITS = {"m": 1.0, "cm": 100.0, "mm": 1000.0}
RECORD = "export.json"  # in WS/exports: the config, model and files of the export there


class ExportConfig(Config, name="export"):
    """Options of ``heritage3d export`` (the export stage of ``run``)."""

    formats: list[str] = setting(["ply"], "Comma-separated: ply, las, laz, e57, stl, 3mf, glb, iiif, deposit.",
                                 option="format")
    parts: list[str] | None = setting(None, "Comma-separated part or label names (default: all).")
    units: Literal["m", "cm", "mm"] = setting("m", "Units of the files written.")
    scale: float = setting(1.0, "Metres per model unit (SfM models are up to scale).")
    poisson_depth: int | None = setting(None, "Poisson octree depth of the part meshes (default: from the "
                                              "part's extent / point spacing, 5..9).")
    trim_quantile: float = setting(0.05, "Poisson vertices of the lowest density share are trimmed.")
    images: str | None = setting(None, "The original photos (iiif canvases, deposit EXIF); default: the "
                                       "workspace's copies (WS/images, WS/dense/images).")
    iiif_base_url: str = setting("http://127.0.0.1:8000/", "iiif: the URL WS/exports/iiif/ is published at "
                                                           "(the manifest's ids and links start with it).")

    def check(self):
        bad = [f for f in self.formats if f not in FORMATS]
        if bad or not self.formats:
            raise InputError(f"formats: unknown {', '.join(bad) or '(none given)'} "
                             f"(choose from {', '.join(FORMATS)})")
        if not self.scale > 0:
            raise InputError(f"scale must be positive, got {self.scale}")
        if not str(self.iiif_base_url).startswith(("http://", "https://")):
            raise InputError(f"iiif-base-url must be an http(s) URL, got {self.iiif_base_url!r}")
        if self.images is not None and not Path(self.images).is_dir():
            raise InputError(f"{self.images}: --images is not a folder of photos")


OURS = ("points.ply", "points.las", "points.laz", "points.e57", "model.glb", "parts", "iiif", "deposit",
        "deposit.zip")  # what export writes in WS/exports (texture writes its own files there)


def _rerun(ws: Workspace, cfg: ExportConfig) -> Rerun:
    """Export's record, ``WS/exports/export.json``: the options but ``formats`` (more
    formats add files, they change none), the model's digests, and the files per format."""
    options = {k: v for k, v in ExportConfig.outcome(cfg.to_dict()).items() if k != "formats"}
    return Rerun("export", ws.exports / RECORD, ws.exports, options, _inputs(ws))


def _rerun_plan(ws: Workspace, rerun: Rerun, requested: list[str], overwrite: bool) -> dict[str, list[str]]:
    """The files already exported per requested format with these options and model
    (none after ``overwrite``, which clears export's files first). Other options are
    refused, and so are export files that no record explains."""
    old = rerun.saved() or {}
    if overwrite:
        for f in [p for files in (old.get("files") or {}).values() for p in files]:
            (ws.root / f).unlink(missing_ok=True)
        for d in ("parts", "iiif", "deposit"):
            shutil.rmtree(ws.exports / d, ignore_errors=True)
        rerun.path.unlink(missing_ok=True)
        return {}
    rerun.plan(output_exists=any((ws.exports / n).exists() for n in OURS))
    files = old.get("files") or {}
    return {f: files[f] for f in requested if f in files and f != "deposit"}  # the deposit is rebuilt


def _save(ws: Workspace, rerun: Rerun, written: dict[str, list[Path]]) -> None:
    """Add the files written per format to the record (see :func:`_rerun_plan`)."""
    files = dict((rerun.saved() or {}).get("files") or {})
    for fmt, paths in written.items():
        files[fmt] = sorted(str(p.relative_to(ws.root)) for p in paths)
    rerun.save(files=files)


def _inputs(ws: Workspace) -> dict:
    """The inputs an export records: the model's manifest, and the propagated photo labels."""
    out = {"model": file_record(ws.model / "manifest.json")}
    if (ws.model / "annotations.json").exists():
        out["annotations"] = file_record(ws.model / "annotations.json")
    return out


def _selected(model: IndexedModel, parts: list[str] | None) -> np.ndarray:
    """Boolean mask of model points in the named parts (instance or label names)."""
    pts, table = model.points, model.parts
    if not parts:
        return np.ones(len(pts["x"]), bool)
    known = set(table["name"]) | set(table["label"])
    unknown = [p for p in parts if p not in known]
    if unknown:
        raise InputError(f"--parts: unknown part names {', '.join(unknown)} "
                         f"(this model has {', '.join(table['name'])})")
    ids = table.loc[table["name"].isin(parts) | table["label"].isin(parts), "part_id"]
    return np.isin(pts["scalar_part"], ids.to_numpy())


def write_las(path: Path, fields: dict, labels: dict, factor: float, compress: bool = False) -> Path:
    """LAS 1.4 (point format 7) of PLY-style fields, coordinates multiplied by `factor`;
    LASzip-compressed (LAZ, with lazrs) when `compress`."""
    import laspy
    from laspy.vlrs.known import ClassificationLookupVlr

    xyz = np.stack([fields["x"], fields["y"], fields["z"]], 1).astype(np.float64) * factor
    header = laspy.LasHeader(point_format=7, version="1.4")
    header.offsets = xyz.min(0) if len(xyz) else np.zeros(3)
    header.scales = np.full(3, 1e-5 * factor)  # 0.01 mm resolution whatever the units
    lookup = ClassificationLookupVlr()
    for i, lab in sorted(labels.items()):
        lookup[int(i)] = lab["name"].replace("_", " ")[:15]
    header.vlrs.append(lookup)
    las = laspy.LasData(header)
    las.add_extra_dims([laspy.ExtraBytesParams("confidence", np.float32),
                        laspy.ExtraBytesParams("views", np.uint16),
                        laspy.ExtraBytesParams("part", np.int32)])
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    for c in ("red", "green", "blue"):  # LAS colours are 16-bit
        setattr(las, c, fields[c].astype(np.uint16) * 257)
    las.classification = fields["scalar_label"].astype(np.uint8)
    las.confidence = fields["scalar_confidence"]
    las.views = fields["scalar_views"]
    las.part = fields["scalar_part"]
    with atomic_file(path) as tmp:
        if compress:
            las.write(str(tmp), do_compress=True, laz_backend=laspy.LazBackend.Lazrs)
        else:
            las.write(str(tmp))
    return path


def _part_meshes(ws: Workspace, model: IndexedModel, cfg: ExportConfig):
    """(name, label_id, trimesh) per selected part: the model's meshes, built now where missing."""
    import trimesh

    table, pts, parts = model.parts, model.points, cfg.parts
    if parts:
        _selected(model, parts)  # validates the names
        table = table[table["name"].isin(parts) | table["label"].isin(parts)]
    else:
        table = table[table["label_id"] != 0]
    out = []
    for row in table.itertuples():
        path = ws.model / "meshes" / f"{row.name}.ply"
        if path.exists():
            mesh = trimesh.load(path, force="mesh", process=False)
        else:
            sel = pts["scalar_part"] == row.part_id
            xyz = np.stack([pts["x"], pts["y"], pts["z"]], 1)[sel]
            nrm = np.stack([pts["nx"], pts["ny"], pts["nz"]], 1)[sel]
            mesh = part_mesh(xyz, nrm, model.manifest["voxel_size"], cfg.poisson_depth, cfg.trim_quantile)
            if mesh is None:
                logger.warning("export: no mesh for part %s (%d points)", row.name, sel.sum())
                continue
        out.append((row.name, int(row.label_id), mesh))
    return out


def _write_meshes(ws: Workspace, meshes: list, fmt: str, factor: float) -> list[Path]:
    """``exports/parts/<part>.<fmt>`` of every part mesh, scaled by ``factor``."""
    written = []
    for name, _, mesh in meshes:
        m = mesh.copy()
        m.apply_scale(factor)
        if not m.is_watertight:
            logger.warning("export: %s mesh is not watertight", name)
        path = ws.exports / "parts" / f"{name}.{fmt}"
        with atomic_file(path) as tmp:
            m.export(tmp, file_type=fmt)
        written.append(path)
    return written


def _write_glb(ws: Workspace, meshes: list, model: IndexedModel, fields: dict, factor: float) -> Path:
    """``exports/model.glb``: part meshes in their label colours and the body as points."""
    import trimesh

    scene = trimesh.Scene()
    for name, lab, mesh in meshes:
        m = mesh.copy()
        m.apply_scale(factor)
        m.visual = trimesh.visual.ColorVisuals(m, vertex_colors=np.tile(
            [*model.labels[lab]["color"], 255], (len(m.vertices), 1)).astype(np.uint8))
        scene.add_geometry(m, node_name=name, geom_name=name)
    body = fields["scalar_label"] == 0
    if body.any():
        xyz = np.stack([fields["x"], fields["y"], fields["z"]], 1)[body] * factor
        rgb = np.stack([fields["red"], fields["green"], fields["blue"]], 1)[body]
        scene.add_geometry(trimesh.PointCloud(xyz, colors=np.c_[rgb, np.full(len(rgb), 255)]),
                           node_name="body", geom_name="body")
    with atomic_file(ws.exports / "model.glb") as tmp:
        scene.export(tmp, file_type="glb")
    return ws.exports / "model.glb"


def _writer(ws: Workspace, model: IndexedModel, cfg: ExportConfig, sel: np.ndarray, files: dict):
    """fmt -> list of written paths, for the formats of the module doc; ``files``: the
    files per format exported so far (kept or written), which iiif and deposit read."""
    scale, parts = cfg.scale, cfg.parts
    factor = UNITS[cfg.units] * scale
    fields = {k: v[sel] for k, v in model.points.items()}
    images = Path(cfg.images) if cfg.images else None
    cache = {}

    def meshes():
        if "meshes" not in cache:
            cache["meshes"] = _part_meshes(ws, model, cfg)
        return cache["meshes"]

    def ply():
        f = dict(fields)
        for c in "xyz":
            f[c] = (f[c] * factor).astype(np.float32)
        return [write_ply(ws.exports / "points.ply", f)]

    def folders():  # where the photos are (hashes reconstruct's photos): found once for iiif and deposit
        if "folders" not in cache:
            from .iiif import photo_folders
            cache["folders"] = photo_folders(ws, images)
        return cache["folders"]

    def iiif():
        from .iiif import photos, write_iiif
        ids = None if not parts else set(model.parts.loc[model.parts["name"].isin(parts)
                                                           | model.parts["label"].isin(parts), "part_id"])
        return write_iiif(ws, model, ids, cfg.iiif_base_url, cache.get("photos") or photos(ws, images, folders()),
                          ws.root / files["glb"][0])

    def check(todo: list[str]):
        """The errors the formats to write can meet on their inputs, raised before any file is written."""
        if "iiif" in todo:
            from .iiif import photos
            cache["photos"] = photos(ws, images, folders())

    def deposit():
        from .deposit import write_deposit
        exported = [ws.root / p for fmt, paths in files.items() if fmt != "deposit" for p in paths]
        return write_deposit(ws, model, exported, {k: v for k, v in cfg.to_dict().items() if k != "formats"}, images,
                             folders())

    def e57():
        from .e57 import write_e57
        return [write_e57(ws.exports / "points.e57", ws, model, sel, scale)]  # E57 is in metres
    return {"check": check, "ply": ply, "iiif": iiif, "deposit": deposit, "e57": e57,
            "las": lambda: [write_las(ws.exports / "points.las", fields, model.labels, factor)],
            "laz": lambda: [write_las(ws.exports / "points.laz", fields, model.labels, factor, compress=True)],
            "stl": lambda: _write_meshes(ws, meshes(), "stl", factor),
            "3mf": lambda: _write_meshes(ws, meshes(), "3mf", factor),
            "glb": lambda: [_write_glb(ws, meshes(), model, fields, factor)]}


def main(cfg: ExportConfig | dict | None, workspace: Path, formats=None, parts: list[str] | None = None,
         units: str | None = None, scale: float | None = None, overwrite: bool = False) -> list[Path]:
    """Write the requested ``formats`` (see the module doc) of the parts named in
    ``parts`` (all when None) into ``WS/exports``; the keywords override ``cfg``
    (:class:`ExportConfig`). Formats already exported with the same options from the
    same model are kept; other options are refused unless ``overwrite``. ``iiif`` also
    writes ``glb`` (it links it). Returns the files of the requested formats (for iiif
    and deposit, the files and folders they consist of)."""
    given = {"formats": formats, "parts": parts, "units": units, "scale": scale}
    cfg = ExportConfig.from_dict({**ExportConfig.from_dict(cfg).to_dict(),
                                  **{k: v for k, v in given.items() if v is not None}})
    ws = Workspace(workspace)
    if "3mf" in cfg.formats:
        try:
            import lxml  # noqa: F401  trimesh's 3MF writer needs it
        except ImportError:
            raise InputError("--format 3mf needs the lxml package (pip install lxml)") from None
    model = read_model(ws.model)
    sel = _selected(model, cfg.parts)  # bad part names are refused before anything else
    rerun = _rerun(ws, cfg)
    requested = list(cfg.formats) + (["glb"] if "iiif" in cfg.formats and "glb" not in cfg.formats else [])
    done = _rerun_plan(ws, rerun, requested, overwrite)
    todo = [f for f in requested if f not in done]
    if not todo:
        logger.info("export: %s is up to date (%s)", ws.exports, ", ".join(done))
        return [ws.root / p for f in cfg.formats for p in done.get(f, [])]
    logger.info("export %s: formats=%s parts=%s units=%s scale=%g", ws.root, todo, cfg.parts, cfg.units, cfg.scale)
    files = {f: list(p) for f, p in ((rerun.saved() or {}).get("files") or {}).items()}
    writers, written = _writer(ws, model, cfg, sel, files), {}
    writers["check"](todo)
    _save(ws, rerun, {})  # before the first file: the files a killed export leaves are ours to redo
    for fmt in sorted(todo, key=FORMATS.index):
        written[fmt] = writers[fmt]()
        files[fmt] = [str(p.relative_to(ws.root)) for p in written[fmt]]
        for p in written[fmt]:
            logger.info("export: wrote %s", p)
        _save(ws, rerun, {fmt: written[fmt]})  # each format recorded once complete
    out = []
    for f in cfg.formats:
        out += [ws.root / p for p in done.get(f, [])] + list(written.get(f, []))
    return out
