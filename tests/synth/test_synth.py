from __future__ import annotations

import json

import cv2
import numpy as np
import pycolmap
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from heritage3d.core.coco import decode_mask
from heritage3d.core.colmap_io import View, read_views
from heritage3d.core.errors import InputError
from heritage3d.core.geometry import depth_to_points, intrinsics, look_at, project
from heritage3d.core.io import read_ply
from heritage3d.core.labels import BACKGROUND, load_schema
from heritage3d.synth import SynthConfig, gt_depth_path, gt_labels_path, main
from heritage3d.synth.render import Lighting, Scene
from heritage3d.synth.statue import box, room


def _gt(scene_dir):
    views = read_views(scene_dir / "gt" / "sparse")
    depth = {n: np.load(gt_depth_path(scene_dir / "gt", n)) for n in views}
    labels = {n: cv2.imread(str(gt_labels_path(scene_dir / "gt", n)), cv2.IMREAD_UNCHANGED) for n in views}
    return views, depth, labels


def _bilinear_inverse_depth(depth: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Depth at sub-pixel uv (N, 2), interpolating 1/z (exact on planes); nan off-grid and
    where the 2x2 neighbourhood straddles a depth edge (its four 1/z are not coplanar)."""
    x, y = uv[:, 0] - 0.5, uv[:, 1] - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    H, W = depth.shape
    ok = (x0 >= 0) & (y0 >= 0) & (x0 + 1 < W) & (y0 + 1 < H)
    out = np.full(len(uv), np.nan)
    x0, y0, fx, fy = x0[ok], y0[ok], (x - np.floor(x))[ok], (y - np.floor(y))[ok]
    inv = 1.0 / depth.astype(np.float64)
    a, b, c, d = inv[y0, x0], inv[y0, x0 + 1], inv[y0 + 1, x0], inv[y0 + 1, x0 + 1]
    val = a * (1 - fx) * (1 - fy) + b * fx * (1 - fy) + c * (1 - fx) * fy + d * fx * fy
    val[np.abs(a + d - b - c) > 1e-3 * a] = np.nan
    out[ok] = 1.0 / val
    return out


def test_layout_and_model(small_scene):
    views, depth, labels = _gt(small_scene)
    assert len(views) == 12
    rec = pycolmap.Reconstruction(str(small_scene / "gt" / "sparse"))
    assert rec.num_reg_images() == 12
    for name, v in views.items():
        assert (small_scene / "images" / name).exists()
        assert depth[name].dtype == np.float32 and depth[name].shape == (240, 320)
        assert labels[name].dtype == np.uint8
        statue = labels[name] != BACKGROUND
        assert statue.sum() > 500, "the statue should fill a good part of every view"
        assert np.isfinite(depth[name]).all(), "the room encloses the scene, every ray hits"


def test_ground_truth_is_exact_across_views(small_scene):
    """Back-project view i's depth, reproject into view j: depths agree within 0.1 % and
    labels agree on >= 99 % of the pixels seen in both."""
    views, depth, labels = _gt(small_scene)
    names = sorted(views)
    pairs = [(names[i], names[(i + k) % len(names)]) for i in range(len(names)) for k in (1,)]
    agree_z, agree_label, total = 0, 0, 0
    for a, b in pairs:
        va, vb = views[a], views[b]
        X = depth_to_points(depth[a], va.K, va.R, va.t).reshape(-1, 3)
        lab_a = labels[a].reshape(-1)
        uv, z = project(X, vb.K, vb.R, vb.t)
        zb = _bilinear_inverse_depth(depth[b], uv)
        seen = np.isfinite(zb) & (z > 0) & (np.abs(zb - z) < 0.05 * z)  # not occluded in b
        assert seen.mean() > 0.1  # neighbours are 45-90 degrees apart
        ij = np.floor(uv[seen][:, ::-1]).astype(int)
        total += seen.sum()
        agree_z += (np.abs(zb[seen] - z[seen]) <= 1e-3 * z[seen]).sum()
        agree_label += (labels[b][ij[:, 0], ij[:, 1]] == lab_a[seen]).sum()
    assert agree_z / total >= 0.99, agree_z / total
    assert agree_label / total >= 0.99, agree_label / total


def test_depth_of_a_known_plane_is_exact():
    """A wall 3 m in front of the camera: every pixel's z-depth is 3, label is the part id."""
    wall = box([0, 0, 4.0 + 0.05], [20, 20, 0.1], label=2)  # front face 3 m above the camera
    room_mesh, kind = room(np.random.default_rng(0))
    room_mesh.vertices = room_mesh.vertices * 10  # far away
    scene = Scene(wall, "stone", room_mesh, kind, Lighting(np.array([0, 0, -1.0]), np.array([0, 0, -1.0]),
                                                           0.7, 0.2, 0.2), 1, np.full((3, 3), 0.5))
    K = intrinsics(100, 100, 32, 24)
    R, t = look_at([0, 0, 1.0], [0, 0, 2.0], up=(0, -1, 0))
    image, depth, lab = scene.render(View("x", K, R, t, 64, 48))
    assert_allclose(depth, 3.0, rtol=1e-6)
    assert (lab == 2).all()
    assert image.std() > 5, "texture must show"


def test_coco_masks_decode_to_label_maps(small_scene):
    schema = load_schema()
    coco = json.loads((small_scene / "gt" / "annotations.json").read_text())
    views, _, labels = _gt(small_scene)
    assert {c["name"] for c in coco["categories"]} == set(schema.part_names) | {"statue"}
    by_image = {im["id"]: im for im in coco["images"]}
    seen = {}
    for ann in coco["annotations"]:
        im = by_image[ann["image_id"]]
        m = decode_mask(ann["segmentation"], im["height"], im["width"])
        lab = labels[im["file_name"]]
        want = schema.statue_mask(lab) if ann["category_id"] == schema.statue.id else lab == ann["category_id"]
        assert_array_equal(m, want)
        assert ann["area"] == want.sum()
        seen[(im["file_name"], ann["category_id"])] = True
    # the plinth is labelled on its own, outside the statue instance
    assert any((lab == schema["plinth"].id).any() for lab in labels.values())
    for name, lab in labels.items():  # every visible part has its instance
        for pid in np.unique(lab):
            if pid not in (BACKGROUND, 0):
                assert (name, int(pid)) in seen


def test_surface_points_lie_on_the_labelled_surface(small_scene):
    pts = read_ply(small_scene / "gt" / "points.ply")
    assert {"x", "y", "z", "red", "green", "blue", "scalar_label"} <= set(pts)
    X = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(float)
    assert len(X) > 1000
    views, depth, labels = _gt(small_scene)
    v = views[sorted(views)[0]]
    uv, z = project(X, v.K, v.R, v.t)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < v.width) & (uv[:, 1] >= 0) & (uv[:, 1] < v.height)
    ij = np.floor(uv[inside][:, ::-1]).astype(int)
    on_surface = np.abs(depth[v.name][ij[:, 0], ij[:, 1]] - z[inside]) < 0.01 * z[inside]
    assert on_surface.mean() > 0.3  # the rest is seen from other views only
    same = labels[v.name][ij[on_surface, 0], ij[on_surface, 1]] == pts["scalar_label"][inside][on_surface]
    assert same.mean() > 0.95


