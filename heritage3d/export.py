"""``heritage3d export``: the indexed model -> PLY, LAS, STL/3MF, GLB in ``WS/exports/``.

=========  =================================================================
ply        ``exports/points.ply``: the labelled cloud of the selected parts
las        ``exports/points.las``: LAS 1.4 point format 7 (RGB), classification =
           label id, a classification-lookup VLR naming each class (LAS allows
           letters, digits and spaces: ``left_hand`` is stored as ``left hand``),
           extra bytes ``confidence`` (float32), ``views`` (uint16), ``part`` (int32)
stl, 3mf   ``exports/parts/<part>.stl|.3mf``: one watertight mesh per part instance
glb        ``exports/model.glb``: part meshes in their label colours (nodes named by
           part) and the body as a coloured point cloud, for AR viewers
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

from . import logger
from .config import Config, setting
from .errors import InputError
from .index import read_model
from .io import atomic_file, read_json, write_json, write_ply
from .mesh import part_mesh
from .reruns import differences, file_record, record, refuse
from .workspace import Workspace

FORMATS = ("ply", "las", "stl", "3mf", "glb")
UNITS = {"m": 1.0, "cm": 100.0, "mm": 1000.0}
RECORD = "export.json"  # in WS/exports: the config, model and files of the export there


class ExportConfig(Config, name="export"):
    """Options of ``heritage3d export`` (the export stage of ``run``)."""

    formats: list[str] = setting(["ply"], "Comma-separated: ply, las, stl, 3mf, glb.", option="format")
    parts: list[str] | None = setting(None, "Comma-separated part or label names (default: all).")
    units: Literal["m", "cm", "mm"] = setting("m", "Units of the files written.")
    scale: float = setting(1.0, "Metres per model unit (SfM models are up to scale).")
    poisson_depth: int | None = setting(None, "Poisson octree depth of the part meshes (default: from the "
                                              "part's extent / point spacing, 5..9).")
    trim_quantile: float = setting(0.05, "Poisson vertices of the lowest density share are trimmed.")

    def check(self):
        bad = [f for f in self.formats if f not in FORMATS]
        if bad or not self.formats:
            raise InputError(f"formats: unknown {', '.join(bad) or '(none given)'} "
                             f"(choose from {', '.join(FORMATS)})")
        if not self.scale > 0:
            raise InputError(f"scale must be positive, got {self.scale}")


default_conf = ExportConfig.defaults()  # derived, for reading only


def _rerun_plan(ws: Workspace, conf: dict, inputs: dict, overwrite: bool) -> tuple[dict, list[str]]:
    """(files already exported per format with this config and model, formats to write).
    A different config or model is refused unless ``overwrite`` (which clears export's
    files first); so are export files that no record explains."""
    path = ws.exports / RECORD
    same = {k: v for k, v in conf.items() if k != "formats"}  # more formats add files, they change none
    old = read_json(path) if path.exists() else None
    if overwrite:
        for f in [p for files in ((old or {}).get("files") or {}).values() for p in files]:
            (ws.root / f).unlink(missing_ok=True)
        shutil.rmtree(ws.exports / "parts", ignore_errors=True)
        path.unlink(missing_ok=True)
        return {}, list(conf["formats"])
    if old is None:
        ours = [p for p in (ws.exports / "points.ply", ws.exports / "points.las", ws.exports / "model.glb",
                            ws.exports / "parts") if p.exists()]
        if ours:
            raise InputError(f"export: {ours[0]} exists and no {RECORD} says how it was made; "
                             "use --overwrite to replace it")
        return {}, list(conf["formats"])
    changed = differences(old, same, inputs)
    if changed:
        raise refuse("export", ws.exports, changed)
    done = {f: old["files"][f] for f in conf["formats"] if f in old["files"]}
    return done, [f for f in conf["formats"] if f not in done]


def _write_record(ws: Workspace, conf: dict, inputs: dict, formats: list[str], written: list[Path]) -> None:
    """Add the files of ``formats`` to WS/exports/export.json (see :func:`_rerun_plan`)."""
    path = ws.exports / RECORD
    old = read_json(path) if path.exists() else {}
    files = dict(old.get("files") or {})
    for fmt in formats:
        files[fmt] = sorted(str(p.relative_to(ws.root)) for p in written if p.suffix == f".{fmt}")
    write_json(path, {**record({k: v for k, v in conf.items() if k != "formats"}, inputs), "files": files})


def _selected(model: dict, parts: list[str] | None) -> np.ndarray:
    """Boolean mask of model points in the named parts (instance or label names)."""
    pts, table = model["points"], model["parts"]
    if not parts:
        return np.ones(len(pts["x"]), bool)
    known = set(table["name"]) | set(table["label"])
    unknown = [p for p in parts if p not in known]
    if unknown:
        raise InputError(f"--parts: unknown part names {', '.join(unknown)} "
                         f"(this model has {', '.join(table['name'])})")
    ids = table.loc[table["name"].isin(parts) | table["label"].isin(parts), "part_id"]
    return np.isin(pts["scalar_part"], ids.to_numpy())


def write_las(path: Path, fields: dict, labels: dict, factor: float) -> Path:
    """LAS 1.4 (point format 7) of PLY-style fields, coordinates multiplied by `factor`."""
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
        las.write(str(tmp))
    return path


def _part_meshes(ws: Workspace, model: dict, parts: list[str] | None, conf: dict):
    """(name, label_id, trimesh) per selected part: the model's meshes, built now where missing."""
    import trimesh

    table, pts = model["parts"], model["points"]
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
            mesh = part_mesh(xyz, nrm, model["manifest"]["voxel_size"], conf["poisson_depth"],
                             conf["trim_quantile"])
            if mesh is None:
                logger.warning("export: no mesh for part %s (%d points)", row.name, sel.sum())
                continue
        out.append((row.name, int(row.label_id), mesh))
    return out


