"""Dense stereo only where the statue is: a textured sphere (the statue) on five cameras'
arc, with a textured wall far behind it, beyond the cameras."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from heritage3d.core.colmap_io import View
from heritage3d.core.geometry import camera_center, intrinsics, look_at
from heritage3d.reconstruct.config import ReconstructConfig
from heritage3d.reconstruct.dense.mvs import Frame, estimate_view
from heritage3d.reconstruct.dense.region import find_region, view_bounds

W, H = 192, 144
SPHERE_R = 0.6
WALL_Z = 9.0  # the wall z = WALL_Z, 9 units behind the sphere; the cameras stand 3 in front


def _texture(X: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(3)
    dirs = rng.normal(size=(16, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    freq = rng.uniform(15, 70, 16)[:, None] * dirs
    return np.clip(0.5 + 0.8 * np.sin(X @ freq.T + rng.uniform(0, 6, 16)).mean(-1), 0, 1)


def _render(K, R, t, scale: int = 2):
    """Image (H, W), z-depth (H, W) and sphere mask, area-averaged from ``scale`` x."""
    Ks = np.diag([scale, scale, 1.0]) @ K
    u, v = np.meshgrid(np.arange(W * scale) + 0.5, np.arange(H * scale) + 0.5)
    dirs = (np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(Ks).T) @ R  # camera z = 1
    C = camera_center(R, t)
    a, b, c = (dirs ** 2).sum(-1), 2 * (dirs @ C), C @ C - SPHERE_R ** 2
    disc = b ** 2 - 4 * a * c
    s_sphere = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
    s_wall = np.where(dirs[..., 2] > 0, (WALL_Z - C[2]) / dirs[..., 2], np.inf)
    s = np.minimum(s_sphere, s_wall)
    img = _texture(C + dirs * s[..., None])
    small = lambda x: cv2.resize(x.astype(np.float32), (W, H), interpolation=cv2.INTER_AREA)
    return small(img), s.reshape(H, scale, W, scale).min(axis=(1, 3)).astype(np.float32), \
        small(s_sphere < s_wall) > 0.999


@pytest.fixture(scope="module")
def scene():
    """Five views on an arc 3 units from the sphere, and sparse points: 400 on the
    sphere's front, 400 on the wall (what SfM of such photos triangulates)."""
    K = intrinsics(150.0, 150.0, W / 2, H / 2)
    views, frames = [], []
    for i, az in enumerate(np.radians([-24, -12, 0, 12, 24])):
        C = np.array([3.0 * np.sin(az), 0.3, -3.0 * np.cos(az)])
        R, t = look_at(C, np.zeros(3), up=(0.0, -1.0, 0.0))
        img, depth, mask = _render(K, R, t)
        frames.append((Frame(img, K, R, t), depth, mask))
        views.append(View(f"v{i}.png", K, R, t, W, H))
    rng = np.random.default_rng(0)
    d = rng.normal(size=(400, 3))
    d[:, 2] = -np.abs(d[:, 2])  # the side facing the cameras
    sphere = SPHERE_R * d / np.linalg.norm(d, axis=1, keepdims=True)
    wall = np.column_stack([rng.uniform(-5, 5, 400), rng.uniform(-3, 3, 400), np.full(400, WALL_Z)])
    return views, frames, np.concatenate([sphere, wall])


def _mask(windows) -> np.ndarray:
    m = np.zeros((H, W), bool)
    for x0, y0, x1, y1 in windows:
        m[y0:y1, x0:x1] = True
    return m


def test_region_bounds_the_sphere_and_leaves_out_the_wall(scene):
    views, frames, xyz = scene
    region = find_region(xyz, views, ReconstructConfig().region_share)
    assert region is not None and region["points"] == 400  # the sphere's, none of the wall's
    assert np.linalg.norm(region["centre"]) < 0.05  # the cameras look at the sphere's centre
    assert SPHERE_R <= region["radius"] < 1.6 * SPHERE_R  # the front half seen: slices centred off the axis
    for v, (_, gt, sphere) in zip(views, frames):
        windows, near, far = view_bounds(region, v, 0.5, 20.0)
        rows = sorted((y0, y1) for _, y0, _, y1 in windows)
        assert all(a[1] <= b[0] for a, b in zip(rows, rows[1:]))  # disjoint in rows
        inside = _mask(windows)
        assert inside[sphere].all()  # all of the sphere ...
        assert inside.mean() < 0.6  # ... not the whole frame
        assert near <= gt[sphere].min() and gt[sphere].max() <= far  # the sphere's depths ...
        assert far < 0.6 * gt[gt > WALL_Z].min()  # ... and none of the wall's


def test_bounded_sweep_keeps_the_statue_and_skips_the_background(scene):
    views, frames, xyz = scene
    region = find_region(xyz, views, ReconstructConfig().region_share)
    conf = ReconstructConfig.from_dict({"coarse_size": 100})
    ref, gt, sphere = frames[2]
    srcs = [f[0] for i, f in enumerate(frames) if i != 2]
    windows, near, far = view_bounds(region, views[2], 1.0, 1.1 * gt.max())
    assert len(windows) > 1  # the seams between windows are inside the sphere
    full = estimate_view(ref, srcs, {"near": 1.0, "far": 1.1 * gt.max()}, conf)
    bounded = estimate_view(ref, srcs, {"near": near, "far": far, "windows": windows}, conf)
    outside = ~_mask(windows)
    assert (bounded[outside] == 0).all() and outside.mean() > 0.4  # the background is not swept
    assert (full[outside] > 0).mean() > 0.9  # ... where the full sweep found depths
    inner = cv2.erode(sphere.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    for d in (full, bounded):
        rel = np.abs(d[inner] - gt[inner]) / gt[inner]
        assert (rel < 0.01).mean() > 0.9 and np.median(rel) < 0.005
    both = inner & (full > 0) & (bounded > 0)
    assert both.sum() > 0.95 * inner.sum()
    assert np.median(np.abs(bounded[both] - full[both]) / full[both]) < 0.003  # the statue unchanged
