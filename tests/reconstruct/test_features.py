"""Learned features: a synthetic pair's relative pose comes back through the COLMAP
database and pycolmap's verification; the union of features registers at least as many
views as either method alone; bad feature options are one-line errors."""
from __future__ import annotations

import shutil

import numpy as np
import pycolmap
import pytest
from click.testing import CliRunner

from heritage3d.core.colmap_io import read_views
from heritage3d.core.errors import InputError
from heritage3d.reconstruct.config import ReconstructConfig
from heritage3d.reconstruct.sfm import features
from heritage3d.reconstruct.images import FULL_FRAME_DIAGONAL_MM, PhotoInfo
from heritage3d.reconstruct.sfm.database import learned as _learned
from heritage3d.reconstruct.sfm.database import sift as _sift
from heritage3d.reconstruct.sfm.mapper import _import, list_images, run_sfm

SMALL = {"xfeat": {"max_keypoints": 1024}, "aliked": {"max_keypoints": 1024}, "disk": {"max_keypoints": 1024}}


def _pair_folder(sfm_scene, tmp_path, names):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for n in names:
        shutil.copy(sfm_scene / "images" / n, imgs / n)
    return imgs


def _rotation_error_deg(R, R_gt) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R.T @ R_gt) - 1) / 2, -1, 1))))


def test_sift_pairs_are_verified_for_photos_that_share_a_camera(sfm_scene, tmp_path):
    """matching.verify runs COLMAP's verification on a scratch copy with a camera per photo
    (much faster) and writes the geometries back: the shared-camera database keeps its one
    camera, gets every overlapping pair verified with the GT relative rotation (within
    1 deg), and no scratch file stays."""
    names = ["view_000.jpg", "view_001.jpg", "view_002.jpg"]
    gt = read_views(sfm_scene / "gt" / "sparse")
    imgs = _pair_folder(sfm_scene, tmp_path, names)
    f35 = gt[names[0]].K[0, 0] * FULL_FRAME_DIAGONAL_MM / np.hypot(560, 420)  # the GT focal as the EXIF prior
    infos = {n: PhotoInfo((560, 420), focal35_mm=f35) for n in names}
    db = tmp_path / "d.db"
    conf = ReconstructConfig.from_dict({"max_num_features": 2048})
    _import(conf, db, imgs, infos, "exif")
    _sift(conf, db, imgs, names)
    d = pycolmap.Database.open(db)
    assert d.num_cameras() == 1
    ids = {i.name: i.image_id for i in d.read_all_images()}
    for a, b in [(names[0], names[1]), (names[1], names[2])]:
        g = d.read_two_view_geometry(ids[a], ids[b])
        assert len(g.inlier_matches) >= 100
        assert _rotation_error_deg(g.cam2_from_cam1.rotation.matrix(), gt[b].R @ gt[a].R.T) < 1.0
    d.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.db", "imgs"]


@pytest.mark.parametrize("method", ["xfeat", "aliked", pytest.param("disk", marks=pytest.mark.slow)])
def test_learned_pair_recovers_relative_pose(method, sfm_scene, tmp_path):
    """Two views 15 deg apart (560x420): the two-view geometry pycolmap verifies from the
    learned matches has the ground-truth relative rotation within 1.5 deg (xfeat 0.2-0.4 and
    aliked 0.2-0.5 deg on an Intel Xeon, xfeat 1.19 deg on an AMD EPYC: the CPU's float
    kernels move xfeat's keypoints) and its translation direction within 5 deg. A
    half-pixel keypoint offset or swapped x/y would break it."""
    a, b = "view_000.jpg", "view_001.jpg"
    gt = read_views(sfm_scene / "gt" / "sparse")
    imgs = _pair_folder(sfm_scene, tmp_path, [a, b])
    w, h = 560, 420
    f35 = gt[a].K[0, 0] * FULL_FRAME_DIAGONAL_MM / np.hypot(w, h)  # the GT focal as the EXIF prior
    infos = {n: PhotoInfo((w, h), focal35_mm=f35) for n in (a, b)}
    db = tmp_path / "d.db"
    conf = ReconstructConfig.from_dict({"feature_conf": SMALL})
    _import(conf, db, imgs, infos, "exif")
    rec = _learned(conf, method, db, imgs, [a, b])
    assert rec["pairs"]["pairs"] == 1
    d = pycolmap.Database.open(db)
    ids = {i.name: i.image_id for i in d.read_all_images()}
    g = d.read_two_view_geometry(ids[a], ids[b])
    d.close()
    assert len(g.inlier_matches) >= 100
    R_gt = gt[b].R @ gt[a].R.T
    t_gt = gt[b].t - R_gt @ gt[a].t
    err = _rotation_error_deg(g.cam2_from_cam1.rotation.matrix(), R_gt)
    assert err < 1.5, f"{method}: relative rotation off by {err:.2f} deg"
    t = g.cam2_from_cam1.translation
    ang = np.degrees(np.arccos(np.clip(t @ t_gt / np.linalg.norm(t) / np.linalg.norm(t_gt), -1, 1)))
    assert ang < 5.0, f"{method}: translation direction off by {ang:.1f} deg"


@pytest.mark.slow
def test_union_registers_at_least_the_better_method(sfm_scene, tmp_path):
    """Seven views of the session scene, every other one (30 deg apart): SIFT, XFeat and
    their union each map, and ``--features union`` keeps no fewer views than the better
    of the two (the union's own model can hold fewer: the stage keeps the best attempt,
    verified.choose)."""
    names = [f"view_{i:03d}.jpg" for i in range(0, 14, 2)]
    imgs = _pair_folder(sfm_scene, tmp_path, names)
    names, infos = list_images(imgs)
    conf = ReconstructConfig.from_dict({"features": "union", "learned_features": "xfeat", "feature_conf": SMALL,
            "retry": False, "min_registered": 2})
    rec = run_sfm(conf, imgs, names, infos, tmp_path / "out")
    got = {a["settings"]: a["registered"] for a in rec["attempts"]}
    assert set(got) == {"sift", "xfeat", "union"}
    assert rec["registered"] >= max(got["sift"], got["xfeat"]), (rec["registered"], got)
    assert got[rec["chosen"]] == max(got.values())


def test_feature_options_are_checked():
    with pytest.raises(InputError, match="features: no preset for 'superpoint'"):
        features.options("superpoint")
    with pytest.raises(InputError, match="no shipped weights"):
        features.options("aliked", {"model": "aliked-n64"})
    with pytest.raises(InputError, match="unknown option"):
        features.options("xfeat", {"max_kp": 10})
    with pytest.raises(InputError, match="features xfeat: max_keypoints: expected an integer"):
        features.options("xfeat", {"max_keypoints": "many"})
    assert features.options("xfeat", {"max_keypoints": "512"})["max_keypoints"] == 512


def test_unknown_features_is_a_one_line_cli_error(tmp_path):
    from heritage3d.cli import main
    (tmp_path / "imgs").mkdir()
    res = CliRunner().invoke(main, ["-q", "reconstruct", str(tmp_path / "imgs"), "-w", str(tmp_path / "ws"),
                                    "--features", "orb"])
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and "features: expected one of sift, " in lines[0]
    assert not (tmp_path / "ws").exists()
