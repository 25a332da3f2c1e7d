"""Region-file previews: a scanned mesh drawn in its part colours from the front, the
statue's left side, the back and its right side, so a person can check a region
file (anatomical sides included) at a glance.

``heritage3d synth-preview annotations/meshes/Maria.yaml --meshes training/meshes -o Maria.png``
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import open3d as o3d

from ..core.errors import InputError
from ..core.labels import BACKGROUND, LabelSchema, load_schema
from .meshes import ScannedMesh, load_region_file

# (title, direction from the statue to the camera in the statue frame: faces +y, right +x)
PANELS = (("front", (0, 1, 0)), ("statue's left side", (-1, 0, 0)), ("back", (0, -1, 0)),
          ("statue's right side", (1, 0, 0)))


def render_labels(V: np.ndarray, T: np.ndarray, labels: np.ndarray, toward: np.ndarray,
                  size: int) -> tuple[np.ndarray, np.ndarray]:
    """Orthographic view of a mesh (V (N, 3) with z up, T (M, 3), labels (M,)) seen from
    direction ``toward`` (3,), z up in the image -> label map (size, size) uint8 (255 miss)
    and a shading factor (size, size) float in [0, 1]."""
    toward = np.asarray(toward, float) / np.linalg.norm(toward)
    right = np.cross([0, 0, 1.0], toward)  # image x axis, seen from the camera
    up = np.array([0, 0, 1.0])
    lo, hi = V.min(0), V.max(0)
    c = (lo + hi) / 2
    extent = 1.05 * max(hi[2] - lo[2], np.abs((V - c) @ right).max() * 2)
    s = (np.arange(size) + 0.5) / size - 0.5
    X, Y = np.meshgrid(s * extent, -s * extent)
    origins = c + X[..., None] * right + Y[..., None] * up + toward * 10 * extent
    rays = np.concatenate([origins.reshape(-1, 3), np.broadcast_to(-toward, (size * size, 3))], 1)
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(T.astype(np.uint32)))
    hit = rc.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
    prim = hit["primitive_ids"].numpy().astype(np.int64)
    ok = np.isfinite(hit["t_hit"].numpy())
    lab = np.full(size * size, BACKGROUND, np.uint8)
    lab[ok] = labels[prim[ok]]
    n = hit["primitive_normals"].numpy()
    shade = np.where(ok, 0.35 + 0.65 * np.abs(n @ (toward + [0, 0, 0.5]) / np.linalg.norm(toward + [0, 0, 0.5])), 0)
    return lab.reshape(size, size), shade.reshape(size, size)


def preview_image(scan: ScannedMesh, schema: LabelSchema, size: int = 360) -> np.ndarray:
    """(size + 60, 4 * size, 3) uint8 RGB sheet of the four PANELS with titles and a legend."""
    pal = schema.palette().astype(float)
    panels = []
    for title, toward in PANELS:
        lab, shade = render_labels(scan.vertices, scan.triangles, scan.labels, np.array(toward, float), size)
        img = np.where((lab == BACKGROUND)[..., None], 255.0, pal[lab] * shade[..., None])
        img = np.ascontiguousarray(img.astype(np.uint8))
        cv2.putText(img, title, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        panels.append(img)
    sheet = np.concatenate(panels, 1)
    legend = np.full((60, sheet.shape[1], 3), 255, np.uint8)
    x = 8
    present = set(np.unique(scan.labels).tolist())
    for lab in (schema.body, *schema.parts):
        if lab.id not in present:
            continue
        cv2.rectangle(legend, (x, 12), (x + 16, 28), tuple(int(v) for v in lab.color), -1)
        cv2.putText(legend, lab.name, (x + 22, 26), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        x += 30 + 10 * len(lab.name)
    cv2.putText(legend, f"{scan.name}: left/right = the statue's own (front view: its right is on the image left)",
                (8, 50), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([sheet, legend], 0)


def write_preview(region_file: str | Path, mesh: str | Path | None, out: str | Path,
                  labels: str | Path | None = None, size: int = 360) -> Path:
    """Render the preview of a region file to ``out`` (PNG). ``mesh``: the mesh file, or a
    folder holding it (default: the region file's folder)."""
    schema = load_schema(labels)
    rf = load_region_file(region_file, schema)
    mesh = Path(mesh) if mesh else Path(region_file).parent
    path = mesh / rf.mesh if mesh.is_dir() else mesh
    if not path.is_file():
        raise InputError(f"{path}: mesh file of {region_file} not found (pass --mesh FILE or folder)")
    scan = ScannedMesh.load(path, rf, schema)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.png")
    cv2.imwrite(str(tmp), preview_image(scan, schema, size)[..., ::-1])
    tmp.replace(out)
    return out
