"""CPU rendering of a statue in a room with open3d's RaycastingScene.

One ray per pixel through the pixel centre, so depth and labels are exact for
that pixel; Lambertian shading from a key and a fill light with cast shadows
from the key light; band-limited solid textures.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from ..colmap_io import View
from ..geometry import camera_rays
from ..labels import BACKGROUND
from .statue import Mesh
from .texture import SolidNoise, room_albedo, statue_albedo

STATUE, ROOM = 0, 1  # geometry ids in the raycasting scene


@dataclass
class Lighting:
    key_dir: np.ndarray      # (3,) unit vector towards the key light
    fill_dir: np.ndarray
    key: float
    fill: float
    ambient: float


def random_lighting(rng: np.random.Generator) -> Lighting:
    def unit(elev_lo, elev_hi):
        az, el = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(elev_lo, elev_hi))
        return np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)])
    return Lighting(unit(30, 70), unit(5, 30), float(rng.uniform(0.6, 0.8)),
                    float(rng.uniform(0.15, 0.3)), float(rng.uniform(0.18, 0.28)))


class Scene:
    def __init__(self, statue: Mesh, material: str, room: Mesh, room_kind: np.ndarray,
                 lighting: Lighting, texture_seed: int, room_palette: np.ndarray):
        self.statue, self.room, self.room_kind = statue, room, room_kind
        self.material, self.lighting, self.room_palette = material, lighting, room_palette
        self.noise = SolidNoise(texture_seed)
        self.room_noise = SolidNoise(texture_seed + 1)
        self.rc = o3d.t.geometry.RaycastingScene()
        for mesh in (statue, room):
            self.rc.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                                  o3d.core.Tensor(mesh.triangles.astype(np.uint32)))

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
        rays = np.concatenate([origins, dirs], -1).astype(np.float32).reshape(-1, 6)
        return {k: v.numpy() for k, v in self.rc.cast_rays(o3d.core.Tensor(rays)).items()}

    def statue_visible(self, points: np.ndarray, center: np.ndarray, rel_tol: float = 1e-4) -> np.ndarray:
        """(N,) bool: is each statue surface point (N, 3) the first hit seen from ``center``?"""
        d = points - center
        dist = np.linalg.norm(d, axis=1)
        hit = self.cast(np.broadcast_to(center, d.shape), d / dist[:, None])
        return (hit["geometry_ids"] == STATUE) & (hit["t_hit"] >= dist * (1 - rel_tol) - 1e-6)

    def _shading_normals(self, hit, geom, prim):
        mesh = self.statue if geom == STATUE else self.room
        tri = mesh.triangles[prim]
        u, v = hit["primitive_uvs"][:, 0:1], hit["primitive_uvs"][:, 1:2]
        n = (1 - u - v) * mesh.normals[tri[:, 0]] + u * mesh.normals[tri[:, 1]] + v * mesh.normals[tri[:, 2]]
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)

    def albedo(self, points: np.ndarray, geom: np.ndarray, prim: np.ndarray, footprint=None) -> np.ndarray:
        """(N, 3) albedo of surface points given their geometry and triangle ids."""
        out = np.zeros((len(points), 3))
        s = geom == STATUE
        fp = None if footprint is None else footprint[s]
        out[s] = statue_albedo(self.material, self.noise, points[s], fp)
        r = ~s
        fp = None if footprint is None else footprint[r]
        out[r] = room_albedo(self.room_kind[prim[r]], self.room_noise, points[r], self.room_palette, fp)
        return out

    def render(self, view: View) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """-> image (H, W, 3) uint8 RGB, z-depth (H, W) float32 (inf on a miss),
        label map (H, W) uint8 (part id, 0 body, 255 not statue)."""
        H, W = view.height, view.width
        dirs_cam = camera_rays(view.K, W, H).reshape(-1, 3)  # z = 1: t_hit is depth
        dirs = dirs_cam @ view.R
        center = view.center
        hit = self.cast(np.broadcast_to(center, dirs.shape), dirs)
        t = hit["t_hit"].astype(np.float64)
        geom = hit["geometry_ids"].astype(np.int64)
        prim = hit["primitive_ids"].astype(np.int64)
        ok = np.isfinite(t)
        depth = np.where(ok, t, np.inf).astype(np.float32)
        labels = np.full(len(t), BACKGROUND, np.uint8)
        st = ok & (geom == STATUE)
        labels[st] = self.statue.labels[prim[st]]

        color = np.zeros((len(t), 3))
        idx = np.flatnonzero(ok)
        pts = center + dirs[idx] * t[idx, None]
        normals = np.zeros((len(idx), 3))
        for g in (STATUE, ROOM):
            sel = geom[idx] == g
            normals[sel] = self._shading_normals({k: v[idx][sel] for k, v in hit.items()}, g, prim[idx][sel])
        # face the normal towards the camera (room walls are seen from inside)
        view_dir = dirs[idx] / np.linalg.norm(dirs[idx], axis=1, keepdims=True)
        flip = np.sum(normals * view_dir, 1) > 0
        normals[flip] *= -1
        footprint = t[idx] / view.K[0, 0] * np.linalg.norm(dirs_cam[idx], axis=1)
        alb = self.albedo(pts, geom[idx], prim[idx], footprint)
        L = self.lighting
        shadow_origin = pts + normals * 1e-3
        shadow = self.cast(shadow_origin, np.broadcast_to(L.key_dir, pts.shape))
        lit = shadow["geometry_ids"] != STATUE  # the room never shadows: the light is inside it
        key = np.clip(normals @ L.key_dir, 0, None) * lit
        fill = np.clip(normals @ L.fill_dir, 0, None)
        shade = L.ambient + L.key * key + L.fill * fill
        color[idx] = alb * shade[:, None]
        image = (np.clip(color, 0, 1) ** (1 / 2.2) * 255 + 0.5).astype(np.uint8).reshape(H, W, 3)
        return image, depth.reshape(H, W), labels.reshape(H, W)
