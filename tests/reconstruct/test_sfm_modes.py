"""The other SfM modes on the 24-view scene: sequential matching (ordered captures) and
pycolmap's global mapper recover the ground-truth poses; auto/union refuse a model that
disagrees with SIFT's."""
from __future__ import annotations

import sqlite3

import numpy as np
import pycolmap
import pytest

from heritage3d.core.colmap_io import read_views
from heritage3d.core.geometry import relative_rotation_errors
from heritage3d.core.workspace import Workspace
from heritage3d.reconstruct.config import ReconstructConfig
from heritage3d.reconstruct.sfm.mapper import list_images, run_sfm
from heritage3d.testing.sfm import mapped_models

from .conftest import FAST


def _sfm(sfm_scene, tmp_path, models=None, **options):
    conf = ReconstructConfig.from_dict({**FAST, "retry": False, **options})
    names, infos = list_images(sfm_scene / "images")
    with mapped_models({} if models is None else models):
        run_sfm(conf, sfm_scene / "images", names, infos, tmp_path / "sfm")
    rec = pycolmap.Reconstruction(str(tmp_path / "sfm" / "sparse"))
    est = {i.name: i.cam_from_world().rotation.matrix() for i in rec.images.values() if i.has_pose}
    gt = {n: v.R for n, v in read_views(sfm_scene / "gt" / "sparse").items()}
    return est, relative_rotation_errors(est, gt)


def _matched_pairs(db) -> set[tuple[int, int]]:
    """The image pairs that were matched, as (i, j) view numbers, i < j."""
    with sqlite3.connect(db) as con:
        name = dict(con.execute("SELECT image_id, name FROM images"))
        ids = [divmod(p, 2147483647) for (p,) in con.execute("SELECT pair_id FROM matches")]
    return {tuple(sorted(int(name[a][5:8]) for a in pair)) for pair in ids}


def test_sequential_matching_pairs_the_neighbours_and_poses_are_right(sfm_scene, tmp_path):
    """Each view is matched with the next ``sequential_overlap`` (COLMAP's default,
    quadratic overlap, would pair i+1, i+2, i+4, i+8, ...). The 24 views stand in groups
    of three heights every 45 deg, wider than video frames: with neighbours only, about
    half register (exhaustive: 22+), and those that do are as accurate as exhaustively."""
    models = {}  # the mapped model too, as benchmarks/reconstruct.py takes it (testing.sfm.mapped_models)
    est, err = _sfm(sfm_scene, tmp_path, models, features="sift", matcher="sequential", sequential_overlap=4)
    assert list(models) == ["sift"] and models["sift"].num_reg_images() >= len(est) - 2
    assert _matched_pairs(tmp_path / "sfm" / "database.db") == \
        {(i, j) for i in range(24) for j in range(i + 1, min(i + 5, 24))}
    assert len(est) >= 10 and np.median(err) < 0.3, (len(est), np.median(err))


def test_global_mapper_recovers_the_poses(sfm_scene, tmp_path, monkeypatch):
    calls = []
    real = pycolmap.global_mapping
    monkeypatch.setattr(pycolmap, "global_mapping", lambda *a, **k: calls.append(1) or real(*a, **k))
    # one thread: with two, the global mapper's runs are not repeatable (it can end in a wrong model)
    est, err = _sfm(sfm_scene, tmp_path, mapper="global", num_threads=1)
    assert calls == [1]
    assert len(est) >= 22 and np.median(err) < 0.3, (len(est), np.median(err))


def test_a_model_that_disagrees_with_sift_is_not_kept(small_ws):
    """auto/union keep the model with the most views, unless its relative rotations
    disagree with SIFT's: here every camera of a copy is turned 30 deg about its axis."""
    from scipy.spatial.transform import Rotation

    from heritage3d.reconstruct.sfm.lastviews.verified import choose, disagreement

    sift = pycolmap.Reconstruction(str(Workspace(small_ws).sfm))
    wrong = pycolmap.Reconstruction(sift)
    for frame in wrong.frames.values():
        T = frame.rig_from_world
        R = Rotation.from_euler("z", 30, degrees=True).as_matrix() @ T.rotation.matrix()
        frame.rig_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(R), T.translation)
    assert disagreement(sift, sift) == pytest.approx(0, abs=1e-4)  # arccos near 1: float noise ~1e-6 deg
    assert disagreement(sift, wrong) > 10
    attempts = [{"settings": "sift", "registered": 20}, {"settings": "union", "registered": 24}]
    assert choose([dict(a) for a in attempts], {"sift": sift, "union": sift}, 5.0) == "union"
    kept = [dict(a) for a in attempts]
    assert choose(kept, {"sift": sift, "union": wrong}, 5.0) == "sift"
    assert "disagree with SIFT's" in kept[1]["rejected"]


def test_a_model_that_disagrees_with_its_own_pairs_is_not_kept(small_ws):
    """Without SIFT's model to compare with (dino ring: SIFT registered 3 views, the union 6
    of them wrong by 54 deg), a model is checked against its own verified pairs: every
    camera turned by its own random angle disagrees with them, the model itself does not
    (0.95-0.97 deg in two runs: 560x420 photos, 1024 features)."""
    from scipy.spatial.transform import Rotation

    from heritage3d.reconstruct.sfm.lastviews.verified import pair_consistency_deg
    from heritage3d.reconstruct.sfm.lastviews.verified import choose

    right = pycolmap.Reconstruction(str(Workspace(small_ws).sfm))
    wrong = pycolmap.Reconstruction(right)
    rng = np.random.default_rng(0)
    for frame in wrong.frames.values():
        T = frame.rig_from_world
        R = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix() @ T.rotation.matrix()
        frame.rig_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(R), T.translation)
    db = Workspace(small_ws).database
    assert pair_consistency_deg(right, db) < 2.0
    assert pair_consistency_deg(wrong, db) > 10
    attempts = [{"settings": "sift", "registered": 20}, {"settings": "aliked", "registered": 24}]
    assert choose([dict(a) for a in attempts], {"sift": None, "aliked": right}, 5.0,
                  {"aliked": db}) == "aliked"
    kept = [dict(a) for a in attempts]
    assert choose(kept, {"sift": None, "aliked": wrong}, 5.0, {"aliked": db}) == "sift"
    assert "its own verified pairs" in kept[1]["rejected"]
