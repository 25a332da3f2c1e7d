"""The indexed model ``WS/model/``: labelled points, part instances and the part table.

Fixed names::

    points.ply          binary PLY: x y z, red green blue, nx ny nz, scalar_label,
                        scalar_confidence, scalar_views, scalar_part
    labels.json         {"<id>": {"name", "color"}} for body and the parts
    parts.csv/.parquet  one row per part instance (columns: PART_COLUMNS)
    clouds/<label>.ply  the points of one label
    meshes/<part>.ply   watertight Poisson mesh of each part instance (when built)
    manifest.json       the fuse stage's rerun record (options, input checksums, version)
                        with its archive fields: software versions, parameters, timings,
                        the statue frame and the 3D side decisions (``sides``)
    frame.json          the statue frame: up, front, right, sagittal plane (anatomy.frame)
    views/<stem>.png    the model's labels rendered in each photo (+ <stem>_preview.jpg)
    annotations.json    COCO instances of those label maps (anatomy.propagate)

Part ids: 0 is the body (every point no named part won), 1.. the instances of the
named parts, numbered by label id, then by size; fragments below ``min_part_share``
of the statue join the label around them. ``scalar_views`` = the views whose own
votes, by fusion's rule, give the point its label (0 for fragment points that joined
another label); a part's ``views`` = the union of its points' views.

The index step takes the fused cloud as a :class:`LabelledCloud`; the fuse stage runs
it (outliers, then the anatomy step, then :func:`build_model`), so this module knows
nothing of fusion or anatomy.
"""
from __future__ import annotations

import dataclasses
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from . import __version__, logger
from .core.cloud import components, popcount
from .core.config import Config, setting
from .core.errors import InputError
from .core.io import atomic_dir, read_json, read_ply, write_json, write_ply
from .core.labels import BODY, LabelSchema
from .core.mesh import mesh_stats, part_mesh
from .core.reruns import Rerun

if TYPE_CHECKING:
    import pandas as pd


class IndexConfig(Config, name="index"):
    """Options of the index step (outliers, part instances, meshes): fuse's ``index`` section."""

    sor_neighbors: int = setting(16, "Statistical outlier removal: neighbours considered.")
    sor_std: float = setting(3.0, "Statistical outlier removal: mean-distance threshold in std devs (0 = off).")
    instance_radius: float = setting(3.0, "Connectivity radius of part instances, in voxels.")
    instance_gap: float = setting(0.02, "Pieces of one part label closer than this share of the statue's "
                                        "bounding-box diagonal are one instance (the statue: not the plinth).")
    min_part_share: float = setting(0.005, "Part instances with fewer than this share of the statue's points "
                                           "(plinth excluded) are fragments: they join the label around them.")
    min_part_points: int = setting(30, "... and so are instances with fewer points than this.")
    loose_gap: float = setting(0.05, "Pieces with fewer than min_part_share of the statue's points, farther "
                                     "than this share of its size from it, are dropped as loose specks.")
    meshes: bool = setting(True, "Build a watertight mesh per part instance.")
    mesh_body: bool = setting(False, "Also mesh the body (slow on large models).")

    def check(self):
        if not 0 <= self.min_part_share < 1:
            raise InputError(f"min_part_share must be in [0, 1), got {self.min_part_share}")
        if self.instance_gap < 0:
            raise InputError(f"instance_gap must be >= 0, got {self.instance_gap}")
        if self.loose_gap < 0:
            raise InputError(f"loose_gap must be >= 0, got {self.loose_gap}")


