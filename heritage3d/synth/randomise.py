"""Domain randomisation for ``synth --mode photos``: five factors, each switchable.

- ``materials``: white marble, weathered limestone, dark bronze, green-patina bronze,
  terracotta, plaster (texture.py), with highlights on polished marble and bronze; the
  plinth gets a stone of its own.
- ``lighting``: sun + sky (hard shadows, bluish ambient), overcast (soft, high ambient
  from the sky), museum spots (1-3 spot lights with inverse-square falloff), on-camera
  flash, or the plain museum key + fill.
- ``backgrounds``: procedural rooms of random size, streets (paved ground and facades
  with windows under a sky), photographs as backdrops (``backgrounds`` folders, shown
  where the rays miss: behind a floor, or instead of the street's sky), and plinths of
  several shapes and stones under scanned statues.
- ``camera``: focal 24-85 mm (35-mm equivalent), portrait or landscape, in-plane rotation
  (a few degrees, up to 30, or 90), exposure, white balance, defocus (whole image or
  background only), motion blur, sensor noise, JPEG quality 35-95.
- ``occluders``: posts, rope barriers and visitors (capsules) between the camera and the
  statue; background in the label maps, nearest surface in the depth.

Each factor draws from a random stream of its own (seed, statue, factor), so switching
one factor off leaves the statue, its views and the other factors as they were: an
ablation compares like with like. The GT stays exact: labels and depth come from the
same rays as the image; blur and noise act on the image only, as in a real camera.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..core.colmap_io import View
from ..core.errors import InputError
from ..core.geometry import intrinsics, look_at
from .render import Light, LightRig, Occluders, motion_blur
from .statue import Mesh, box, capsule, ellipsoid
from .texture import DR_MATERIALS, FACADE_X, FACADE_Y, GROUND, WALL

FACTORS = ("materials", "lighting", "backgrounds", "camera", "occluders")
PLINTH_MATERIALS = ("limestone", "white_marble", "plaster", "stone", "marble")
PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png")
_STREAM = {f: 100 + i for i, f in enumerate(FACTORS)}  # rng stream ids per factor


def factor_rng(seed: int, statue: int, factor: str, view: int | None = None) -> np.random.Generator:
    key = [seed, statue, _STREAM[factor]] + ([] if view is None else [view])
    return np.random.default_rng(key)


def active(conf) -> dict[str, bool]:
    """Which factors are on: the config's ``dr_<factor>``, where None means on in photos mode."""
    return {f: (conf.mode == "photos") if getattr(conf, f"dr_{f}") is None else bool(getattr(conf, f"dr_{f}"))
            for f in FACTORS}


# ---- materials -------------------------------------------------------------------

def random_materials(rng) -> tuple[str, str]:
    """(statue material, plinth material)."""
    return str(rng.choice(DR_MATERIALS)), str(rng.choice(PLINTH_MATERIALS))


# ---- lighting --------------------------------------------------------------------

def _unit(az, el):
    return np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)])


