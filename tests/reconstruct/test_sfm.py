"""SfM recovers the ground-truth poses of a small synthetic scene; bad input is refused cleanly."""
from __future__ import annotations

import logging
import shutil

import cv2
import numpy as np
import pycolmap
import pytest
from numpy.testing import assert_allclose

from heritage3d.core.colmap_io import read_views
from heritage3d.core.errors import InputError
from heritage3d.core.geometry import relative_rotation_errors
from heritage3d.core.io import read_json
from heritage3d.core.workspace import Workspace
from heritage3d.reconstruct import main


def test_sfm_recovers_gt_poses(small_ws, sfm_scene):
    gt = read_views(sfm_scene / "gt" / "sparse")
    rec = pycolmap.Reconstruction(str(Workspace(small_ws).sfm))
    est = {i.name: i.cam_from_world().rotation.matrix() for i in rec.images.values() if i.has_pose}
    assert len(gt) == 24 and len(est) >= 22
    err = relative_rotation_errors(est, {n: v.R for n, v in gt.items()})
    assert np.median(err) < 0.3, f"median relative rotation error {np.median(err):.3f} deg"
    # camera centres agree with GT after a similarity
    names = sorted(est)
    ours = read_views(Workspace(small_ws).sfm)
    gt_centres = np.array([gt[n].center for n in names])
    M = pycolmap.estimate_sim3d(np.array([ours[n].center for n in names]), gt_centres).matrix()
    moved = np.array([M[:, :3] @ ours[n].center + M[:, 3] for n in names])
    resid = np.linalg.norm(moved - gt_centres, axis=1)
    dist = np.linalg.norm(gt_centres, axis=1).mean()
    # measured over 17 runs (the mapper is not deterministic with two threads): median 0.07-0.20 %
    # of the camera distance; the worst view, usually view_015 (weakly constrained with 1024
    # features), 0.2-2.0 %
    assert np.median(resid) < 0.005 * dist
    assert resid.max() < 0.04 * dist


def test_report_written(small_ws):
    rep = read_json(Workspace(small_ws).sfm_report)
    t = rep["totals"]
    assert t["registered"] >= 22 and t["images"] == 24 and len(t["unregistered"]) == 24 - t["registered"]
    assert 0 < t["mean_reprojection_error_px"] < 1.0
    v = rep["views"][sorted(rep["views"])[0]]
    assert v["observations"] > 50 and v["mean_track_length"] >= 2 and 0 < v["depth_coverage"] <= 1
    assert (Workspace(small_ws).report / "sfm_views.png").stat().st_size > 1000
    assert (Workspace(small_ws).report / "depth_coverage.png").exists()
    # auto: the learned method and the union run only when SIFT registers < 90 % of the
    # views, and the model kept is the attempt that registered the most (the relaxed,
    # checked registration of the last views may then add views to it)
    attempts = rep["sfm"]["attempts"]
    assert attempts[0]["settings"] == "sift"
    if attempts[0]["registered"] >= 0.9 * 24:
        assert len(attempts) == 1
    best = max(attempts, key=lambda a: a["registered"])
    assert rep["sfm"]["chosen"] == best["settings"] and best["registered"] <= t["registered"]
    assert set(rep["unregistered"]) == set(t["unregistered"])


def test_empty_folder(tmp_path):
    (tmp_path / "imgs").mkdir()
    with pytest.raises(InputError, match="no image files"):
        main({}, tmp_path / "imgs", tmp_path / "ws")
    assert not (tmp_path / "ws").exists()


def test_too_few_images(small_scene, tmp_path):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for n in ("view_000.jpg", "view_001.jpg"):
        shutil.copy(small_scene / "images" / n, imgs / n)
    with pytest.raises(InputError, match="2 readable image"):
        main({}, imgs, tmp_path / "ws")
    assert not (tmp_path / "ws").exists()


def test_non_overlapping_photos(tmp_path):
    """Unrelated noise images: too few register -> error naming the count, no workspace."""
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    rng = np.random.default_rng(0)
    for i in range(4):
        small = rng.integers(0, 255, (24, 32), np.uint8)
        cv2.imwrite(str(imgs / f"n{i}.png"), cv2.resize(small, (320, 240), interpolation=cv2.INTER_CUBIC))
    with pytest.raises(InputError, match=r"only \d+ of 4 views registered"):
        main({"max_num_features": 1024}, imgs, tmp_path / "ws")
    assert not (tmp_path / "ws").exists()