def test_deterministic_for_a_seed(tmp_path):
    conf = SynthConfig(views=2, width=64, height=48, seed=5, surface_points=2000)
    a, b = main(conf, tmp_path / "a"), main(conf, tmp_path / "b")
    for f in ("images/view_000.jpg", "gt/depth/view_001.npy", "gt/labels/view_001.png", "gt/points.ply"):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f


def test_photos_mode_split_and_distinct_statues(tmp_path):
    out = main(SynthConfig(mode="photos", statues=5, views=2, width=96, height=72, seed=1), tmp_path / "p")
    train = json.loads((out / "train.json").read_text())
    val = json.loads((out / "val.json").read_text())
    assert len(train["images"]) == 8 and len(val["images"]) == 2
    assert not {i["file_name"] for i in train["images"]} & {i["file_name"] for i in val["images"]}
    val_ids = {i["id"] for i in val["images"]}
    assert all(a["image_id"] in val_ids for a in val["annotations"])
    for im in train["images"] + val["images"]:
        assert (out / "images" / im["file_name"]).exists()
    statues = [s["statue"] for s in json.loads((out / "gt" / "scene.json").read_text())["scenes"]]
    other = main(SynthConfig(mode="photos", statues=5, views=1, width=32, height=24, seed=2), tmp_path / "q")
    statues += [s["statue"] for s in json.loads((other / "gt" / "scene.json").read_text())["scenes"]]
    keys = {json.dumps(s, sort_keys=True) for s in statues}
    assert len(keys) == len(statues), "different seeds and indices must give different statues"


@pytest.mark.parametrize("kwargs, msg", [({"views": 1}, "synth: views must be at least 2"),
                                         ({"width": 0, "height": 0}, "synth: size must be between"),
                                         ({"mode": "nope"}, "synth: mode: expected one of scene, photos, video")])
def test_bad_arguments_write_nothing(tmp_path, kwargs, msg):
    with pytest.raises(InputError, match=msg):
        main(SynthConfig(**kwargs), tmp_path / "out")
    assert not any(tmp_path.iterdir())


def test_non_empty_out_needs_overwrite(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    conf = SynthConfig(views=2, width=32, height=24, surface_points=500)
    with pytest.raises(InputError, match="exists and no record says how it was made"):
        main(conf, out)
    assert [p.name for p in tmp_path.iterdir()] == ["out"] and (out / "keep.txt").exists()
    main(conf, out, overwrite=True)
    assert not (out / "keep.txt").exists() and (out / "gt" / "sparse").is_dir()


def test_reruns_skip_refuse_or_redo(tmp_path):
    """gt/scene.json is the rerun record: the same render again does nothing, another
    option is refused naming it, overwrite renders again."""
    from heritage3d.core.errors import ChangedOptions

    conf = SynthConfig(views=2, width=32, height=24, surface_points=500)
    out = main(conf, tmp_path / "out")
    record = json.loads((out / "gt" / "scene.json").read_text())
    assert record["stage"] == "synth" and record["config"]["views"] == 2 and record["inputs"]["statues"]
    stamp = (out / "gt" / "scene.json").stat().st_mtime_ns
    assert main(conf, out) == out and (out / "gt" / "scene.json").stat().st_mtime_ns == stamp
    with pytest.raises(ChangedOptions, match=r"^synth: .*out was made with other options or inputs \(seed \(0 -> 1\)\)"):
        main(SynthConfig(views=2, width=32, height=24, surface_points=500, seed=1), out)
    main(SynthConfig(views=2, width=32, height=24, surface_points=500, seed=1), out, overwrite=True)
    assert json.loads((out / "gt" / "scene.json").read_text())["config"]["seed"] == 1