def main(conf: dict | None, workspace: Path, formats=None, parts: list[str] | None = None,
         units: str | None = None, scale: float | None = None, overwrite: bool = False) -> list[Path]:
    """Write the requested ``formats`` (see the module doc) of the parts named in
    ``parts`` (all when None) into ``WS/exports``; the keywords override ``conf``
    (:class:`ExportConfig`). Formats already exported with the same options from the
    same model are kept; other options are refused unless ``overwrite``. Returns the
    files of the requested formats."""
    import trimesh

    given = {"formats": formats, "parts": parts, "units": units, "scale": scale}
    conf = ExportConfig.resolve({**(conf or {}), **{k: v for k, v in given.items() if v is not None}})
    formats, parts, units, scale = conf["formats"], conf["parts"], conf["units"], conf["scale"]
    ws = Workspace(workspace)
    if "3mf" in formats:
        try:
            import lxml  # noqa: F401  trimesh's 3MF writer needs it
        except ImportError:
            raise InputError("--format 3mf needs the lxml package (pip install lxml)") from None
    model = read_model(ws.model)
    sel = _selected(model, parts)  # bad part names are refused before anything else
    inputs = {"model": file_record(ws.model / "manifest.json")}
    done, formats = _rerun_plan(ws, conf, inputs, overwrite)
    kept = [ws.root / p for files in done.values() for p in files]
    if not formats:
        logger.info("export: %s is up to date (%s)", ws.exports, ", ".join(done))
        return kept
    factor = UNITS[units] * scale
    logger.info("export %s: formats=%s parts=%s units=%s scale=%g", ws.root, formats, parts, units, scale)
    fields = {k: v[sel] for k, v in model["points"].items()}
    out = ws.exports
    written = []
    _write_record(ws, conf, inputs, [], [])  # first: files a killed export leaves are then ours to redo
    if "ply" in formats:
        f = dict(fields)
        for c in "xyz":
            f[c] = (f[c] * factor).astype(np.float32)
        written.append(write_ply(out / "points.ply", f))
    if "las" in formats:
        written.append(write_las(out / "points.las", fields, model["labels"], factor))
    meshes = _part_meshes(ws, model, parts, conf) if {"stl", "3mf", "glb"} & set(formats) else []
    for fmt in ("stl", "3mf"):
        if fmt not in formats:
            continue
        for name, _, mesh in meshes:
            m = mesh.copy()
            m.apply_scale(factor)
            if not m.is_watertight:
                logger.warning("export: %s mesh is not watertight", name)
            path = out / "parts" / f"{name}.{fmt}"
            with atomic_file(path) as tmp:
                m.export(tmp, file_type=fmt)
            written.append(path)
    if "glb" in formats:
        scene = trimesh.Scene()
        for name, lab, mesh in meshes:
            m = mesh.copy()
            m.apply_scale(factor)
            m.visual = trimesh.visual.ColorVisuals(m, vertex_colors=np.tile(
                [*model["labels"][lab]["color"], 255], (len(m.vertices), 1)).astype(np.uint8))
            scene.add_geometry(m, node_name=name, geom_name=name)
        body = fields["scalar_label"] == 0
        if body.any():
            xyz = np.stack([fields["x"], fields["y"], fields["z"]], 1)[body] * factor
            rgb = np.stack([fields["red"], fields["green"], fields["blue"]], 1)[body]
            scene.add_geometry(trimesh.PointCloud(xyz, colors=np.c_[rgb, np.full(len(rgb), 255)]),
                               node_name="body", geom_name="body")
        with atomic_file(out / "model.glb") as tmp:
            scene.export(tmp, file_type="glb")
        written.append(out / "model.glb")
    for p in written:
        logger.info("export: wrote %s", p)
    _write_record(ws, conf, inputs, formats, written)
    return kept + written
