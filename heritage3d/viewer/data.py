"""The viewer's model data: binary buffers (base64 in ``data.js``) plus a JSON header.

``file://`` pages may not fetch() local files in Chromium, so the buffers travel as
base64 strings inside a script that the page loads with a ``<script>`` tag:
``window.H3D = {"meta": {...}, "buffers": {name: base64}}``. Buffers (little endian):

=============  =========  ==========================================================
``pos``        uint16     (N, 3) positions quantised to the points' bounding box:
                          ``xyz = lo + q * step`` (``meta.points.lo``/``step``, model units)
``rgb``        uint8      (N, 3) photo colour
``conf``       uint8      (N,) confidence x 255
``mesh_<i>_v`` uint16     (V, 3) vertices of part mesh i, quantised like ``pos`` to its own
                          box (``meta.meshes[i].lo``/``step``)
``mesh_<i>_f`` uint16/32  (F, 3) its faces (uint32 when V > 65536, ``meta.meshes[i].index``)
``cameras``    float32    (C, 5, 3) camera centre then the 4 image corners of its frustum
``glb``        bytes      ``exports/textured.glb`` when present
=============  =========  ==========================================================

Points are sorted by part id, in random order within a part; ``meta.points.ranges``
gives each part's slice, so the page draws one object per part (hiding a part is hiding
an object) and, while the camera moves, only a prefix of each slice (a uniform sample).
"""
from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np

from .. import logger
from ..core.errors import InputError


def decimate(part: np.ndarray, budget: int, min_per_part: int = 200, seed: int = 0) -> np.ndarray:
    """Sorted indices of at most ~``budget`` points of a cloud with part ids ``part`` (N,):
    a uniform random subset, but every part keeps min(its size, ``min_per_part``) points
    so small parts (a hand) do not vanish from a decimated view."""
    n = len(part)
    if n <= budget:
        return np.arange(n)
    rng = np.random.default_rng(seed)
    keep = np.zeros(n, bool)
    keep[rng.choice(n, budget, replace=False)] = True
    for pid in np.unique(part):
        idx = np.flatnonzero(part == pid)
        short = min(len(idx), min_per_part) - int(keep[idx].sum())
        if short > 0:
            keep[rng.choice(idx[~keep[idx]], short, replace=False)] = True
    return np.flatnonzero(keep)


def quantize(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 3) float -> (uint16 (N, 3), lo (3,), step (3,)) with xyz ~ lo + q * step;
    error <= step / 2 (a 2 m statue: 15 um)."""
    lo, hi = xyz.min(0), xyz.max(0)
    step = np.maximum(hi - lo, 1e-9) / 65535.0
    q = np.clip(np.rint((xyz - lo) / step), 0, 65535).astype(np.uint16)
    return q, lo, step


def _towards_first(views: dict, centroid: np.ndarray) -> np.ndarray:
    """(3,) from the points' centroid towards the first camera (or -y without cameras)."""
    return views[sorted(views)[0]].center - centroid if views else np.array([0.0, -1.0, 0.0])


def statue_frame(frame_file: Path, views: dict, centroid: np.ndarray) -> dict:
    """Orthonormal ``right``, ``up``, ``front`` (statue's facing direction) and ``origin``
    (model units) for the initial view: ``WS/model/frame.json`` when present, otherwise
    up = the cameras' mean up direction (image -y) and front = towards the first camera,
    both made orthogonal to up, origin = the points' centroid. A frame whose front is
    unknown (``"front": null``: no face found) gives up and origin only."""
    src = "cameras"
    up = front = origin = None
    if frame_file.exists():
        try:
            f = json.loads(frame_file.read_text())
            up = np.asarray(f["up"], float)
            front = np.asarray(f["front"] if f.get("front") is not None else _towards_first(views, centroid), float)
            origin = np.asarray(f.get("origin", centroid), float)
            if up.shape != (3,) or front.shape != (3,) or origin.shape != (3,):
                raise ValueError("up/front/origin must be 3-vectors")
            src = str(frame_file)
        except (ValueError, KeyError, TypeError, json.JSONDecodeError) as exc:
            raise InputError(f"{frame_file}: not a statue frame ({exc})") from None
    if up is None:
        if not views:
            up, front = np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0])
        else:
            up = np.mean([v.R.T @ np.array([0.0, -1.0, 0.0]) for v in views.values()], 0)
            front = _towards_first(views, centroid)
        origin = centroid
    up = up / max(np.linalg.norm(up), 1e-12)
    front = front - up * (front @ up)
    if np.linalg.norm(front) < 1e-9:  # front along up: any horizontal direction
        front = np.cross(up, [1.0, 0, 0]) if abs(up[0]) < 0.9 else np.cross(up, [0, 1.0, 0])
    front = front / np.linalg.norm(front)
    right = np.cross(up, front)
    return {"right": right.tolist(), "up": up.tolist(), "front": front.tolist(),
            "origin": np.asarray(origin, float).tolist(), "source": src}


def frustums(views: dict, centroid: np.ndarray, scale: float) -> np.ndarray:
    """(C, 5, 3) float32: each camera's centre and the world positions of its image
    corners (0,0), (w,0), (w,h), (0,h) at a depth of ``scale`` x its distance to
    ``centroid`` (so the pyramids point at the statue), cameras sorted by name."""
    out = []
    for name in sorted(views):
        v = views[name]
        c = v.center
        d = scale * float(np.linalg.norm(c - centroid))
        kinv = np.linalg.inv(v.K)
        corners = np.array([[0, 0, 1], [v.width, 0, 1], [v.width, v.height, 1], [0, v.height, 1]], float)
        cam = (kinv @ corners.T).T
        cam *= d / cam[:, 2:3]
        out.append(np.vstack([c, (v.R.T @ (cam - v.t).T).T]))  # x_world = R^T (x_cam - t)
    return np.asarray(out, np.float32).reshape(-1, 5, 3)


def read_mesh(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices (V, 3) float32, faces (F, 3) uint32) of a PLY mesh, None if unreadable."""
    import trimesh

    try:
        mesh = trimesh.load(path, process=False, force="mesh")
    except Exception as exc:  # a broken part mesh should not sink the whole viewer
        logger.warning("view: %s: unreadable mesh skipped (%s)", path, exc)
        return None
    if len(mesh.faces) == 0:
        return None
    return np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.uint32)


def b64(arr) -> str:
    return base64.b64encode(np.ascontiguousarray(arr).tobytes() if isinstance(arr, np.ndarray)
                            else bytes(arr)).decode("ascii")


def write_data_js(path: Path, meta: dict, buffers: dict[str, object]) -> int:
    """Write ``window.H3D = {meta, buffers}`` to ``path``; returns its size in bytes.
    Written piece by piece so a 1 M-point model is never one giant Python string."""
    with open(path, "w") as f:
        f.write("window.H3D = {\"meta\": ")
        f.write(json.dumps(meta, separators=(",", ":"), allow_nan=False))
        f.write(", \"buffers\": {")
        for i, (name, arr) in enumerate(buffers.items()):
            f.write(f"{',' if i else ''}\n\"{name}\": \"")
            f.write(b64(arr))
            f.write("\"")
        f.write("}};\n")
    return path.stat().st_size


def clean(value):
    """JSON-safe value of a part-table cell (NaN / inf -> None, numpy -> Python)."""
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.bool_):
        return bool(value)
    return value
