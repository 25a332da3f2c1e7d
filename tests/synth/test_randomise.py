"""Domain randomisation: each factor changes the photos, none breaks the exact GT."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest
from numpy.testing import assert_array_equal

from heritage3d.core.coco import decode_mask
from heritage3d.core.colmap_io import read_views
from heritage3d.core.errors import InputError
from heritage3d.core.geometry import camera_rays
from heritage3d.core.labels import BACKGROUND, load_schema
from heritage3d.synth import SynthConfig, gt_depth_path, gt_labels_path, main, make_scene
from heritage3d.synth.randomise import FACTORS, active, apply_camera
from heritage3d.synth.render import to_srgb
from heritage3d.synth.texture import DR_MATERIALS, SolidNoise, statue_albedo

SCHEMA = load_schema()
REPO = Path(__file__).resolve().parents[2]
OFF = {f"dr_{f}": False for f in FACTORS}
SEED, STATUES, VIEWS = 11, 2, 3


def _photos(tmp_path, name, backgrounds=(), **on):
    conf = SynthConfig(mode="photos", statues=STATUES, views=VIEWS, width=96, height=72, seed=SEED,
                       backgrounds=tuple(str(b) for b in backgrounds), **{**OFF, **on})
    return main(conf, tmp_path / name), conf


@pytest.fixture(scope="module")
def backdrop_dir(tmp_path_factory):
    """Three made-up 'photos': coloured stripes and noise, none of them a statue."""
    d = tmp_path_factory.mktemp("bg")
    rng = np.random.default_rng(0)
    for i in range(3):
        img = np.zeros((120, 160, 3), np.uint8)
        img[:, :, i] = (np.arange(160) * 7 % 256).astype(np.uint8)[None]
        img = cv2.add(img, rng.integers(0, 60, img.shape, dtype=np.uint8))
        cv2.imwrite(str(d / f"bg{i}.jpg"), img)
    return d


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    return _photos(tmp_path_factory.mktemp("dr"), "off")[0]


def _check_exact(out, conf, scan=None):
    """GT against an independent ray cast of the statue alone (rebuilt from the same streams):
    a pixel labelled statue has the statue's first-hit depth (1e-5 relative) and triangle label;
    a pixel labelled background where the statue lies behind has something nearer in front.
    COCO decodes to the label maps. Returns the count of statue pixels hidden by an occluder.
    ``scan``: the scanned statue of every statue index (photos with scanned_fraction 1)."""
    views = read_views(out / "gt" / "sparse")
    coco = json.loads((out / "gt" / "annotations.json").read_text())
    by_name = {im["file_name"]: im for im in coco["images"]}
    hidden = 0
    for s in range(conf.statues):
        scene, _ = make_scene(np.random.default_rng([conf.seed, s]), SCHEMA, scan, active(conf), (conf.seed, s))
        rc = o3d.t.geometry.RaycastingScene()
        rc.add_triangles(o3d.core.Tensor(scene.statue.vertices.astype(np.float32)),
                         o3d.core.Tensor(scene.statue.triangles.astype(np.uint32)))
        for name in [n for n in views if n.startswith(f"statue{s:04d}")]:
            v = views[name]
            depth = np.load(gt_depth_path(out / "gt", name)).reshape(-1)
            labels = cv2.imread(str(gt_labels_path(out / "gt", name)), cv2.IMREAD_UNCHANGED)
            image = cv2.imread(str(out / "images" / name))
            assert image.shape[:2] == labels.shape == (v.height, v.width) == \
                (by_name[name]["height"], by_name[name]["width"])
            dirs = camera_rays(v.K, v.width, v.height).reshape(-1, 3) @ v.R
            rays = np.concatenate([np.broadcast_to(v.center, dirs.shape), dirs], 1).astype(np.float32)
            hit = rc.cast_rays(o3d.core.Tensor(rays))
            t, prim = hit["t_hit"].numpy(), hit["primitive_ids"].numpy()
            lab = labels.reshape(-1)
            st = lab != BACKGROUND
            assert np.isfinite(t[st]).all()
            assert np.allclose(depth[st], t[st], rtol=1e-5)
            assert_array_equal(lab[st], scene.statue.labels[prim[st]])
            behind = ~st & np.isfinite(t)  # the statue is on this ray but not what the pixel shows
            assert (depth[behind] < t[behind] * (1 - 1e-6)).all()
            hidden += int((behind & (depth < 0.97 * t)).sum())
            for ann in [a for a in coco["annotations"] if a["image_id"] == by_name[name]["id"]]:
                want = SCHEMA.statue_mask(labels) if ann["category_id"] == SCHEMA.statue.id \
                    else labels == ann["category_id"]
                assert_array_equal(decode_mask(ann["segmentation"], v.height, v.width), want)
    return hidden


def _images(out):
    return {p.name: cv2.imread(str(p)).astype(float) for p in sorted((out / "images").glob("*.jpg"))}


@pytest.mark.parametrize("factor", FACTORS)
def test_each_factor_changes_the_image_not_the_exactness(tmp_path, baseline, backdrop_dir, factor):
    out, conf = _photos(tmp_path, factor, [backdrop_dir] if factor == "backgrounds" else (), **{f"dr_{factor}": True})
    hidden = _check_exact(out, conf)
    base, new = _images(baseline), _images(out)
    # share of pixels changed by more than 16 levels (JPEG noise stays far below); a portrait
    # view of a landscape one counts as changed
    changed = [(np.abs(new[n] - base[n]).max(-1) > 16).mean() if new[n].shape == base[n].shape else 1.0
               for n in base]
    assert max(changed) > 0.02, (factor, changed)
    scenes = json.loads((out / "gt" / "scene.json").read_text())["scenes"]
    views = [v for s in scenes for v in s["views"]]
    if factor == "occluders":
        assert any(v["occluders"] for v in views) and hidden > 20, "occluders must hide some statue"
    if factor == "backgrounds":
        assert any("backdrop" in v for v in views), "a photo backdrop must show"
    if factor == "camera":
        assert len({v["camera"]["jpeg_quality"] for v in views}) > 1


def test_exactness_with_every_factor_on(tmp_path, backdrop_dir):
    out, conf = _photos(tmp_path, "all", [backdrop_dir], **{f"dr_{f}": True for f in FACTORS})
    _check_exact(out, conf)


def test_switching_a_factor_off_keeps_the_rest(tmp_path):
    """Ablations compare like with like: without the lighting factor, the statue, cameras,
    materials and occluders are those of the full randomisation."""
    on = {f"dr_{f}": True for f in FACTORS}
    full, _ = _photos(tmp_path, "full", **on)
    nolight, _ = _photos(tmp_path, "nolight", **{**on, "dr_lighting": False})
    a, b = read_views(full / "gt" / "sparse"), read_views(nolight / "gt" / "sparse")
    for n in a:
        assert np.allclose(a[n].K, b[n].K) and np.allclose(a[n].R, b[n].R) and np.allclose(a[n].t, b[n].t)
    sa, sb = (json.loads((o / "gt" / "scene.json").read_text())["scenes"] for o in (full, nolight))
    for x, y in zip(sa, sb):
        assert x["statue"] == y["statue"] and x["randomisation"]["materials"] == y["randomisation"]["materials"]
        assert [v.get("occluders") for v in x["views"]] == [v.get("occluders") for v in y["views"]]
        assert "lighting" in x["randomisation"] and "lighting" not in y["randomisation"]


def test_defaults_on_in_photos_mode_only():
    assert all(active(SynthConfig(mode="photos")).values())
    assert not any(active(SynthConfig(mode="scene")).values())
    assert active(SynthConfig(mode="photos", dr_camera=False)) == {**{f: True for f in FACTORS}, "camera": False}


def test_backgrounds_errors(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match=r"empty: no background photos"):
        main(SynthConfig(mode="photos", backgrounds=(str(tmp_path / "empty"),)), tmp_path / "o")
    with pytest.raises(InputError, match="backgrounds needs background randomisation"):
        main(SynthConfig(mode="photos", dr_backgrounds=False, backgrounds=(str(tmp_path),)), tmp_path / "o")
    assert not (tmp_path / "o").exists()


def test_materials_look_like_their_names():
    p = np.random.default_rng(0).uniform(-0.5, 0.5, (4000, 3))
    noise = SolidNoise(3)
    mean = {m: statue_albedo(m, noise, p).mean(0) for m in DR_MATERIALS}
    for m, c in mean.items():
        assert (c >= 0).all() and (c <= 1).all()
    assert mean["white_marble"].min() > 0.75 and mean["plaster"].min() > 0.7
    assert mean["dark_bronze"].max() < 0.25
    assert mean["green_bronze"][1] > mean["green_bronze"][0]  # verdigris is green
    assert mean["terracotta"][0] > mean["terracotta"][2] + 0.2  # red-brown


def test_camera_effects():
    rng = np.random.default_rng(0)
    color = rng.uniform(0.05, 0.4, (40, 50, 3))
    depth, labels = np.full((40, 50), 2.0, np.float32), np.zeros((40, 50), np.uint8)
    assert_array_equal(apply_camera(color, depth, labels, None), to_srgb(color))
    plain = {"exposure_ev": 1.0, "white_balance": [1, 1, 1], "jpeg_quality": 90, "noise_seed": 0}
    brighter = apply_camera(color, depth, labels, plain).astype(float)
    # +1 EV doubles linear light: (2x)^(1/2.2) = 1.37x in 8-bit levels (0.5 level rounding)
    assert np.allclose(brighter, np.clip(to_srgb(color).astype(float) * 2 ** (1 / 2.2), 0, 255), atol=1.6)
    noisy = apply_camera(color, depth, labels, {**plain, "noise_read": 4.0, "noise_shot": 0.0}).astype(float)
    assert 3.0 < (noisy - brighter).std() < 5.0  # read noise of 4 levels


def test_scanned_statues_with_every_factor_keep_exact_gt(tmp_path):
    """A committed scan (BustManWreath) under every factor: GT exact as for procedural statues."""
    from heritage3d.synth.meshes import load_meshes

    meshes = str(REPO / "training" / "meshes")
    conf = SynthConfig(mode="photos", statues=2, views=2, width=96, height=72, seed=3, meshes=(meshes,),
                       only_meshes=("BustManWreath",), scanned_fraction=1.0,
                       **{f"dr_{f}": True for f in FACTORS})
    out = main(conf, tmp_path / "scan")
    scan = load_meshes([meshes], SCHEMA, only=("BustManWreath",))[0]
    scenes = json.loads((out / "gt" / "scene.json").read_text())["scenes"]
    assert [s["scanned"]["mesh"] for s in scenes] == ["BustManWreath"] * 2
    _check_exact(out, conf, scan)


def test_cli_preview_and_one_line_errors(tmp_path):
    from click.testing import CliRunner

    from heritage3d.cli import main as cli

    r = CliRunner().invoke(cli, ["synth-preview", str(REPO / "annotations" / "meshes" / "Maria.yaml"),
                                 "--mesh", str(REPO / "training" / "meshes"), "-o", str(tmp_path / "m.png"),
                                 "--size", "96"])
    assert r.exit_code == 0, r.output
    assert cv2.imread(str(tmp_path / "m.png")).shape == (96 + 60, 4 * 96, 3)
    (tmp_path / "fbx").mkdir()
    (tmp_path / "fbx" / "x.fbx").write_bytes(b"Kaydara")
    r = subprocess.run([sys.executable, "-m", "heritage3d", "synth", str(tmp_path / "o"), "--mode", "photos",
                        "--meshes", str(tmp_path / "fbx")], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [f"error: {tmp_path / 'fbx'}: no readable meshes with region files "
                                             "(.ply/.obj/.stl/.off; found .fbx files)"]
    assert not (tmp_path / "o").exists()


def test_val_fraction_zero_holds_out_nothing(tmp_path):
    out = main(SynthConfig(mode="photos", statues=2, views=1, width=32, height=24, val_fraction=0.0,
                           **OFF), tmp_path / "p")
    assert len(json.loads((out / "val.json").read_text())["images"]) == 0
    assert len(json.loads((out / "train.json").read_text())["images"]) == 2
