"""Scanned statues for ``heritage3d synth``: mesh loading, region files, placement.

A region file ``<mesh stem>.yaml`` says how a scanned mesh stands and which of its
triangles carry which part label (format: docs/synth.md)::

    mesh: Maria.ply            # the mesh file it describes
    up: +y                     # mesh axis that points up
    front: +z                  # mesh axis the statue faces (its gaze / chest)
    height_m: [1.7, 1.9]       # real height of the whole mesh in metres (number or range)
    regions:                   # in the mesh's own coordinates; first match wins per triangle
      - {label: face, sphere: {center: [0, 1.6, 0.1], radius: 0.1}}
      - {label: left_hand, box: {min: [...], max: [...]}}
      - {label: plinth, halfspace: {point: [0, 0.1, 0], normal: [0, -1, 0]}}

A triangle belongs to the first region that contains its centroid; triangles in no
region are ``body``. ``left``/``right`` are the statue's anatomical sides: with
``up`` and ``front`` as given, the statue's right is ``front x up``.

Region files are looked up beside the mesh first, then in ``annotations/meshes/``
of the checkout (or the ``regions`` folder of the config).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import logger
from ..core.errors import InputError
from ..core.io import read_yaml
from ..core.labels import BODY, LabelSchema
from ..core.mesh import vertex_normals
from .statue import Mesh, box

MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off")
DEFAULT_REGIONS = Path(__file__).resolve().parents[2] / "annotations" / "meshes"
_AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0),
         "+z": (0, 0, 1), "-z": (0, 0, -1)}
_REGION_KINDS = ("sphere", "box", "halfspace")


@dataclass
class Region:
    label: str
    kind: str          # sphere | box | halfspace
    params: dict       # sphere: center, radius; box: min, max; halfspace: point, normal
    index: int         # position in the file (1-based), for messages

    def contains(self, p: np.ndarray) -> np.ndarray:
        """(N,) bool: points p (N, 3), mesh coordinates, inside the region."""
        if self.kind == "sphere":
            c = np.asarray(self.params["center"], float)
            return np.linalg.norm(p - c, axis=1) <= float(self.params["radius"])
        if self.kind == "box":
            lo, hi = np.asarray(self.params["min"], float), np.asarray(self.params["max"], float)
            return np.all((p >= lo) & (p <= hi), axis=1)
        # halfspace: the side the normal points to, boundary included
        q, n = np.asarray(self.params["point"], float), np.asarray(self.params["normal"], float)
        return (p - q) @ n >= 0

    def describe(self) -> str:
        return f"region {self.index} ({self.label} {self.kind})"


@dataclass
class RegionFile:
    path: Path
    mesh: str                        # mesh file name
    up: str
    front: str
    height_m: tuple[float, float]    # range of the real height of the whole mesh, metres
    regions: list[Region]

    @property
    def stem(self) -> str:
        return Path(self.mesh).stem

    @property
    def has_plinth(self) -> bool:
        return any(r.label == "plinth" for r in self.regions)

    def rotation(self) -> np.ndarray:
        """(3, 3) proper rotation from mesh coordinates to the statue frame
        (z up, facing +y, anatomical right +x): world = R @ mesh."""
        up, front = np.array(_AXES[self.up], float), np.array(_AXES[self.front], float)
        return np.stack([np.cross(front, up), front, up])


def _vec(value, where: str, what: str) -> list[float]:
    try:
        v = [float(x) for x in value]
    except (TypeError, ValueError):
        v = []
    if len(v) != 3 or not np.all(np.isfinite(v)):
        raise InputError(f"{where}: {what} must be three numbers, got {value!r}")
    return v


def _parse_region(entry, i: int, path: Path, schema: LabelSchema) -> Region:
    where = f"{path}: region {i}"
    if not isinstance(entry, dict) or "label" not in entry:
        raise InputError(f"{where}: expected a mapping with 'label' and one of {', '.join(_REGION_KINDS)}")
    label = str(entry["label"])
    if label not in schema.by_name or label == schema.statue.name:
        raise InputError(f"{where} names label {label!r}, which the schema {schema.source} lacks "
                         f"(parts: {', '.join(schema.part_names)})")
    kinds = [k for k in _REGION_KINDS if k in entry]
    extra = set(entry) - {"label", *_REGION_KINDS, "note"}
    if len(kinds) != 1 or extra:
        raise InputError(f"{where} ({label}): needs exactly one of {', '.join(_REGION_KINDS)}"
                         + (f"; unknown keys {sorted(extra)}" if extra else ""))
    kind, p = kinds[0], entry[kinds[0]]
    need = {"sphere": ("center", "radius"), "box": ("min", "max"), "halfspace": ("point", "normal")}[kind]
    if not isinstance(p, dict) or set(p) != set(need):
        raise InputError(f"{where} ({label} {kind}): needs exactly {', '.join(need)}")
    if kind == "sphere":
        params = {"center": _vec(p["center"], where, "center"), "radius": float(p["radius"])}
        if not params["radius"] > 0:
            raise InputError(f"{where} ({label} sphere): radius must be positive")
    elif kind == "box":
        params = {"min": _vec(p["min"], where, "min"), "max": _vec(p["max"], where, "max")}
        if not all(a < b for a, b in zip(params["min"], params["max"])):
            raise InputError(f"{where} ({label} box): min must be below max on every axis")
    else:
        params = {"point": _vec(p["point"], where, "point"), "normal": _vec(p["normal"], where, "normal")}
        if not np.linalg.norm(params["normal"]) > 0:
            raise InputError(f"{where} ({label} halfspace): normal must not be zero")
    return Region(label, kind, params, i)


def load_region_file(path: str | Path, schema: LabelSchema) -> RegionFile:
    """Read and check a region file (format in the module doc); one-line InputError on a problem."""
    path = Path(path)
    data = read_yaml(path, "region file")
    if not isinstance(data, dict):
        raise InputError(f"{path}: a region file is a mapping with mesh, up, front, height_m, regions")
    known = {"mesh", "up", "front", "height_m", "regions", "source", "note"}
    if set(data) - known:
        raise InputError(f"{path}: unknown keys {sorted(set(data) - known)} (known: {', '.join(sorted(known))})")
    for key in ("mesh", "up", "front", "height_m", "regions"):
        if key not in data:
            raise InputError(f"{path}: missing {key!r}")
    up, front = str(data["up"]), str(data["front"])
    for key, axis in (("up", up), ("front", front)):
        if axis not in _AXES:
            raise InputError(f"{path}: {key} must be one of {', '.join(_AXES)}, got {axis!r}")
    if abs(np.dot(_AXES[up], _AXES[front])) > 0:
        raise InputError(f"{path}: up ({up}) and front ({front}) must be different axes")
    h = data["height_m"]
    try:
        lo, hi = (float(h), float(h)) if not isinstance(h, (list, tuple)) else (float(h[0]), float(h[-1]))
    except (TypeError, ValueError, IndexError):
        raise InputError(f"{path}: height_m must be a number or [min, max] in metres, got {h!r}") from None
    if not 0 < lo <= hi < 50:
        raise InputError(f"{path}: height_m must be positive metres (min <= max), got {h!r}")
    if not isinstance(data["regions"], list):
        raise InputError(f"{path}: regions must be a list")
    regions = [_parse_region(e, i + 1, path, schema) for i, e in enumerate(data["regions"])]
    rf = RegionFile(path, str(data["mesh"]), up, front, (lo, hi), regions)
    if rf.stem != path.stem:
        raise InputError(f"{path}: describes mesh {rf.mesh!r}; a region file is named after its mesh "
                         f"({rf.stem}.yaml)")
    return rf


# ---- mesh files --------------------------------------------------------------

def _strips_to_triangles(strips) -> np.ndarray:
    """PLY ``tristrips`` (lists of vertex indices, -1 restarts a strip) -> triangles (M, 3),
    winding alternated along each strip; degenerate triangles dropped."""
    out = []
    for s in strips:
        s = np.asarray(s, np.int64)
        if len(s) < 3:
            continue
        # position of each index within its run (runs restart after every -1)
        pos = np.arange(len(s))
        start = np.maximum.accumulate(np.where(s < 0, pos + 1, 0))
        a, b, c = s[:-2], s[1:-1], s[2:]
        ok = (a >= 0) & (b >= 0) & (c >= 0)
        odd = ((pos[:-2] - start[:-2]) % 2 == 1)
        tri = np.stack([a, np.where(odd, c, b), np.where(odd, b, c)], 1)
        out.append(tri[ok])
    tri = np.concatenate(out) if out else np.zeros((0, 3), np.int64)
    keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    return tri[keep]


def read_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Mesh file -> vertices (N, 3) float64 and triangles (M, 3) int64 in the file's own
    coordinates. PLY through plyfile (faces or tristrips), other formats through trimesh."""
    path = Path(path)
    try:
        if path.suffix.lower() == ".ply":
            import plyfile
            ply = plyfile.PlyData.read(str(path))
            names = [e.name for e in ply.elements]
            v = ply["vertex"]
            V = np.stack([np.asarray(v[k], np.float64) for k in "xyz"], 1)
            if "face" in names:
                f = ply["face"]
                key = "vertex_indices" if "vertex_indices" in f.data.dtype.names else "vertex_index"
                polys = f[key]
                T = [np.asarray(p, np.int64) for p in polys]
                # fan-triangulate polygons (quads in some exports)
                T = np.concatenate([np.stack([np.full(len(p) - 2, p[0]), p[1:-1], p[2:]], 1)
                                    for p in T if len(p) >= 3]) if T else np.zeros((0, 3), np.int64)
            elif "tristrips" in names:
                T = _strips_to_triangles(ply["tristrips"]["vertex_indices"])
            else:
                raise ValueError("no face or tristrips element")
        else:
            import trimesh
            m = trimesh.load(str(path), force="mesh", process=False)
            V, T = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    except InputError:
        raise
    except Exception as exc:  # every reader has its own exceptions
        why = str(exc).splitlines()[0] if str(exc) else ""
        raise InputError(f"{path}: cannot read mesh ({type(exc).__name__}: {why})") from None
    if len(T) == 0 or len(V) < 3 or T.max() >= len(V) or T.min() < 0 or not np.isfinite(V).all():
        raise InputError(f"{path}: not a usable triangle mesh ({len(V)} vertices, {len(T)} triangles)")
    return V, T