@dataclass
class LabelledCloud:
    """N labelled points seen by V views: what the index step turns into a model.

    Per point: ``xyz`` (N, 3) float64 in scene units; ``normal`` (N, 3) float32 unit
    normals (0 where unknown); ``rgb`` (N, 3) uint8; ``label`` (N,) uint8 label ids;
    ``confidence`` (N,) float32 in [0, 1], the winner's share of the weighted votes;
    ``support`` (N, ceil(V/8)) uint8, the bit set (np.packbits order) of the views that
    support the label. With 3D sides also ``side_margin`` (N,) float (signed distance
    from the sagittal plane / body width, NaN off the mirror pairs),
    ``side_low_confidence`` and ``side_2d_agrees`` (N,) bool. ``voxel_size``: the fusion
    voxel edge, scene units."""

    xyz: np.ndarray
    normal: np.ndarray
    rgb: np.ndarray
    label: np.ndarray
    confidence: np.ndarray
    support: np.ndarray
    voxel_size: float
    side_margin: np.ndarray | None = None
    side_low_confidence: np.ndarray | None = None
    side_2d_agrees: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.xyz)

    @property
    def views(self) -> np.ndarray:
        """(N,) uint16: how many views support each point."""
        return popcount(self.support).astype(np.uint16)

    def select(self, keep: np.ndarray) -> "LabelledCloud":
        """A new cloud of the points ``keep`` ((N,) bool or indices) selects."""
        per_point = {f.name: getattr(self, f.name)[keep] for f in dataclasses.fields(self)
                     if isinstance(getattr(self, f.name), np.ndarray)}
        return dataclasses.replace(self, **per_point)


PART_COLUMNS = ["part_id", "label_id", "name", "label", "points", "centroid_x", "centroid_y", "centroid_z",
                "aabb_x", "aabb_y", "aabb_z", "obb_x", "obb_y", "obb_z", "mesh_area", "mesh_volume",
                "watertight", "mean_confidence", "views", "side_margin", "side_low_confidence",
                "side_2d_agrees"]


def statistical_outliers(xyz: np.ndarray, k: int, std: float) -> np.ndarray:
    """(N,) bool: points whose mean distance to their k neighbours exceeds
    mean + std x sd of that quantity over the cloud (N, 3)."""
    if std <= 0 or len(xyz) <= k:
        return np.zeros(len(xyz), bool)
    d, _ = cKDTree(xyz).query(xyz, k=k + 1)
    m = d[:, 1:].mean(1)
    return m > m.mean() + std * m.std()


