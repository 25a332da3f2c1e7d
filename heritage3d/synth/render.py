"""CPU rendering of a statue in its surroundings with open3d's RaycastingScene.

One ray per pixel through the pixel centre, so depth and labels are exact for
that pixel; Lambertian shading (plus a Blinn-Phong highlight for shiny materials)
from directional, point and spot lights with cast shadows, uniform and sky
ambient; band-limited solid textures. Rays that hit nothing show the sky or a
backdrop photograph (depth inf, label background). Per-view occluders (posts,
barriers, visitors) are background in the label maps and nearest in the depth.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import open3d as o3d

from ..core.colmap_io import View
from ..core.geometry import camera_rays
from ..core.labels import BACKGROUND
from .statue import Mesh
from .texture import WALL, SolidNoise, room_albedo, specular, statue_albedo

STATUE, ROOM, OCCLUDER = 0, 1, 2  # geometry ids; occluders are cast in a scene of their own
_MISS = np.iinfo(np.uint32).max   # open3d's geometry id of a ray that hit nothing


@dataclass
class Lighting:
    """The plain museum lighting: a key light with shadows, a fill light, uniform ambient."""
    key_dir: np.ndarray      # (3,) unit vector towards the key light
    fill_dir: np.ndarray
    key: float
    fill: float
    ambient: float

    def rig(self) -> "LightRig":
        one = np.ones(3)
        return LightRig("museum", [Light(self.key * one, direction=np.asarray(self.key_dir, float)),
                                   Light(self.fill * one, direction=np.asarray(self.fill_dir, float),
                                         shadows=False)], self.ambient * one, np.zeros(3))


@dataclass
class Light:
    color: np.ndarray                    # (3,) linear RGB intensity (1 = white at full strength)
    direction: np.ndarray | None = None  # directional light: unit vector towards it
    position: np.ndarray | None = None   # point / spot light: world position (m)
    axis: np.ndarray | None = None       # spot: unit vector it points along
    cone_deg: float = 180.0              # spot: half-angle of the cone (the outer 25 % fades)
    reach: float = 1.0                   # point / spot: distance (m) with intensity ``color``; 1/d^2 beyond
    shadows: bool = True
    on_camera: bool = False              # a flash: placed at the camera centre of each view

    def to_dict(self) -> dict:
        return {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v)
                for k, v in self.__dict__.items()}


@dataclass
class LightRig:
    kind: str                 # museum | sun | overcast | spots | flash
    lights: list[Light]
    ambient: np.ndarray       # (3,) uniform ambient
    sky: np.ndarray           # (3,) ambient from above: sky * (0.5 + 0.5 n_z) (overcast, sun's sky)
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "lights": [lt.to_dict() for lt in self.lights],
                "ambient": self.ambient.tolist(), "sky": self.sky.tolist(), **self.extra}


def random_lighting(rng: np.random.Generator) -> Lighting:
    def unit(elev_lo, elev_hi):
        az, el = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(elev_lo, elev_hi))
        return np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)])
    return Lighting(unit(30, 70), unit(5, 30), float(rng.uniform(0.6, 0.8)),
                    float(rng.uniform(0.15, 0.3)), float(rng.uniform(0.18, 0.28)))


@dataclass
class Occluders:
    """Per-view occluding objects: a mesh and a linear RGB albedo per triangle (M, 3)."""
    mesh: Mesh
    albedo: np.ndarray
    kinds: list[str] = field(default_factory=list)


class Scene:
    def __init__(self, statue: Mesh, material: str, room: Mesh, room_kind: np.ndarray,
                 lighting: Lighting | LightRig, texture_seed: int, room_palette: np.ndarray,
                 plinth_material: str | None = None, plinth_id: int | None = None,
                 sky: tuple[np.ndarray, np.ndarray] | None = None):
        """``plinth_material``: albedo of the triangles labelled ``plinth_id`` (default: the
        statue's). ``sky``: (zenith, horizon) linear RGB shown where rays miss (default black)."""
        self.statue, self.room, self.room_kind = statue, room, room_kind
        self.material, self.room_palette = material, room_palette
        self.rig = lighting.rig() if isinstance(lighting, Lighting) else lighting
        self.lighting = lighting
        self.plinth_material, self.plinth_id, self.sky = plinth_material, plinth_id, sky
        self.noise = SolidNoise(texture_seed)
        self.room_noise = SolidNoise(texture_seed + 1)
        self.rc = o3d.t.geometry.RaycastingScene()
        for mesh in (statue, room):
            self.rc.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                                  o3d.core.Tensor(mesh.triangles.astype(np.uint32)))
        self._occ = None  # (raycasting scene, Occluders) of the view being rendered
        self._backdrop_walls = False

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
        """Nearest hit of rays (N, 3) + (N, 3) among the statue, the room and the current
        view's occluders (geometry id OCCLUDER)."""
        rays = o3d.core.Tensor(np.concatenate([origins, dirs], -1).astype(np.float32).reshape(-1, 6))
        hit = {k: v.numpy() for k, v in self.rc.cast_rays(rays).items()}
        if self._occ is not None:
            occ = {k: v.numpy() for k, v in self._occ[0].cast_rays(rays).items()}
            nearer = occ["t_hit"] < hit["t_hit"]
            for k in hit:
                hit[k] = hit[k].copy()
                hit[k][nearer] = occ[k][nearer]
            hit["geometry_ids"][nearer] = OCCLUDER
        return hit

    def statue_visible(self, points: np.ndarray, center: np.ndarray, rel_tol: float = 1e-4) -> np.ndarray:
        """(N,) bool: is each statue surface point (N, 3) the first hit seen from ``center``?"""
        d = points - center
        dist = np.linalg.norm(d, axis=1)
        hit = self.cast(np.broadcast_to(center, d.shape), d / dist[:, None])
        return (hit["geometry_ids"] == STATUE) & (hit["t_hit"] >= dist * (1 - rel_tol) - 1e-6)

    def _shading_normals(self, hit, geom, prim):
        if geom == OCCLUDER:  # flat-shaded
            n = hit["primitive_normals"]
            return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        mesh = self.statue if geom == STATUE else self.room
        tri = mesh.triangles[prim]
        u, v = hit["primitive_uvs"][:, 0:1], hit["primitive_uvs"][:, 1:2]
        n = (1 - u - v) * mesh.normals[tri[:, 0]] + u * mesh.normals[tri[:, 1]] + v * mesh.normals[tri[:, 2]]
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)

    def _materials(self, geom: np.ndarray, prim: np.ndarray) -> np.ndarray:
        """(N,) material name per statue hit (the plinth may have its own)."""
        mat = np.full(len(geom), self.material, object)
        if self.plinth_material and self.plinth_id is not None:
            s = geom == STATUE
            plinth = np.zeros(len(geom), bool)
            plinth[s] = self.statue.labels[prim[s]] == self.plinth_id
            mat[plinth] = self.plinth_material
        return mat

    def albedo(self, points: np.ndarray, geom: np.ndarray, prim: np.ndarray, footprint=None) -> np.ndarray:
        """(N, 3) albedo of surface points given their geometry and triangle ids."""
        out = np.zeros((len(points), 3))
        mats = self._materials(geom, prim)
        for g in (STATUE, ROOM, OCCLUDER):
            sel = geom == g
            if not sel.any():
                continue
            fp = None if footprint is None else footprint[sel]
            if g == STATUE:
                for m in np.unique(mats[sel]):
                    ms = sel & (mats == m)
                    out[ms] = statue_albedo(m, self.noise, points[ms], None if footprint is None else footprint[ms])
            elif g == ROOM:
                out[sel] = room_albedo(self.room_kind[prim[sel]], self.room_noise, points[sel],
                                       self.room_palette, fp)
            else:
                out[sel] = self._occ[1].albedo[prim[sel]]
        return out

    def _light(self, lt: Light, pts: np.ndarray, normals: np.ndarray, to_eye: np.ndarray,
               center: np.ndarray, target_dist: float) -> tuple[np.ndarray, np.ndarray]:
        """Diffuse factor (N,) and half-vector cosine (N,) of one light at points (N, 3)."""
        if lt.direction is not None and not lt.on_camera:
            L = np.broadcast_to(lt.direction / np.linalg.norm(lt.direction), pts.shape)
            dist = np.full(len(pts), np.inf)
            atten = np.ones(len(pts))
        else:
            pos = center if lt.on_camera else lt.position
            reach = target_dist if lt.on_camera else lt.reach
            d = pos - pts
            dist = np.linalg.norm(d, axis=1)
            L = d / np.maximum(dist, 1e-9)[:, None]
            # inverse square, capped at 4x: nothing nearer than half the reach burns out completely
            atten = np.minimum((reach / np.maximum(dist, 1e-3)) ** 2, 4.0)
            if lt.axis is not None and lt.cone_deg < 180:
                cos = -(L @ (lt.axis / np.linalg.norm(lt.axis)))
                c_out, c_in = np.cos(np.radians(lt.cone_deg)), np.cos(np.radians(0.75 * lt.cone_deg))
                atten = atten * np.clip((cos - c_out) / max(c_in - c_out, 1e-6), 0, 1)
        cos_l = np.einsum("ij,ij->i", normals, L)
        lit = (cos_l > 0) & (atten > 0)
        if lt.shadows and lit.any():
            idx = np.flatnonzero(lit)
            sh = self.cast(pts[idx] + normals[idx] * 1e-3, L[idx])
            # the room never shadows (lights are inside it); the statue and occluders do
            blocked = (sh["geometry_ids"] != ROOM) & (sh["geometry_ids"] != _MISS) & (sh["t_hit"] < dist[idx])
            lit[idx[blocked]] = False
        diffuse = np.where(lit, np.clip(cos_l, 0, None) * atten, 0.0)
        h = L + to_eye
        h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-12)
        cos_h = np.where(lit, np.clip(np.einsum("ij,ij->i", normals, h), 0, None) * np.sqrt(atten), 0.0)
        return diffuse, cos_h

    def render_linear(self, view: View, occluders: Occluders | None = None,
                      backdrop: np.ndarray | None = None,
                      backdrop_walls: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """-> linear radiance (H, W, 3) float, z-depth (H, W) float32 (inf on a miss), label map
        (H, W) uint8 (part id, 0 body, 255 not statue: room, occluders, sky). ``backdrop``
        (H, W, 3) linear RGB is shown where rays miss (else the sky, else black) and, with
        ``backdrop_walls``, on the room's walls too (a photo mural: depth stays the wall's)."""
        self._backdrop_walls = backdrop_walls
        H, W = view.height, view.width
        self._occ = None
        if occluders is not None and len(occluders.mesh.triangles):
            rc = o3d.t.geometry.RaycastingScene()
            rc.add_triangles(o3d.core.Tensor(occluders.mesh.vertices.astype(np.float32)),
                             o3d.core.Tensor(occluders.mesh.triangles.astype(np.uint32)))
            self._occ = (rc, occluders)
        try:
            return self._render(view, backdrop, H, W)
        finally:
            self._occ = None

    def _render(self, view: View, backdrop, H: int, W: int):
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
        miss = ~ok
        if miss.any():
            if backdrop is not None:
                color[miss] = backdrop.reshape(-1, 3)[miss]
            elif self.sky is not None:
                up = dirs[miss, 2] / np.linalg.norm(dirs[miss], axis=1)
                w = np.clip(up, 0, 1)[:, None] ** 0.6
                color[miss] = self.sky[1] + (self.sky[0] - self.sky[1]) * w
        idx = np.flatnonzero(ok)
        pts = center + dirs[idx] * t[idx, None]
        normals = np.zeros((len(idx), 3))
        for g in (STATUE, ROOM, OCCLUDER):
            sel = geom[idx] == g
            if sel.any():
                normals[sel] = self._shading_normals({k: v[idx][sel] for k, v in hit.items()}, g, prim[idx][sel])
        # face the normal towards the camera (room walls are seen from inside)
        view_dir = dirs[idx] / np.linalg.norm(dirs[idx], axis=1, keepdims=True)
        flip = np.sum(normals * view_dir, 1) > 0
        normals[flip] *= -1
        footprint = t[idx] / view.K[0, 0] * np.linalg.norm(dirs_cam[idx], axis=1)
        g_idx, p_idx = geom[idx], prim[idx]
        alb = self.albedo(pts, g_idx, p_idx, footprint)
        rig = self.rig
        shade = np.broadcast_to(rig.ambient, (len(idx), 3)).copy()
        if np.any(rig.sky):
            shade += rig.sky * (0.5 + 0.5 * normals[:, 2:3])
        mats = self._materials(g_idx, p_idx)
        ks = np.zeros(len(idx))
        expo = np.ones(len(idx))
        st_hit = g_idx == STATUE
        for m in np.unique(mats[st_hit]) if st_hit.any() else []:
            sel = st_hit & (mats == m)
            ks[sel], expo[sel] = specular(m)
        spec = np.zeros((len(idx), 3))
        target_dist = float(np.linalg.norm(center - np.r_[0, 0, self.statue.vertices[:, 2].mean()]))
        for lt in rig.lights:
            diffuse, cos_h = self._light(lt, pts, normals, -view_dir, center, target_dist)
            shade += diffuse[:, None] * lt.color
            if ks.any():
                spec += (ks * cos_h ** expo)[:, None] * lt.color
        color[idx] = alb * shade + spec
        if backdrop is not None and self._backdrop_walls:
            wall = np.zeros(len(t), bool)
            room_hit = ok & (geom == ROOM)
            wall[room_hit] = self.room_kind[prim[room_hit]] == WALL
            color[wall] = backdrop.reshape(-1, 3)[wall]
        return color.reshape(H, W, 3), depth.reshape(H, W), labels.reshape(H, W)

    def render(self, view: View, occluders: Occluders | None = None,
               backdrop: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """-> image (H, W, 3) uint8 RGB (gamma 2.2), z-depth (H, W) float32 (inf on a miss),
        label map (H, W) uint8 (part id, 0 body, 255 not statue)."""
        color, depth, labels = self.render_linear(view, occluders, backdrop)
        return to_srgb(color), depth, labels


def to_srgb(color: np.ndarray) -> np.ndarray:
    """Linear radiance (..., 3) -> uint8 with gamma 2.2, clipped at 1."""
    return (np.clip(color, 0, 1) ** (1 / 2.2) * 255 + 0.5).astype(np.uint8)


def motion_blur(image: np.ndarray, length: float, angle_deg: float) -> np.ndarray:
    """Convolve an image (H, W, 3) uint8 with a normalised line kernel of ``length`` px."""
    k = int(np.ceil(length)) | 1
    kernel = np.zeros((k, k), np.float32)
    c = k // 2
    dx, dy = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))
    for s in np.linspace(-length / 2, length / 2, 4 * k):
        x, y = c + s * dx, c + s * dy
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - x0, y - y0  # bilinear splat keeps sub-pixel directions smooth
        for xx, yy, w in ((x0, y0, (1 - fx) * (1 - fy)), (x0 + 1, y0, fx * (1 - fy)),
                          (x0, y0 + 1, (1 - fx) * fy), (x0 + 1, y0 + 1, fx * fy)):
            if 0 <= xx < k and 0 <= yy < k:
                kernel[yy, xx] += w
    kernel /= kernel.sum()
    return cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_REFLECT)