def random_rig(rng, env: str, top: float) -> LightRig:
    """A random light rig; outdoor environments (street, photo) get sun, overcast or flash,
    rooms museum spots, flash, overcast skylight or the plain key + fill."""
    kinds = ("sun", "overcast", "flash") if env != "room" else ("museum", "spots", "flash", "overcast")
    p = (0.5, 0.35, 0.15) if env != "room" else (0.3, 0.4, 0.15, 0.15)
    kind = str(rng.choice(kinds, p=p))
    warm = np.array([1.0, 0.93, 0.82])
    if kind == "sun":
        sun = Light(warm * rng.uniform(0.9, 1.4), direction=_unit(rng.uniform(0, 2 * np.pi),
                                                                   np.radians(rng.uniform(12, 70))))
        sky = np.array([0.22, 0.30, 0.45]) * rng.uniform(0.5, 1.0)
        return LightRig(kind, [sun], np.array([0.05, 0.045, 0.04]) * rng.uniform(0.5, 1.5), sky)
    if kind == "overcast":  # soft: most light is the sky's, a weak shadowless key from above
        soft = Light(np.ones(3) * rng.uniform(0.1, 0.25), direction=_unit(rng.uniform(0, 2 * np.pi),
                                                                          np.radians(rng.uniform(50, 85))),
                     shadows=False)
        grey = np.array([0.93, 0.96, 1.0])
        return LightRig(kind, [soft], grey * rng.uniform(0.25, 0.4), grey * rng.uniform(0.25, 0.45))
    if kind == "spots":
        lights = []
        for _ in range(int(rng.integers(1, 4))):
            az = rng.uniform(0, 2 * np.pi)
            pos = np.r_[_unit(az, 0)[:2] * rng.uniform(1.2, 3.5), top + rng.uniform(0.3, 2.0)]
            aim = np.array([0, 0, top * rng.uniform(0.4, 0.9)]) + rng.normal(0, 0.1, 3)
            axis = aim - pos
            lights.append(Light(warm * rng.uniform(0.6, 1.3), position=pos, axis=axis / np.linalg.norm(axis),
                                cone_deg=float(rng.uniform(18, 45)), reach=float(np.linalg.norm(axis))))
        return LightRig(kind, lights, np.ones(3) * rng.uniform(0.04, 0.12), np.zeros(3))
    if kind == "flash":  # camera-mounted: frontal light, shadows just behind the statue's edges
        flash = Light(np.array([1.0, 0.98, 0.95]) * rng.uniform(0.7, 1.2), on_camera=True)
        return LightRig(kind, [flash], np.ones(3) * rng.uniform(0.03, 0.12), np.zeros(3))
    # museum: the plain key + fill, with a warm or cool tint
    key = _unit(rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(30, 70)))
    fill = _unit(rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(5, 30)))
    tint = np.exp(rng.normal(0, 0.06, 3))
    return LightRig(kind, [Light(tint * rng.uniform(0.6, 0.8), direction=key),
                           Light(tint * rng.uniform(0.15, 0.3), direction=fill, shadows=False)],
                    tint * rng.uniform(0.18, 0.28), np.zeros(3))


# ---- backgrounds -----------------------------------------------------------------

def list_backgrounds(folders) -> list[Path]:
    """Photos (jpg/png) in the given folders (not recursive); a folder without any is an error."""
    out = []
    for folder in folders:
        folder = Path(folder)
        if not folder.is_dir():
            raise InputError(f"{folder}: --backgrounds folder does not exist")
        photos = sorted(p for p in folder.iterdir() if p.suffix.lower() in PHOTO_SUFFIXES and p.is_file())
        if not photos:
            raise InputError(f"{folder}: no background photos ({'/'.join(PHOTO_SUFFIXES)})")
        out += photos
    return out


class Backdrops:
    """Background photographs, read once and kept at most 1024 px on their long side."""

    def __init__(self, paths: list[Path]):
        self.paths, self._cache = list(paths), {}

    def __len__(self):
        return len(self.paths)

    def image(self, i: int) -> np.ndarray:
        if i not in self._cache:
            img = cv2.imread(str(self.paths[i]), cv2.IMREAD_COLOR)
            if img is None:
                raise InputError(f"{self.paths[i]}: cannot read background photo")
            s = 1024 / max(img.shape[:2])
            if s < 1:
                img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
            self._cache[i] = img[..., ::-1]
        return self._cache[i]

    def sample(self, rng, width: int, height: int) -> tuple[np.ndarray, dict]:
        """A random crop with the view's aspect, flipped or not, resized to (height, width, 3)
        linear RGB, dimmed or brightened a little; and its record."""
        i = int(rng.integers(len(self)))
        img = self.image(i)
        h, w = img.shape[:2]
        aspect = width / height
        scale = rng.uniform(0.5, 1.0)
        ch = int(min(h, w / aspect) * scale)
        cw = max(1, int(ch * aspect))
        ch = max(1, ch)
        y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
        crop = img[y0:y0 + ch, x0:x0 + cw]
        if rng.random() < 0.5:
            crop = crop[:, ::-1]
        crop = cv2.resize(np.ascontiguousarray(crop), (width, height), interpolation=cv2.INTER_AREA)
        gain = rng.uniform(0.6, 1.1)
        return (crop.astype(np.float64) / 255) ** 2.2 * gain, {"photo": self.paths[i].name, "crop": [x0, y0, cw, ch]}