def oriented_extents(xyz: np.ndarray) -> np.ndarray:
    """Extents (3,) of the PCA-oriented bounding box of points (N, 3), largest first."""
    if len(xyz) < 3:
        return np.zeros(3)
    c = xyz - xyz.mean(0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    proj = c @ vt.T
    return np.sort(proj.max(0) - proj.min(0))[::-1]


def instances(xyz: np.ndarray, touch: float, gap: float) -> np.ndarray:
    """(N,) instance index of points (N, 3), numbered by decreasing size: points closer
    than ``touch`` are linked, and so are the pieces this makes when any of their points
    lie within ``gap`` of each other."""
    comp = components(xyz, touch)
    n = comp.max(initial=-1) + 1
    if gap <= touch or n < 2:
        return comp
    members = [np.flatnonzero(comp == c) for c in range(n)]
    lo = np.array([xyz[m].min(0) for m in members]) - gap
    hi = np.array([xyz[m].max(0) for m in members]) + gap
    trees, links = {}, []
    for i in range(n):
        # boxes grown by the gap overlap: only then can the pieces be within it
        for j in np.flatnonzero((lo[i + 1:] <= hi[i]).all(1) & (hi[i + 1:] >= lo[i]).all(1)) + i + 1:
            big, small = (i, j) if len(members[i]) >= len(members[j]) else (j, i)
            if big not in trees:
                trees[big] = cKDTree(xyz[members[big]])
            d, _ = trees[big].query(xyz[members[small]], k=1, distance_upper_bound=gap)
            if np.isfinite(d).any():
                links.append((i, j))
    if not links:
        return comp
    e = np.array(links)
    g = sparse.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, joined = connected_components(g, directed=False)
    joined = joined[comp]
    order = np.argsort(-np.bincount(joined), kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[joined]


def _neighbour_label(tree: cKDTree, xyz: np.ndarray, label: np.ndarray, members: np.ndarray,
                     radius: float) -> int:
    """The most common label among the points within ``radius`` of ``members`` that are
    not members themselves (BODY when there are none)."""
    near = np.concatenate([np.asarray(n, np.int64) for n in tree.query_ball_point(xyz[members], radius)])
    near = np.setdiff1d(near, members)
    if len(near) == 0:
        return BODY
    ids, counts = np.unique(label[near], return_counts=True)
    return int(ids[counts.argmax()])


def assign_parts(xyz: np.ndarray, label: np.ndarray, schema: LabelSchema, cfg: IndexConfig, voxel: float):
    """Split each named part label into 3D instances (points within
    ``instance_radius`` voxels touch; pieces within ``instance_gap`` x the statue's
    bounding-box diagonal are one instance; the statue: the points of labels in the
    statue, so not the plinth). An instance below ``min_part_share`` of the statue's
    points (or ``min_part_points``) is a fragment: it takes the most common
    other label around it (a neighbouring part, or the body), and is body when that
    leaves it still too small. Returns (label (N,), part (N,) int32 part ids,
    [(part_id, label_id, name)])."""
    label = label.copy()
    touch = cfg.instance_radius * voxel
    # the statue is the figure: a plinth or base (labels outside the statue) can be larger than it
    figure = xyz[~np.isin(label, schema.outside_ids)] if len(xyz) else xyz
    figure = figure if len(figure) else xyz
    gap = cfg.instance_gap * float(np.linalg.norm(figure.max(0) - figure.min(0))) if len(xyz) else 0.0
    smallest = max(cfg.min_part_points, int(np.ceil(cfg.min_part_share * len(figure))))
    tree = cKDTree(xyz) if len(xyz) else None
    for final in (False, False, True):  # joining can make a neighbour big enough: twice, then body
        changed = False
        for lab in schema.parts:
            idx = np.flatnonzero(label == lab.id)
            if len(idx) == 0:
                continue
            comp = instances(xyz[idx], touch, gap)
            for c in np.flatnonzero(np.bincount(comp) < smallest):
                members = idx[comp == c]
                new = BODY if final else _neighbour_label(tree, xyz, label, members, max(touch, gap))
                label[members] = new
                changed = True
        if not changed:
            break
    part = np.zeros(len(label), np.int32)
    rows = [(0, BODY, schema.body.name)]
    for lab in schema.parts:
        idx = np.flatnonzero(label == lab.id)
        if len(idx) == 0:
            continue
        comp = instances(xyz[idx], touch, gap)
        for k in range(comp.max() + 1):
            pid = len(rows)
            part[idx[comp == k]] = pid
            rows.append((pid, lab.id, lab.name if k == 0 else f"{lab.name}_{k + 1}"))
    return label, part, rows


def remove_outliers(cloud: LabelledCloud, cfg: IndexConfig) -> tuple[LabelledCloud, int]:
    """The cloud without its statistical outliers (:func:`statistical_outliers`), and how many went."""
    bad = statistical_outliers(cloud.xyz, cfg.sor_neighbors, cfg.sor_std)
    return cloud.select(~bad), int(bad.sum())


def part_table(cloud: LabelledCloud, part: np.ndarray, rows: list, schema: LabelSchema,
               meshes: dict) -> list[dict]:
    """One dict per part instance (keys PART_COLUMNS); meshes: part id -> (area, volume, watertight)."""
    table = []
    for pid, lab, name in rows:
        sel = part == pid
        xyz = cloud.xyz[sel]
        n = int(sel.sum())
        if n == 0:
            continue
        lo, hi = xyz.min(0), xyz.max(0)
        obb = oriented_extents(xyz)
        area, volume, tight = meshes.get(pid, (np.nan, np.nan, None))
        views = int(popcount(np.bitwise_or.reduce(cloud.support[sel], axis=0)[None])[0])
        c = xyz.mean(0)
        side = {}
        if cloud.side_margin is not None and not np.isnan(cloud.side_margin[sel]).all():
            side = {"side_margin": float(np.nanmedian(cloud.side_margin[sel])),
                    "side_low_confidence": bool(cloud.side_low_confidence[sel].any()),
                    "side_2d_agrees": bool(cloud.side_2d_agrees[sel].mean() >= 0.5)}
        table.append({**side, "part_id": pid, "label_id": lab, "name": name, "label": schema.by_id[lab].name,
                      "points": n, "centroid_x": c[0], "centroid_y": c[1], "centroid_z": c[2],
                      "aabb_x": hi[0] - lo[0], "aabb_y": hi[1] - lo[1], "aabb_z": hi[2] - lo[2],
                      "obb_x": obb[0], "obb_y": obb[1], "obb_z": obb[2], "mesh_area": area,
                      "mesh_volume": volume, "watertight": tight,
                      "mean_confidence": float(cloud.confidence[sel].mean()), "views": views})
    return table


def point_fields(cloud: LabelledCloud, part: np.ndarray, sel=slice(None)) -> dict[str, np.ndarray]:
    """PLY vertex fields of the model points (CloudCompare reads `scalar_` fields)."""
    xyz, rgb, nrm = cloud.xyz[sel], cloud.rgb[sel], cloud.normal[sel]
    return {"x": xyz[:, 0].astype(np.float32), "y": xyz[:, 1].astype(np.float32),
            "z": xyz[:, 2].astype(np.float32), "red": rgb[:, 0], "green": rgb[:, 1], "blue": rgb[:, 2],
            "nx": nrm[:, 0], "ny": nrm[:, 1], "nz": nrm[:, 2],
            "scalar_label": cloud.label[sel].astype(np.uint8),
            "scalar_confidence": cloud.confidence[sel].astype(np.float32),
            "scalar_views": popcount(cloud.support[sel]).astype(np.uint16), "scalar_part": part[sel].astype(np.int32)}


def _versions() -> dict:
    import importlib.metadata as md
    out = {"heritage3d": __version__, "python": platform.python_version()}
    for pkg in ("numpy", "scipy", "open3d", "trimesh", "pycolmap", "opencv-python-headless", "pycocotools"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return out


def index_parts(cloud: LabelledCloud, schema: LabelSchema, cfg: IndexConfig) -> tuple[LabelledCloud, np.ndarray,
                                                                                        list]:
    """Part instances of the cloud (:func:`assign_parts`): the relabelled cloud (a
    fragment that joined another label keeps no supporting views: they voted for its
    old label), part ids (N,) int32 and the rows [(part_id, label_id, name)]."""
    label, part, rows = assign_parts(cloud.xyz, cloud.label, schema, cfg, cloud.voxel_size)
    moved = label != cloud.label
    support = np.where(moved[:, None], 0, cloud.support).astype(np.uint8)
    logger.info("index: %d part instances, %d fragment points relabelled", len(rows) - 1, int(moved.sum()))
    return dataclasses.replace(cloud, label=label, support=support), part, rows


def _write_meshes(folder: Path, cloud: LabelledCloud, part: np.ndarray, rows: list, schema: LabelSchema,
                  cfg: IndexConfig) -> dict:
    """``folder/<part>.ply`` per part instance (the body with ``mesh_body``); part id -> mesh_stats."""
    folder.mkdir()
    meshes = {}
    for pid, lab, name in rows:
        sel = part == pid
        if (pid == 0 and not cfg.mesh_body) or sel.sum() < 10:
            continue
        mesh = part_mesh(cloud.xyz[sel], cloud.normal[sel], cloud.voxel_size)
        if mesh is None:
            continue
        colour = np.array([*schema.by_id[lab].color, 255], np.uint8)
        mesh.visual.vertex_colors = np.tile(colour, (len(mesh.vertices), 1))
        mesh.export(folder / f"{name}.ply")
        meshes[pid] = mesh_stats(mesh)
    return meshes


def build_model(cfg: IndexConfig, cloud: LabelledCloud, schema: LabelSchema, out: Path, record: Rerun,
                manifest: dict, files: dict[str, dict] | None = None, overwrite: bool = False) -> Path:
    """Part instances, meshes and the model folder ``out`` (see the module doc) of a
    cloud whose outliers are already removed; returns ``out``. ``record`` (the fuse
    stage's) becomes ``manifest.json``, with ``manifest``'s archive fields
    (``timings_s`` gets the index and mesh times added); ``files``: more JSON files
    to write (name -> content, e.g. ``frame.json``). The folder appears whole or not at all."""
    cfg = IndexConfig.from_dict(cfg)
    timings = dict(manifest.get("timings_s") or {})
    t = time.perf_counter()
    cloud, part, rows = index_parts(cloud, schema, cfg)
    timings["index"] = time.perf_counter() - t
    with atomic_dir(out, overwrite) as tmp:
        t = time.perf_counter()
        meshes = _write_meshes(tmp / "meshes", cloud, part, rows, schema, cfg) if cfg.meshes else {}
        timings["meshes"] = time.perf_counter() - t
        write_ply(tmp / "points.ply", point_fields(cloud, part))
        (tmp / "clouds").mkdir()
        for lab in (schema.body, *schema.parts):
            sel = cloud.label == lab.id
            if sel.any():
                write_ply(tmp / "clouds" / f"{lab.name}.ply", point_fields(cloud, part, sel))
        write_json(tmp / "labels.json", {str(lab.id): {"name": lab.name, "color": list(lab.color)}
                                         for lab in (schema.body, *schema.parts)})
        import pandas as pd
        table = pd.DataFrame(part_table(cloud, part, rows, schema, meshes), columns=PART_COLUMNS)
        table.to_csv(tmp / "parts.csv", index=False, float_format="%.6g")
        table.to_parquet(tmp / "parts.parquet", index=False)
        for name, content in (files or {}).items():
            write_json(tmp / name, content)
        # the record is written inside the folder: a model never stands without it
        facts = {**manifest, "software": _versions(), "voxel_size": cloud.voxel_size, "points": int(len(cloud)),
                 "timings_s": {k: round(v, 3) for k, v in timings.items()}}
        record.save(tmp / "manifest.json", **facts)
    return Path(out)


MODEL_KEYS = ("voxel_size", "points")  # what every reader of a manifest relies on


def _check_format(model: Path, manifest) -> None:
    """One line naming the version, unless ``model`` has the files and manifest keys of
    today's model (a model from an older heritage3d is refused, not half read)."""
    missing = [k for k in MODEL_KEYS if not isinstance(manifest, dict) or k not in manifest]
    missing += [f for f in ("points.ply", "labels.json", "parts.csv") if not (model / f).exists()]
    if missing:
        made = ((manifest or {}).get("software") or {}).get("heritage3d") if isinstance(manifest, dict) else None
        raise InputError(f"{model}: made by {'heritage3d ' + made if made else 'an older heritage3d'} (no "
                         f"{', '.join(missing)}); rerun fuse with --overwrite")


@dataclass(frozen=True)
class IndexedModel:
    """An indexed model as read back from WS/model (docs/formats.md): ``points`` the PLY
    fields of points.ply (name -> (N,) array), ``labels`` label id -> {name, color},
    ``parts`` the part table (a row per part instance), ``manifest`` how it was made."""

    points: dict
    labels: dict
    parts: pd.DataFrame
    manifest: dict


def read_model(model: Path) -> IndexedModel:
    """The indexed model in folder ``model`` (WS/model); InputError when there is none or
    it was made by another heritage3d."""
    import pandas as pd

    model = Path(model)
    if not (model / "manifest.json").exists():
        raise InputError(f"{model}: no indexed model (run fuse first)")
    manifest = read_json(model / "manifest.json")
    _check_format(model, manifest)
    return IndexedModel(points=read_ply(model / "points.ply"),
                        labels={int(k): v for k, v in read_json(model / "labels.json").items()},
                        parts=pd.read_csv(model / "parts.csv"), manifest=manifest)