def label_triangles(V: np.ndarray, T: np.ndarray, rf: RegionFile, schema: LabelSchema) -> np.ndarray:
    """(M,) uint8 label per triangle (M, 3) of vertices (N, 3): first region containing the
    centroid, else body. A region that claims no triangle is an error (a typo, a wrong axis)."""
    cent = V[T].mean(1)
    labels = np.full(len(T), BODY, np.uint8)
    free = np.ones(len(T), bool)
    for r in rf.regions:
        inside = r.contains(cent)
        claim = inside & free
        if not claim.any():
            why = "contains no triangle" if not inside.any() else "only contains triangles of earlier regions"
            raise InputError(f"{rf.path}: {r.describe()} {why} of {rf.mesh}")
        labels[claim] = schema[r.label].id
        free &= ~inside
    return labels


@dataclass
class ScannedMesh:
    """A scanned mesh with its region file, labelled, in the statue frame at unit scale:
    z up from 0 (lowest vertex), facing +y, centred on its footprint; ``height`` = 1."""
    name: str
    path: Path
    regions: RegionFile
    vertices: np.ndarray     # (N, 3) statue frame, height 1
    triangles: np.ndarray    # (M, 3)
    labels: np.ndarray       # (M,) uint8

    @staticmethod
    def load(path: Path, rf: RegionFile, schema: LabelSchema) -> "ScannedMesh":
        V, T = read_mesh(path)
        labels = label_triangles(V, T, rf, schema)
        W = V @ rf.rotation().T
        lo, hi = W.min(0), W.max(0)
        W = (W - [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]]) / (hi[2] - lo[2])
        return ScannedMesh(rf.stem, path, rf, W, T, labels)


