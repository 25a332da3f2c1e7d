"""Plane-sweep depth and the consistency filter on an analytic scene: a textured sphere
in front of a tilted textured plane, seen by five cameras on an arc."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from heritage3d.core.geometry import camera_center, intrinsics, look_at
from heritage3d.core.workspace import Workspace
from heritage3d.reconstruct.config import ReconstructConfig
from heritage3d.reconstruct.dense.filter import DepthView, consistency, filter_view
from heritage3d.reconstruct.dense.mvs import Frame, estimate_depth

W, H = 192, 144
SPHERE_C, SPHERE_R = np.array([0.0, 0.0, 0.0]), 0.6
PLANE_N, PLANE_D = np.array([0.25, 0.0, -1.0]) / np.linalg.norm([0.25, 0.0, -1.0]), -1.2  # n.X = d


def _texture(X: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(7)
    dirs = rng.normal(size=(16, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    freq = rng.uniform(15, 70, 16)[:, None] * dirs
    phase = rng.uniform(0, 2 * np.pi, 16)
    return 0.5 + 0.5 * np.sin(X @ freq.T + phase).mean(-1) * 1.6


def _render(K, R, t, scale: int = 2):
    """Image (H, W) in [0, 1], z-depth (H, W) and sphere mask of the analytic scene
    (rendered at ``scale`` x and area-averaged, against aliasing)."""
    Ks = np.diag([scale, scale, 1.0]) @ K
    u, v = np.meshgrid(np.arange(W * scale) + 0.5, np.arange(H * scale) + 0.5)
    rays_c = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(Ks).T  # z = 1
    dirs = rays_c @ R  # world directions (not unit), camera z = 1 per unit
    C = camera_center(R, t)
    oc = C - SPHERE_C
    a = (dirs ** 2).sum(-1)
    b = 2 * (dirs @ oc)
    c = oc @ oc - SPHERE_R ** 2
    disc = b ** 2 - 4 * a * c
    s_sphere = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
    s_plane = (PLANE_D - PLANE_N @ C) / (dirs @ PLANE_N)
    s_plane = np.where(s_plane > 0, s_plane, np.inf)
    s = np.minimum(s_sphere, s_plane)
    X = C + dirs * s[..., None]
    img = _texture(X)
    depth = s  # camera z, since the ray has z = 1 in the camera frame
    sphere = s_sphere < s_plane
    small = lambda a: cv2.resize(a.astype(np.float32), (W, H), interpolation=cv2.INTER_AREA)
    d_small = depth.reshape(H, scale, W, scale).min(axis=(1, 3))
    return np.clip(small(img), 0, 1), d_small.astype(np.float32), small(sphere) > 0.999


@pytest.fixture(scope="module")
def arc():
    K = intrinsics(180.0, 180.0, W / 2, H / 2)
    views = []
    for az in np.radians([-24, -12, 0, 12, 24]):
        center = np.array([3.0 * np.sin(az), 0.3, -3.0 * np.cos(az)])
        R, t = look_at(center, SPHERE_C, up=(0.0, -1.0, 0.0))
        img, depth, sphere = _render(K, R, t)
        views.append((Frame(img, K, R, t), depth, sphere))
    return views


CONF = ReconstructConfig.from_dict({"coarse_size": 100})


def test_sweep_depth_of_sphere_and_plane(arc):
    ref, gt, sphere = arc[2]
    depth, score = estimate_depth(ref, [v[0] for i, v in enumerate(arc) if i != 2], 1.5, 6.0, CONF)
    assert depth.shape == (H, W) and depth.dtype == np.float32
    rel = np.abs(depth - gt) / gt
    inner = cv2.erode(sphere.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    assert np.median(rel[inner]) < 0.005
    assert (rel[inner] < 0.01).mean() > 0.9
    plane = cv2.erode((~sphere).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    plane[:, :8] = plane[:, -8:] = False
    assert np.median(rel[plane & (depth > 0)]) < 0.005


def test_consistency_counts_agreeing_views(arc):
    """With exact depth maps every neighbour that sees a pixel confirms it; a depth
    pushed off by 5 % is confirmed by none."""
    views = [DepthView(d.copy(), f.K, f.R, f.t) for f, d, _ in arc]
    ref = views[2]
    ref.depth[60:80, 80:110] *= 1.05
    count, mean = consistency(ref, [v for i, v in enumerate(views) if i != 2], max_reproj_px=1.0, max_rel_depth=0.01)
    sphere = arc[2][2]
    inner = cv2.erode(sphere.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    good = inner.copy()
    good[58:82, 78:112] = False
    assert np.median(count[good]) == 4
    assert (count[60:80, 80:110] == 0).all()
    np.testing.assert_allclose(mean[good & (count > 0)], arc[2][1][good & (count > 0)], rtol=5e-3)


def test_filtered_depth_is_accurate(arc):
    raw = []
    for i, (f, _, _) in enumerate(arc):
        d, _ = estimate_depth(f, [v[0] for j, v in enumerate(arc) if j != i], 1.5, 6.0, CONF)
        raw.append(DepthView(d, f.K, f.R, f.t))
    depth, normals, count = filter_view(raw[2], [v for i, v in enumerate(raw) if i != 2], CONF)
    gt, sphere = arc[2][1], arc[2][2]
    kept = depth > 0
    assert kept[sphere].mean() > 0.8
    rel = np.abs(depth - gt) / gt
    assert np.median(rel[kept]) < 0.003 and (rel[kept] < 0.01).mean() > 0.97
    assert (count[kept] >= 2).all() and (count[~kept] == 0).all()
    # sphere normals point back at the camera, roughly radial
    f = arc[2][0]
    v, u = np.nonzero(kept & sphere)
    P = np.stack([u + 0.5, v + 0.5, np.ones_like(u, float)], -1) @ np.linalg.inv(f.K).T * depth[v, u, None]
    radial = P - (f.R @ SPHERE_C + f.t)
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    cosang = (normals[v, u] * radial).sum(-1)
    assert np.median(cosang) > 0.95


def test_torch_path_matches_numpy_path(arc):
    """The torch code path (used on CUDA) gives the same depths as the numpy/OpenCV one."""
    import torch

    ref = arc[2][0]
    srcs = [v[0] for i, v in enumerate(arc) if i != 2]
    fresh = lambda f: Frame(f.image, f.K, f.R, f.t)  # no shared level cache between paths
    d_np, _ = estimate_depth(fresh(ref), [fresh(s) for s in srcs], 1.5, 6.0, CONF)
    d_t, _ = estimate_depth(fresh(ref), [fresh(s) for s in srcs], 1.5, 6.0, CONF,
                            device="cuda" if torch.cuda.is_available() else "cpu", torch_ops=True)
    both = (d_np > 0) & (d_t > 0)
    assert both.mean() > 0.95
    rel = np.abs(d_np - d_t)[both] / d_np[both]
    assert np.median(rel) < 1e-3 and (rel < 0.01).mean() > 0.97


@pytest.mark.parametrize("n", range(1, 11))
def test_sorting_network_sorts_every_binary_input(n):
    """0-1 principle: a comparator network that sorts all 2^n binary inputs sorts all inputs."""
    import itertools

    from heritage3d.reconstruct.dense.sweep import sorting_network

    for bits in itertools.product([0, 1], repeat=n):
        a = list(bits)
        for i, j in sorting_network(n):
            a[i], a[j] = min(a[i], a[j]), max(a[i], a[j])
        assert a == sorted(a), bits


def test_top_k_sum_matches_a_full_sort():
    from heritage3d.reconstruct.dense.sweep import top_k_sum

    rng = np.random.default_rng(3)
    for n in range(1, 12):
        for k in range(1, n + 1):
            xs = [rng.normal(size=(4, 5)).astype(np.float32) for _ in range(n)]
            want = np.sort(np.stack(xs), 0)[n - k:].sum(0)
            np.testing.assert_allclose(top_k_sum(xs, k, np.minimum, np.maximum), want, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("refine", [False, True])
def test_strips_give_the_whole_image_sweep(arc, refine):
    """The row strips (with their halo rows) and the thread pool change nothing: the
    strip sweep of many strips equals one strip over the whole image."""
    from heritage3d.reconstruct.dense.mvs import _source_maps, _sweep_cpu
    from heritage3d.reconstruct.dense.sweep import sweep_strip

    ref, srcs = arc[2][0], [v[0] for i, v in enumerate(arc) if i != 2]
    if refine:  # per-pixel hypotheses around a depth map (the finer levels)
        hyps = np.linspace(-0.02, 0.02, 5).astype(np.float32)
        inv0 = (1.0 / np.clip(arc[2][1], 1.5, 6.0)).astype(np.float32)
    else:  # fronto-parallel planes (the coarse level)
        hyps, inv0 = np.linspace(1 / 6.0, 1 / 1.5, 24).astype(np.float32), None
    ref_img, maps = _source_maps(ref, srcs, W, H, 5)
    whole = sweep_strip(ref_img, maps, (0, H), 5, hyps, inv0, 3)
    strips = _sweep_cpu(ref, srcs, W, H, 5, hyps, inv0, 3, threads=7)  # 7 strips of about 20 rows
    assert (strips[0] == whole[0]).mean() > 0.999
    np.testing.assert_allclose(strips[2], whole[2], atol=1e-4)


def test_flying_pixels_against_a_brute_force_median():
    from heritage3d.reconstruct.dense.filter import remove_flying

    rng = np.random.default_rng(5)
    depth = (2.0 + 0.08 * rng.random((30, 40))).astype(np.float32)  # spread > max_rel: the median matters
    depth[rng.random(depth.shape) < 0.3] = 0  # holes
    depth[10, 10], depth[20, 5] = 2.5, 1.0  # two flying pixels
    got = remove_flying(depth, 0.02)
    pad = np.pad(np.where(depth > 0, depth, np.nan), 1, constant_values=np.nan)
    for r, c in zip(*np.nonzero(depth > 0)):
        win = pad[r:r + 3, c:c + 3]
        vals = np.sort(win[np.isfinite(win)])
        med = vals[(len(vals) - 1) // 2]
        assert got[r, c] == (depth[r, c] if abs(depth[r, c] - med) <= 0.02 * med else 0), (r, c)
    assert got[10, 10] == 0 and got[20, 5] == 0 and (got[depth == 0] == 0).all()


def test_worker_processes_write_the_same_depth_maps_as_one_process(small_ws, tmp_path):
    """run_dense with 2 threads sweeps runs of views in 2 spawned worker processes; the
    depth maps are bit for bit those of one process."""
    from dataclasses import replace

    from heritage3d.core.colmap_io import read_array
    from heritage3d.reconstruct.dense.mvs import _can_start_workers, run_dense
    from heritage3d.reconstruct.plan import dense_plan

    from .conftest import FAST

    conf = ReconstructConfig.from_dict(FAST)
    plan = dict(sorted(dense_plan(conf, Workspace(small_ws)).items())[:5])
    assert _can_start_workers()  # pytest's main module has its guard
    maps = {}
    for threads in (1, 2):
        ws = Workspace(tmp_path / f"threads{threads}")
        ws.dense.mkdir(parents=True)
        for sub in ("images", "sparse"):
            (ws.dense / sub).symlink_to(Workspace(small_ws).dense / sub)
        assert run_dense(replace(conf, num_threads=threads), ws, plan, "cpu") == 5
        maps[threads] = {p.name: read_array(p) for p in (ws.stereo / "depth_maps").glob("*.bin")}
    assert len(maps[1]) == 5 and maps[1].keys() == maps[2].keys()
    for name, depth in maps[1].items():
        np.testing.assert_array_equal(depth, maps[2][name])
        assert (depth > 0).mean() > 0.2


@pytest.mark.parametrize("source,ok", [("run()\n", False), ("if __name__ == '__main__':\n    run()\n", True)])
def test_workers_only_where_the_main_script_will_not_run_again(tmp_path, monkeypatch, source, ok):
    import sys
    import types

    from heritage3d.reconstruct.dense.mvs import _can_start_workers

    script = tmp_path / "script.py"
    script.write_text(source)
    main = types.ModuleType("__main__")
    main.__file__, main.__spec__ = str(script), None
    monkeypatch.setitem(sys.modules, "__main__", main)
    assert _can_start_workers() is ok
