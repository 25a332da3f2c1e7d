"""Solid (3D) procedural textures: the colour is a function of the surface point,
so every view of a point sees the same albedo, as on a real carved stone.

Octaves finer than about two pixels are faded out per point (band-limited
fractal noise), so renders do not alias into texture that differs per view.
"""
from __future__ import annotations

import numpy as np

_LATTICE = 64  # periodic value-noise lattice; octaves are rotated so the period never shows
_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])


class SolidNoise:
    def __init__(self, seed: int):
        rng = np.random.default_rng(seed)
        self.table = rng.random(_LATTICE ** 3).astype(np.float32)
        q, _ = np.linalg.qr(rng.normal(size=(8, 3, 3)))
        self.rots = q  # one random rotation per octave
        self.offsets = rng.uniform(0, _LATTICE, size=(8, 3))

    def value(self, p: np.ndarray) -> np.ndarray:
        """Smooth value noise in [0, 1] at points p (N, 3) in lattice units."""
        i = np.floor(p).astype(np.int64)
        f = (p - i).astype(np.float32)
        f = f * f * (3 - 2 * f)
        out = np.zeros(len(p), np.float32)
        m = _LATTICE - 1
        # per axis: the two lattice coordinates (already scaled to their place in the index)
        # and the two weights, computed once for the eight corners
        L = _LATTICE
        ax = [(((i[:, 0] + c) & m) * (L * L) for c in (0, 1)), (((i[:, 1] + c) & m) * L for c in (0, 1)),
              ((i[:, 2] + c) & m for c in (0, 1))]
        ax = [list(a) for a in ax]
        wt = [(1 - f[:, k], f[:, k]) for k in range(3)]
        for c in _CORNERS:
            w = wt[0][c[0]] * wt[1][c[1]] * wt[2][c[2]]
            out += w * self.table[ax[0][c[0]] + ax[1][c[1]] + ax[2][c[2]]]
        return out

    def fbm(self, p: np.ndarray, base_scale: float, octaves: int, footprint: np.ndarray | None = None,
            gain: float = 0.55) -> np.ndarray:
        """Fractal noise, roughly zero-mean, at points p (N, 3) in metres. ``base_scale`` is the
        coarsest wavelength in metres; ``footprint`` (N,) the pixel size in metres at each point."""
        total = np.zeros(len(p), np.float32)
        amp, wavelength = 1.0, base_scale
        for o in range(octaves):
            if footprint is None:
                total += amp * (self.value((p @ self.rots[o].T) / wavelength + self.offsets[o]) - 0.5)
            else:  # fade octaves whose wavelength is under ~3 pixels
                w = amp * np.clip(wavelength / (3.0 * footprint) - 1.0, 0.0, 1.0)
                on = np.flatnonzero(w > 0)
                if not len(on):
                    break  # finer octaves are faded out everywhere too
                # only where the octave shows (far surfaces skip the fine octaves): same sums
                q = (p[on] @ self.rots[o].T) / wavelength + self.offsets[o]
                total[on] += w[on] * (self.value(q) - 0.5)
            amp *= gain
            wavelength /= 2.0
        return total


def _mix(a, b, t):
    return a + (b - a) * t[:, None]


# Materials of the domain randomisation (photos mode); the first four are the plain look.
DR_MATERIALS = ("white_marble", "limestone", "dark_bronze", "green_bronze", "terracotta", "plaster")
# specular strength and Blinn-Phong exponent: polished marble and bronze shine, stone does not
SPECULAR = {"white_marble": (0.12, 40.0), "dark_bronze": (0.45, 28.0), "green_bronze": (0.12, 12.0),
            "bronze": (0.0, 1.0), "marble": (0.0, 1.0), "stone": (0.0, 1.0), "terracotta": (0.0, 1.0),
            "limestone": (0.0, 1.0), "plaster": (0.02, 8.0)}


def specular(material: str) -> tuple[float, float]:
    """(strength, exponent) of a material's highlight; (0, 1) for matte ones."""
    return SPECULAR.get(material, (0.0, 1.0))