def test_corrupt_and_mixed_sizes_are_reported(small_scene, tmp_path, caplog):
    """A corrupt file is skipped with a warning naming it; mixed sizes get one camera per
    size, with a warning (checked on the listing and camera choice)."""
    from heritage3d.reconstruct.config import ReconstructConfig
    from heritage3d.reconstruct.sfm.mapper import _camera_mode, list_images

    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for n in ("view_000.jpg", "view_001.jpg", "view_002.jpg"):
        shutil.copy(small_scene / "images" / n, imgs / n)
    big = cv2.resize(cv2.imread(str(imgs / "view_002.jpg")), (400, 300))  # 320x240 -> 400x300
    cv2.imwrite(str(imgs / "view_002.jpg"), big)
    (imgs / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg")
    with caplog.at_level(logging.WARNING, logger="heritage3d"):
        names, infos = list_images(imgs)
        mode = _camera_mode(ReconstructConfig(), {n: i.size for n, i in infos.items()})
    assert names == ["view_000.jpg", "view_001.jpg", "view_002.jpg"]
    assert "broken.jpg" in caplog.text
    assert infos["view_002.jpg"].size == (400, 300) and infos["view_000.jpg"].size == (320, 240)
    assert mode == "exif" and "mixed image sizes" in caplog.text


def _rotations(rec: pycolmap.Reconstruction) -> dict:
    return {i.name: i.cam_from_world().rotation.matrix() for i in rec.images.values() if i.has_pose}


def _rotation_error(rec: pycolmap.Reconstruction, ref: dict) -> float:
    """Median relative rotation error (deg) of ``rec`` against rotations ``ref``."""
    return float(np.median(relative_rotation_errors(_rotations(rec), ref)))


def test_refinement_drops_gross_observations_and_keeps_a_centred_principal_point(small_ws, sfm_scene):
    """10 % of the observations moved by (+-2, +-2) px, inside COLMAP's 4 px filter and
    adjusted in: the trim rounds drop them and the poses come back towards the clean
    model and the GT. Averaged over three perturbations, since a single one of this
    850-point model moves the poses by about as much as the run-to-run noise of SfM.
    The session model was refined with "auto": its centred principal point stayed put."""
    from heritage3d.reconstruct.config import ReconstructConfig
    from heritage3d.reconstruct.sfm.refine import refine

    gt = {n: v.R for n, v in read_views(sfm_scene / "gt" / "sparse").items()}
    clean = pycolmap.Reconstruction(str(Workspace(small_ws).sfm))
    clean_R = _rotations(clean)
    cam = next(iter(clean.cameras.values()))
    assert (cam.principal_point_x, cam.principal_point_y) == (cam.width / 2, cam.height / 2)
    ba = pycolmap.BundleAdjustmentOptions()
    ba.print_summary = False
    figures = []
    for seed in range(3):
        rec = pycolmap.Reconstruction(clean)
        rng = np.random.default_rng(seed)
        moved = []
        for iid, img in rec.images.items():
            obs = [k for k, p in enumerate(img.points2D) if p.has_point3D()]
            for k in rng.choice(obs, size=len(obs) // 10, replace=False):
                rec.image(iid).points2D[k].xy = img.points2D[k].xy + 2.0 * rng.choice([-1, 1], 2)
                moved.append((iid, k))
        pycolmap.bundle_adjustment(rec, ba)
        before = (_rotation_error(rec, clean_R), _rotation_error(rec, gt))
        out, rounds = refine(rec, ReconstructConfig())
        assert sum(r["dropped_observations"] for r in rounds) > 0.8 * len(moved)
        kept = sum(out.images[i].points2D[k].has_point3D() for i, k in moved)
        assert kept < 0.15 * len(moved), f"{kept} of {len(moved)} moved observations kept"
        figures.append(before + (_rotation_error(out, clean_R), _rotation_error(out, gt)))
    # (deviation from the clean model, error vs GT) before and after, in deg. Over 10
    # SfM runs here the means went 0.18-0.24 -> 0.04-0.07 and 0.19-0.26 -> 0.10-0.13.
    dev_before, gt_before, dev_after, gt_after = np.mean(figures, axis=0)
    assert dev_after < 0.6 * dev_before, figures
    assert gt_after < gt_before - 0.02 and gt_after < _rotation_error(clean, gt) + 0.1, figures


def test_auto_frees_an_off_centre_principal_point(small_ws):
    """Observations re-made from the session model with the principal point 12 px / -8 px
    off centre (plus 0.1 px noise), adjusted with it centred: "auto" frees it, keeps it
    and lands within 3 px of the truth, against 14.4 px when centred (measured: 1.2 px at
    most over 3 SfM runs before the verification change; after it 0.2-1.7 px over 4 runs
    and 2.02 px in one CI run, as the session model varies between runs)."""
    from heritage3d.reconstruct.config import ReconstructConfig
    from heritage3d.reconstruct.sfm.refine import ba_options, refine

    rec = pycolmap.Reconstruction(str(Workspace(small_ws).sfm))
    cam = next(iter(rec.cameras.values()))
    f, cx, cy, k = cam.params
    cam.params = [f, cx + 12, cy - 8, k]
    rng = np.random.default_rng(0)
    for iid, img in rec.images.items():
        for i, p in enumerate(img.points2D):
            if p.has_point3D():
                rec.image(iid).points2D[i].xy = img.project_point(rec.points3D[p.point3D_id].xyz) + rng.normal(0, 0.1, 2)
    cam = next(iter(rec.cameras.values()))
    cam.params = [cam.params[0], cx, cy, cam.params[3]]
    pycolmap.bundle_adjustment(rec, ba_options(free_pp=False))
    centred_error = rec.compute_mean_reprojection_error()
    out, rounds = refine(rec, ReconstructConfig())
    assert any(r["free_principal_point"] for r in rounds)
    cam = next(iter(out.cameras.values()))
    assert_allclose([cam.principal_point_x - cx, cam.principal_point_y - cy], [12, -8], atol=3.0)
    assert out.compute_mean_reprojection_error() < 0.9 * centred_error


def test_refinement_off(small_ws):
    from heritage3d.reconstruct.config import ReconstructConfig
    from heritage3d.reconstruct.sfm.refine import refine

    rec = pycolmap.Reconstruction(str(Workspace(small_ws).sfm))
    out, rounds = refine(rec, ReconstructConfig.from_dict({"refine_max_reproj_error": 0}))
    assert out is rec and rounds == []


def test_why_a_photo_stayed_out_names_its_best_pair_with_a_registered_photo(tmp_path):
    """report/sfm.json's reasons, from the verified pairs of a small database: a photo
    whose best pair is with another unregistered photo still names its best pair with a
    registered one (the wide-baseline set's view_002: 427 inliers with view_001, out
    too, and 222 with view_003, registered)."""
    from heritage3d.reconstruct.sfm.lastviews.register import why_out

    db_path = tmp_path / "d.db"
    db = pycolmap.Database.open(db_path)
    cam = db.write_camera(pycolmap.Camera.create_from_model_name(1, "SIMPLE_RADIAL", 500.0, 640, 480))
    ids = {n: db.write_image(pycolmap.Image(name=n, camera_id=cam)) for n in "abcdef"}
    for (x, y), k in {("a", "b"): 300, ("c", "d"): 427, ("c", "a"): 222, ("d", "e"): 50}.items():
        g = pycolmap.TwoViewGeometry()
        g.config = pycolmap.TwoViewGeometryConfiguration.UNCALIBRATED
        g.inlier_matches = np.stack([np.arange(k), np.arange(k)], 1).astype(np.uint32)
        db.write_two_view_geometry(ids[x], ids[y], g)
    db.close()
    why = why_out(db_path, {"a", "b"}, ["c", "d", "e", "f"], {"e": "relaxed pose rejected: test"})
    assert why["c"]["why"].endswith("(best: a, 222 inliers)")
    assert [p["image"] for p in why["c"]["best_pairs"]] == ["d", "a"]
    assert [p["registered"] for p in why["c"]["best_pairs"]] == [False, True]
    assert "separate group" in why["d"]["why"]
    assert why["e"]["why"] == "relaxed pose rejected: test"
    assert why["f"]["why"] == "no verified pair with any other photo"