def ground_quad(size: float, kind: int) -> tuple[Mesh, np.ndarray]:
    """A square ground quad (size x size m) at z = 0, facing up, split into a grid so that
    its triangles stay small (texture footprints use the hit point, not the triangle)."""
    n = 8
    g = np.linspace(-size / 2, size / 2, n + 1)
    X, Y = np.meshgrid(g, g)
    V = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    T = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    mesh = Mesh(V, np.tile([0, 0, 1.0], (len(V), 1)), T, np.zeros(len(T), np.uint8))
    return mesh, np.full(len(T), kind, np.uint8)


def street(rng) -> tuple[Mesh, np.ndarray, float]:
    """Paved ground and 3-5 building blocks around a square; -> mesh, per-triangle surface
    kind, and the free radius around the statue (m)."""
    ground, kinds = ground_quad(120.0, GROUND)
    parts, part_kinds = [ground], [kinds]
    free = rng.uniform(9, 18)
    n = int(rng.integers(3, 6))
    for k in range(n):
        az = 2 * np.pi * (k + rng.uniform(-0.25, 0.25)) / n
        w, d, h = rng.uniform(10, 25), rng.uniform(6, 12), rng.uniform(8, 22)
        dist = free + d / 2 + rng.uniform(0, 4)
        c = np.r_[_unit(az, 0)[:2] * dist, h / 2]
        # align the block with the nearer axis so its facades face x or y
        size = [w, d, h] if abs(np.cos(az)) < abs(np.sin(az)) else [d, w, h]
        b = box(c, size)
        nz = b.normals[b.triangles[:, 0]]
        kind = np.where(np.abs(nz[:, 2]) > 0.5, WALL, np.where(np.abs(nz[:, 0]) > 0.5, FACADE_X, FACADE_Y))
        parts.append(b)
        part_kinds.append(kind.astype(np.uint8))
    return Mesh.concat(parts), np.concatenate(part_kinds), float(free)


def street_palette(rng) -> np.ndarray:
    stone = rng.uniform(0.3, 0.55) * np.array([1.0, 0.97, 0.92])
    facade = rng.uniform(0.4, 0.85, 3)
    return np.stack([stone, stone * 0.9, facade])


def random_sky(rng) -> tuple[np.ndarray, np.ndarray]:
    """(zenith, horizon) linear RGB: blue to pale, or grey for an overcast day."""
    if rng.random() < 0.3:
        g = rng.uniform(0.5, 0.9)
        return np.array([g, g, g * 1.03]), np.array([g, g, g]) * 1.1
    return np.array([0.12, 0.25, 0.65]) * rng.uniform(0.7, 1.3), np.array([0.65, 0.75, 0.88]) * rng.uniform(0.8, 1.1)


def plinth_shape(rng, width: float, depth: float, height: float, label: int) -> Mesh:
    """A plinth of random shape: a block, a round column, or a block on a wider step."""
    shape = rng.choice(["block", "column", "stepped"])
    if shape == "column":
        r = 0.5 * max(width, depth)
        # a capsule with flat ends is a cylinder: cap spheres sink inside a wider disc top
        body = capsule([0, 0, 0.0], [0, 0, height], r, label=label, res=32)
        top = box([0, 0, height - 0.02], [2 * r * 1.1, 2 * r * 1.1, 0.04], label)
        base = box([0, 0, 0.03], [2 * r * 1.15, 2 * r * 1.15, 0.06], label)
        m = Mesh.concat([body, top, base])
        m.vertices[:, 2] = np.clip(m.vertices[:, 2], 0, height)
        return m
    if shape == "stepped":
        step = min(0.15, 0.3 * height)
        return Mesh.concat([box([0, 0, step / 2], [width * 1.25, depth * 1.25, step], label),
                            box([0, 0, (height + step) / 2], [width, depth, height - step], label)])
    return box([0, 0, height / 2], [width, depth, height], label)


# ---- camera ----------------------------------------------------------------------

