"""Known-answer scenes for the texture stage's tests and benchmark: a coloured mesh
rendered by ray casting into known pinhole cameras, written as a workspace (dense
cameras, photos, depth maps) with an indexed model sampled from the surface."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from ..core.colmap_io import View, pinhole_view, write_array, write_model
from ..core.geometry import look_at
from ..core.io import write_json, write_ply
from ..core.workspace import Workspace
from ..texture.select import cast_view, raycaster


def ring_views(center, radius: float, n: int, width: int, height: int, fov_deg: float = 40.0,
               elevations=(10.0, 35.0), up=(0.0, 0.0, 1.0)) -> list[View]:
    """``n`` pinhole views (width x height, horizontal field of view ``fov_deg``) on rings
    of the given elevations (degrees) around ``center`` at distance ``radius``, looking at it."""
    center = np.asarray(center, float)
    f = width / 2 / np.tan(np.radians(fov_deg) / 2)
    out = []
    for i in range(n):
        el = np.radians(elevations[i % len(elevations)])
        az = 2 * np.pi * i / n
        c = center + radius * np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)])
        R, t = look_at(c, center, up)
        out.append(pinhole_view(f"view_{i:03d}.png", f, f, width / 2, height / 2, R, t, width, height))
    return out


def render(V: np.ndarray, F: np.ndarray, colour: Callable[[np.ndarray], np.ndarray], view: View,
           gain=(1.0, 1.0, 1.0), background=(40, 40, 40), supersample: int = 2):
    """Render surface (V (N, 3), F (M, 3)) with a solid colour function (points (K, 3) ->
    RGB (K, 3) in 0-255) or per-vertex colours (N, 3) into ``view``, each channel times ``gain`` (an exposure / white
    balance change of that photo), ``supersample``^2 rays per pixel averaged. Returns
    (H, W, 3) uint8, z-depth (H, W) float32 (0 = background) and the (H, W) hit mask."""
    scene = raycaster(V, F)
    s = supersample
    fid, z, bc = cast_view(scene, view, s)
    hit = fid >= 0
    from ..core.geometry import camera_rays
    K = np.diag([s, s, 1.0]) @ view.K
    rays = camera_rays(K, view.width * s, view.height * s) @ view.R
    P = view.center + rays[hit] * z[hit, None]
    img = np.zeros(fid.shape + (3,), np.float64)
    img[...] = background
    if callable(colour):
        rgb = colour(P)
    else:  # per-vertex colours (N, 3), interpolated over the faces
        b = bc[hit]
        w = np.stack([1 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], 1)
        rgb = (np.asarray(colour, float)[F[fid[hit]]] * w[..., None]).sum(1)
    img[hit] = rgb * np.asarray(gain)
    img = img.reshape(view.height, s, view.width, s, 3).mean((1, 3))
    hit_px = hit.reshape(view.height, s, view.width, s).mean((1, 3)) > 0.5
    fid1, z1, _ = cast_view(scene, view, 1.0)
    depth = np.where(fid1 >= 0, z1, 0).astype(np.float32)
    return np.clip(np.round(img), 0, 255).astype(np.uint8), depth, hit_px


def build_workspace(ws: Path, V: np.ndarray, F: np.ndarray, colour, views: list[View],
                    part_of: Callable[[np.ndarray], np.ndarray], part_names: dict[int, str],
                    gains=None, points: int = 40000, seed: int = 0, model=None, statue=None) -> Workspace:
    """A workspace for ``heritage3d texture``: dense cameras, rendered photos (PNG) and
    depth maps of the views, and an indexed model of ``points`` surface points (visible
    in some view) with normals, colours and part ids from ``part_of`` (points (K, 3) ->
    part ids (K,), 0 = body; label id = part id). ``model`` (V, F): the surface the
    model points are sampled from (default: the rendered one); ``statue`` (V, F): also
    write statue masks (``WS/segments/probs``, channels background and body) where
    this surface covers each photo. Returns the workspace."""
    import pandas as pd
    import trimesh

    ws = Workspace(ws)
    (ws.images).mkdir(parents=True, exist_ok=True)
    (ws.stereo / "depth_maps").mkdir(parents=True, exist_ok=True)
    write_model(ws.sparse, views)
    gains = gains if gains is not None else [(1.0, 1.0, 1.0)] * len(views)
    for v, g in zip(views, gains):
        img, depth, _ = render(V, F, colour, v, g)
        cv2.imwrite(str(ws.images / v.name), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        write_array(depth, ws.depth_map(v.name))
        if statue is not None:
            write_statue_probs(ws, v, render(*statue, lambda p: np.zeros((len(p), 3)), v)[2])
    if model is not None:
        V, F = model
    mesh = trimesh.Trimesh(V, F, process=False)
    xyz, fi = trimesh.sample.sample_surface_even(mesh, points, seed=seed)
    nrm = mesh.face_normals[fi]
    if callable(colour):
        rgb = colour(xyz)
    else:
        bary = trimesh.triangles.points_to_barycentric(mesh.triangles[fi], xyz)
        rgb = (np.asarray(colour, float)[F[fi]] * bary[..., None]).sum(1)
    rgb = np.clip(rgb, 0, 255).astype(np.uint8)
    part = part_of(xyz).astype(np.int32)
    n = len(xyz)
    write_ply(ws.model / "points.ply", {
        "x": xyz[:, 0].astype(np.float32), "y": xyz[:, 1].astype(np.float32), "z": xyz[:, 2].astype(np.float32),
        "red": rgb[:, 0], "green": rgb[:, 1], "blue": rgb[:, 2],
        "nx": nrm[:, 0].astype(np.float32), "ny": nrm[:, 1].astype(np.float32), "nz": nrm[:, 2].astype(np.float32),
        "scalar_label": part.astype(np.uint8), "scalar_confidence": np.ones(n, np.float32),
        "scalar_views": np.ones(n, np.uint16), "scalar_part": part})
    write_json(ws.model / "labels.json", {str(i): {"name": nm, "color": [200, 200, 200]}
                                          for i, nm in part_names.items()})
    rows = [{"part_id": i, "label_id": i, "name": nm, "label": nm, "points": int((part == i).sum())}
            for i, nm in part_names.items()]
    pd.DataFrame(rows).to_csv(ws.model / "parts.csv", index=False)
    pd.DataFrame(rows).to_parquet(ws.model / "parts.parquet", index=False)
    spacing = float(np.sqrt(mesh.area / points))
    write_json(ws.model / "manifest.json", {"voxel_size": spacing, "points": n})
    return ws


def write_statue_probs(ws: Workspace, view: View, statue: np.ndarray) -> Path:
    """``WS/segments/probs/<stem>.npz`` of a (H, W) bool statue mask: background 255 /
    body 0 channels, the segment stage's format."""
    out = ws.segments / "probs" / f"{Path(view.name).stem}.npz"
    out.parent.mkdir(parents=True, exist_ok=True)
    probs = np.stack([~statue, statue]).astype(np.uint8) * 255
    np.savez_compressed(out, probs=probs, label_ids=np.array([255, 0], np.int64))
    return out


def stripes(period: float = 0.25):
    """A solid colour function (points (K, 3) -> RGB (K, 3)): smooth colour bands along
    z and azimuth with ``period`` (scene units), so every region has its own colour."""
    def colour(p: np.ndarray) -> np.ndarray:
        a = np.arctan2(p[:, 1], p[:, 0])
        r = 128 + 100 * np.sin(2 * np.pi * p[:, 2] / period)
        g = 128 + 100 * np.sin(3 * a)
        b = 128 + 100 * np.cos(2 * np.pi * (p[:, 0] + p[:, 2]) / (1.7 * period))
        return np.stack([r, g, b], 1)
    return colour