def find_region_file(mesh_path: Path, regions_dir: Path | None) -> Path | None:
    for d in (mesh_path.parent, regions_dir or DEFAULT_REGIONS):
        p = Path(d) / (mesh_path.stem + ".yaml")
        if p.is_file():
            return p
    return None


def load_meshes(folders, schema: LabelSchema, regions_dir=None, only=(), exclude=()) -> list[ScannedMesh]:
    """Scanned meshes of the given folders that have a region file, sorted by name.
    ``only``/``exclude``: mesh names (stems) to keep / leave out (leave-one-statue-out)."""
    found: dict[str, Path] = {}
    for folder in folders:
        folder = Path(folder)
        if not folder.is_dir():
            raise InputError(f"{folder}: --meshes folder does not exist")
        files = sorted(p for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
        usable = [p for p in files if find_region_file(p, regions_dir)]
        if not usable:
            other = sorted({p.suffix for p in folder.iterdir() if p.is_file()} - {".md", ".yaml", ".txt", ""})
            unlabelled = f"; {', '.join(p.name for p in files)} without region file" if files else ""
            raise InputError(f"{folder}: no readable meshes with region files ({'/'.join(MESH_SUFFIXES)}"
                             + (f"; found {', '.join(other)} files" if other else "") + unlabelled + ")")
        for p in files:
            if p not in usable:
                logger.warning("synth: %s has no region file %s.yaml beside it or in %s; skipped",
                               p, p.stem, regions_dir or DEFAULT_REGIONS)
        for p in usable:
            found.setdefault(p.stem, p)  # the first folder wins for a name given twice
    for name in (*only, *exclude):
        if name not in found:
            raise InputError(f"mesh {name!r} is not among the meshes found ({', '.join(sorted(found))})")
    names = [n for n in sorted(found) if (not only or n in only) and n not in exclude]
    if not names:
        raise InputError(f"no scanned mesh left after --mesh/--exclude-mesh (found: {', '.join(sorted(found))})")
    out = []
    for n in names:
        rf = load_region_file(find_region_file(found[n], regions_dir), schema)
        if Path(rf.mesh).name != found[n].name:
            raise InputError(f"{rf.path}: describes {rf.mesh!r}, but the mesh file is {found[n].name!r}")
        out.append(ScannedMesh.load(found[n], rf, schema))
    return out


def build_scanned(scan: ScannedMesh, rng: np.random.Generator, schema: LabelSchema,
                  shape_rng: np.random.Generator | None = None) -> tuple[Mesh, dict]:
    """World mesh of a scanned statue: random real height from its region file, random yaw,
    on a procedural plinth (labelled plinth) unless the scan has its own (a scan under 1 m, a
    bust, always gets a column). Plinth base at z = 0.
    ``shape_rng``: draw the plinth's shape (block, column, stepped) from it; default a block.
    Returns the mesh and the parameters for gt/scene.json."""
    height = float(rng.uniform(*scan.regions.height_m))
    yaw = float(rng.uniform(-180, 180))
    V = scan.vertices * height
    parts = []
    plinth_h = 0.0
    bust = height < 1.0  # busts and heads stand on a column at about chest height, own base or not
    if bust or not scan.regions.has_plinth:
        ext = V[:, :2].max(0) - V[:, :2].min(0)
        plinth_h = float(rng.uniform(0.9, 1.3) - 0.5 * height) if bust else float(rng.uniform(0.25, 0.6))
        size = [float(ext[0] * rng.uniform(1.1, 1.5)), float(ext[1] * rng.uniform(1.1, 1.5)), plinth_h]
        pid = schema.by_name["plinth"].id if "plinth" in schema.by_name else BODY
        if shape_rng is None:
            parts.append(box([0, 0, plinth_h / 2], size, pid))
        else:  # randomised backgrounds: blocks, columns, stepped plinths
            from .randomise import plinth_shape
            parts.append(plinth_shape(shape_rng, size[0], size[1], plinth_h, pid))
    V = V + [0, 0, plinth_h]
    statue = Mesh(V, vertex_normals(V, scan.triangles), scan.triangles.copy(), scan.labels.copy())
    mesh = Mesh.concat([statue, *parts]) if parts else statue
    c, s = np.cos(np.radians(yaw)), np.sin(np.radians(yaw))
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    mesh.vertices = mesh.vertices @ Rz.T
    mesh.normals = mesh.normals @ Rz.T
    return mesh, {"mesh": scan.name, "height": height, "yaw_deg": yaw, "plinth_height": plinth_h}