def bust_framing(rng, conf, head, span: float) -> tuple[np.ndarray, float] | None:
    """With probability ``conf.bust_fraction`` (drawn from ``rng``, a stream of its own so
    the other views stay those of a run without busts): the aim point near ``head`` (m) and
    the half-height (m) to frame for a bust photo of a statue ``span`` m tall; else None."""
    if head is None or not conf.bust_fraction or rng.random() >= conf.bust_fraction:
        return None
    return np.asarray(head) + rng.normal(0, 0.02 * span, 3), span * rng.uniform(0.12, 0.22)


def photo_views(rng, conf, top: float, bottom: float, prefix: str, max_dist: float, bust_rng=None,
                head=None) -> list[View]:
    """Randomised museum photos: 24-85 mm equivalent focal length (log-uniform), portrait
    (35 %) or landscape, in-plane rotation, close-ups, bust photos of ``head``
    (:func:`bust_framing`); the camera stays within ``max_dist`` (m, horizontally) of the
    statue, so inside its room or street."""

    views, span = [], top - bottom
    for i in range(conf.views):
        portrait = rng.random() < 0.35
        W, H = (conf.height, conf.width) if portrait else (conf.width, conf.height)
        f_eq = float(np.exp(rng.uniform(np.log(24), np.log(85))))
        f = f_eq / 43.27 * np.hypot(W, H)  # 35-mm equivalent: the 43.27 mm diagonal
        vfov = 2 * np.arctan(H / 2 / f)
        az, el = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(-5, 35))
        close = rng.random() < 0.3
        target = np.array([0, 0, bottom + span * (rng.uniform(0.35, 0.85) if close else 0.55)]) \
            + rng.normal(0, 0.03 * span, 3)
        need = (0.35 if close else 0.6) * span
        target, need = bust_framing(bust_rng, conf, head, span) or (target, need)
        r = need / np.tan(vfov / 2) * rng.uniform(0.9, 1.4)
        r = min(r, max_dist / max(np.cos(el), 1e-3))
        center = target + r * _unit(az, el)
        R, t = look_at(center, target)
        u = rng.random()
        roll = float(rng.choice([-90.0, 90.0])) if u < 0.12 else float(rng.uniform(-30, 30)) if u < 0.3 \
            else float(rng.normal(0, 3))
        c, s = np.cos(np.radians(roll)), np.sin(np.radians(roll))
        Rr = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        views.append(View(f"{prefix}_{i:02d}.jpg", intrinsics(f, f, W / 2, H / 2), Rr @ R, Rr @ t, W, H))
    return views


def random_post(rng, width: int) -> dict:
    """Per-view camera effects (recorded in gt/scene.json)."""
    p = {"exposure_ev": float(rng.uniform(-0.8, 0.8)),
         "white_balance": (np.exp(rng.normal(0, 0.08, 3)) * [1, 1, 1]).round(4).tolist(),
         "jpeg_quality": int(rng.integers(35, 96))}
    if rng.random() < 0.35:
        p["defocus_px"] = float(rng.uniform(0.6, 2.5) * width / 640)
        p["defocus_background_only"] = bool(rng.random() < 0.5)
    if rng.random() < 0.15:
        p["motion_px"] = float(rng.uniform(1.5, max(2.0, 0.02 * width)))
        p["motion_angle_deg"] = float(rng.uniform(0, 180))
    if rng.random() < 0.8:
        p["noise_read"] = float(rng.uniform(0.5, 5.0))   # 8-bit levels
        p["noise_shot"] = float(rng.uniform(0.0, 0.6))   # x sqrt(level)
    p["noise_seed"] = int(rng.integers(2**31))
    return p