def statue_albedo(material: str, noise: SolidNoise, p: np.ndarray, footprint=None) -> np.ndarray:
    """(N, 3) float albedo in [0, 1] of a statue material at points p (N, 3) in metres."""
    n = noise.fbm(p, 0.25, 8, footprint)            # 25 cm down to 2 mm
    fine = noise.fbm(p * 1.7 + 11.0, 0.02, 4, footprint)
    if material == "white_marble":  # near-white Carrara: faint grey veins, little grain
        veins = np.abs(np.sin(9.0 * (p[:, 0] - 0.4 * p[:, 1] + 0.7 * p[:, 2]) + 7.0 * n))
        v = 0.88 + 0.10 * n + 0.35 * fine - 0.22 * (1 - veins) ** 14
        return np.clip(np.stack([v * 0.99, v, v * 1.01], 1), 0, 1)
    if material == "limestone":  # weathered: dark rain stains, lichen spots, pitted grain
        stain = np.clip(0.2 + 1.6 * noise.fbm(p * [1, 1, 0.35] + 3.0, 0.4, 4, footprint), 0, 1)
        lichen = np.clip((noise.fbm(p + 17.0, 0.08, 3, footprint) - 0.2) * 5.0, 0, 0.6)[:, None]
        grain = noise.fbm(p * 2.3 - 5.0, 0.008, 3, footprint)
        base = np.array([0.74, 0.70, 0.60]) * (0.9 + 0.5 * n + 0.6 * fine + 0.8 * grain)[:, None]
        base = base * (1 - 0.35 * stain)[:, None]
        return np.clip(base * (1 - lichen) + np.array([0.42, 0.45, 0.33]) * lichen, 0, 1)
    if material == "dark_bronze":  # brown-black statuary bronze, slightly mottled
        return np.clip(np.array([0.17, 0.11, 0.07]) * (0.85 + 0.9 * n + 1.0 * fine)[:, None], 0, 1)
    if material == "green_bronze":  # verdigris over dark metal, streaked downwards by rain
        streak = noise.fbm(p * [1.0, 1.0, 0.12] + 9.0, 0.08, 4, footprint)
        patina = np.clip(0.65 + 2.2 * streak + 1.2 * n, 0, 1)
        base = _mix(np.array([0.16, 0.11, 0.07]), np.array([0.30, 0.52, 0.44]), patina)
        return np.clip(base * (0.85 + 0.8 * fine)[:, None], 0, 1)
    if material == "plaster":  # cast plaster: off-white, almost untextured
        v = 0.86 + 0.05 * n + 0.12 * fine
        return np.clip(np.stack([v, v * 0.985, v * 0.95], 1), 0, 1)
    if material == "marble":
        veins = np.abs(np.sin(12.0 * (p[:, 0] + 0.6 * p[:, 2]) + 9.0 * n))
        v = 0.8 + 0.3 * n + 0.9 * fine - 0.4 * (1 - veins) ** 8
        col = np.stack([v, v * 0.98, v * 0.94], 1)
    elif material == "bronze":
        patina = np.clip(0.5 + 2.2 * noise.fbm(p + 5.0, 0.15, 4, footprint), 0, 1)
        base = _mix(np.array([0.42, 0.28, 0.15]), np.array([0.28, 0.48, 0.40]), patina)
        col = base * (0.8 + 1.2 * n + 1.6 * fine)[:, None]
    elif material == "terracotta":
        col = np.array([0.72, 0.40, 0.26]) * (0.78 + 1.2 * n + 1.6 * fine)[:, None]
    else:  # stone: grey sandstone with dark and light grains
        grain = noise.fbm(p * 3.1 - 7.0, 0.01, 3, footprint)
        col = np.array([0.56, 0.54, 0.50]) * (0.72 + 1.2 * n + 1.4 * fine + 1.6 * grain)[:, None]
    return np.clip(col, 0, 1)


FLOOR, WALL, CEILING, FACADE_X, FACADE_Y, GROUND = 0, 1, 2, 3, 4, 5  # environment surface kinds


def room_albedo(kind: np.ndarray, noise: SolidNoise, p: np.ndarray, palette: np.ndarray,
                footprint=None) -> np.ndarray:
    """(N, 3) albedo of environment surfaces at points p (N, 3): a tiled floor (kind 0),
    plastered walls (1), ceiling (2), street facades facing x (3) or y (4) with windows, and
    paved ground (5). ``palette`` (3, 3): two floor colours and the wall colour."""
    n = noise.fbm(p, 1.0, 8, footprint)
    out = np.empty((len(p), 3))
    floor = kind == FLOOR
    tile = (np.floor(p[floor, 0] / 0.6) + np.floor(p[floor, 1] / 0.6)) % 2
    out[floor] = _mix(palette[0], palette[1], tile) * (0.8 + 0.8 * n[floor])[:, None]
    wall = (kind == WALL) | (kind == CEILING)
    out[wall] = palette[2] * (0.75 + 0.9 * n[wall])[:, None]
    for k, axis in ((FACADE_X, 1), (FACADE_Y, 0)):  # the horizontal coordinate along the facade
        f = kind == k
        if f.any():
            u, z = p[f, axis] / 2.6, p[f, 2] / 3.2   # window bays 2.6 m wide, storeys 3.2 m
            window = (np.abs(u - np.floor(u) - 0.5) < 0.22) & (np.abs(z - np.floor(z) - 0.55) < 0.25) & (p[f, 2] > 1)
            glass = np.array([0.10, 0.12, 0.15]) * (1.0 + 1.5 * n[f])[:, None]
            out[f] = np.where(window[:, None], glass, palette[2] * (0.8 + 0.8 * n[f])[:, None])
    g = kind == GROUND
    if g.any():  # setts: 12 x 12 cm stones with dark joints
        q = p[g, :2] / 0.12
        joint = (np.abs(q - np.round(q)).min(1) < 0.08).astype(float)
        if footprint is not None:  # joints (2 cm) under ~2 pixels would alias: fade them out
            joint *= np.clip(1.0 - footprint[g] / 0.01, 0, 1)
        stone = palette[0] * (0.75 + 1.2 * n[g] + 0.8 * noise.fbm(np.floor(np.c_[q, q[:, :1]]) * 0.37, 1.0, 1))[:, None]
        out[g] = stone * (1 - 0.55 * joint)[:, None]
    return np.clip(out, 0, 1)