def apply_camera(color: np.ndarray, depth: np.ndarray, labels: np.ndarray, post: dict | None) -> np.ndarray:
    """Linear radiance (H, W, 3) -> uint8 RGB image through exposure, white balance, gamma
    2.2, defocus, motion blur and sensor noise (``post`` from random_post; None: gamma only)."""
    if post is None:
        return (np.clip(color, 0, 1) ** (1 / 2.2) * 255 + 0.5).astype(np.uint8)
    gain = 2.0 ** post["exposure_ev"] * np.asarray(post["white_balance"])
    img = np.clip(color * gain, 0, 1) ** (1 / 2.2) * 255
    if "defocus_px" in post:
        blurred = cv2.GaussianBlur(img, (0, 0), post["defocus_px"])
        if post["defocus_background_only"]:
            # focus on the statue: sharp up to 1.3x its median depth, fully blurred at 2x
            st = labels != 255
            focus = float(np.median(depth[st])) if st.any() else float(np.median(depth[np.isfinite(depth)]))
            d = np.where(np.isfinite(depth), depth, 1e9)
            w = np.clip((d / focus - 1.3) / 0.7, 0, 1)[..., None]
            img = img * (1 - w) + blurred * w
        else:
            img = blurred
    if "motion_px" in post:
        img = motion_blur(np.clip(img, 0, 255).astype(np.float32), post["motion_px"], post["motion_angle_deg"])
    if "noise_read" in post:
        rng = np.random.default_rng(post["noise_seed"])
        sigma = np.sqrt(post["noise_read"] ** 2 + post["noise_shot"] ** 2 * np.clip(img, 0, 255))
        img = img + rng.normal(size=img.shape) * sigma
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


# ---- occluders -------------------------------------------------------------------

def random_occluders(rng, view: View, clear_radius: float, top: float) -> Occluders | None:
    """0-2 posts, rope barriers or visitors standing on the ground between the camera and
    the statue (None when none is drawn or none fits). ``clear_radius``: the statue and plinth's
    horizontal radius (m), kept free."""
    if rng.random() >= 0.4:
        return None
    c = view.center
    d = -c[:2] / max(np.linalg.norm(c[:2]), 1e-9)  # horizontal direction camera -> statue
    D = float(np.linalg.norm(c[:2]))
    perp = np.array([-d[1], d[0]])
    meshes, albedos, kinds = [], [], []
    for _ in range(int(rng.integers(1, 3))):
        s = rng.uniform(0.25, 0.75)
        spot = c[:2] + d * s * D + perp * rng.uniform(-0.6, 0.6) * max(clear_radius, 0.4)
        if np.linalg.norm(spot - c[:2]) < 0.7 or np.linalg.norm(spot) < clear_radius + 0.35:
            continue  # too near the camera (it would fill the frame) or inside the plinth
        kind = str(rng.choice(["post", "barrier", "visitor"], p=[0.3, 0.3, 0.4]))
        if kind == "post":
            m = capsule(np.r_[spot, 0.0], np.r_[spot, rng.uniform(0.9, max(1.0, min(2.8, top * 1.2)))],
                        float(rng.uniform(0.04, 0.15)), res=16)
            col = rng.uniform(0.05, 0.6) * np.array([1.0, 0.95, 0.85])
        elif kind == "barrier":
            half = rng.uniform(0.6, 1.3)
            a, b = spot - perp * half, spot + perp * half
            hgt = rng.uniform(0.85, 1.0)
            m = Mesh.concat([capsule(np.r_[a, 0.0], np.r_[a, hgt], 0.03, res=12),
                             capsule(np.r_[b, 0.0], np.r_[b, hgt], 0.03, res=12),
                             ellipsoid(np.r_[a, 0.01], [0.16, 0.16, 0.02], res=12),
                             ellipsoid(np.r_[b, 0.01], [0.16, 0.16, 0.02], res=12),
                             capsule(np.r_[a, hgt - 0.05], np.r_[b, hgt - 0.05], 0.022, res=12)])
            col = np.array([0.45, 0.05, 0.06]) if rng.random() < 0.6 else np.array([0.5, 0.4, 0.15])
        else:
            hgt = rng.uniform(1.5, 1.95)
            r = rng.uniform(0.17, 0.25)
            m = Mesh.concat([capsule(np.r_[spot, r], np.r_[spot, hgt - 0.3], r, r * 0.9, res=16),
                             ellipsoid(np.r_[spot, hgt - 0.11], [0.09, 0.1, 0.12], res=16)])
            col = rng.uniform(0.03, 0.7, 3)
        meshes.append(m)
        albedos.append(np.tile(col, (len(m.triangles), 1)))
        kinds.append(kind)
    if not meshes:
        return None
    return Occluders(Mesh.concat(meshes), np.concatenate(albedos), kinds)
