"""Views placed along one verified pair (chain.chain_poses / chain_views): known poses."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pycolmap
import pytest

from heritage3d.core.colmap_io import read_views
from heritage3d.core.geometry import rotation_angle_deg
from heritage3d.core.workspace import Workspace
from heritage3d.reconstruct.sfm.lastviews.chain import chain_poses, chain_views

W, H, F = 640, 480, 500.0
CENTRE = np.array([0.0, 0.0, 5.0])


def _rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _project(R, C, X):
    P = (X - C) @ R.T
    return F * P[:, :2] / P[:, 2:3] + [W / 2, H / 2]


def _pair_scene(shared: bool, seed: int = 0):
    """View 1 (registered, at the origin) and view 2 (unregistered, 25 deg round the
    object at 5 m) of a smooth surface; 600 surface points matched between the views.
    ``shared``: the model has 3D points on the matched keypoints of view 1; otherwise
    only on another 600 points of the same surface that view 2 does not match."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-1.2, 1.2, (1200, 2))
    X = np.column_stack([xy, 5 + 0.3 * np.sin(2 * xy[:, 0]) * np.cos(2 * xy[:, 1])])
    R1, C1 = np.eye(3), np.zeros(3)
    R2 = _rot_y(25).T
    C2 = CENTRE + _rot_y(25) @ (C1 - CENTRE)
    k1 = _project(R1, C1, X) + rng.normal(0, 0.3, (1200, 2))
    k2 = _project(R2, C2, X[:600]) + rng.normal(0, 0.3, (600, 2))
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera.create_from_model_name(1, "PINHOLE", F, W, H))
    for iid, kps in ((1, k1), (2, k2)):
        img = pycolmap.Image(name=f"v{iid}", camera_id=1, image_id=iid)
        img.points2D = pycolmap.Point2DList([pycolmap.Point2D(p) for p in kps])
        if iid == 1:
            rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(pycolmap.Rotation3d(R1), -R1 @ C1))
        else:
            rec.add_image_with_trivial_frame(img)
    for k in (range(600) if shared else range(600, 1200)):
        track = pycolmap.Track()
        track.add_element(1, k)
        pid = rec.add_point3D(X[k], track)
        rec.image(1).points2D[k].point3D_id = pid
    m = np.stack([np.arange(600), np.arange(600)], 1)
    dbm = SimpleNamespace(keypoints={1: k1, 2: k2}, matches={(1, 2): m, (2, 1): m})
    return rec, dbm, R2, C2


@pytest.mark.parametrize("shared, how, tol", [(True, "shared points and other views", 0.01),
                                              (False, "nearby depths", 0.03)])
def test_a_view_is_placed_along_its_pair_with_the_right_baseline(shared, how, tol):
    """The pair fixes the rotation and the baseline's direction; its length comes from
    the model's points on the matched keypoints or, without any, from the depths of the
    model's points around them. Known answer: baseline 2 sin(12.5 deg) x 5 m = 2.16 m."""
    rec, dbm, R2, C2 = _pair_scene(shared)
    found = chain_poses(rec, dbm, 2)[0]
    assert found is not None and found["scale_from"] == how and found["via"] == "v1"
    R = found["pose"].rotation.matrix()
    C = -R.T @ np.asarray(found["pose"].translation)
    assert rotation_angle_deg(R, R2) < 0.1
    assert np.linalg.norm(C - C2) < tol * np.linalg.norm(C2)


def test_without_points_anywhere_near_no_pose_is_guessed():
    rec, dbm, _, _ = _pair_scene(shared=False)
    for pid in list(rec.point3D_ids()):
        rec.delete_point3D(pid)
    assert chain_poses(rec, dbm, 2) == []


def _errors_against(rec, names, gt) -> np.ndarray:
    """Degrees of relative rotation error, against ``gt``, of every pair between one view
    of ``names`` and another registered view of ``rec``."""
    est = {i.name: i.cam_from_world().rotation.matrix() for i in rec.images.values() if i.has_pose}
    return np.asarray([rotation_angle_deg(est[a] @ est[b].T, gt[a] @ gt[b].T)
                       for a in names for b in sorted(set(est) & set(gt)) if b != a])


def test_views_taken_out_of_a_model_come_back_at_their_poses(small_ws, sfm_scene, tmp_path):
    """Three views deregistered from the session's 24-view model are put back along
    their pairs, each checked, at their poses: against GT, their pairs with the other
    views err by under 0.5 deg median (0.1-0.14 in the full model, 0.22-0.25 after; a
    wrong placement errs by degrees) and 3 deg at most."""
    rec = pycolmap.Reconstruction(str(Workspace(small_ws).sfm))
    gt = {n: v.R for n, v in read_views(sfm_scene / "gt" / "sparse").items()}
    out = sorted(i.name for i in rec.images.values() if i.has_pose)[5:8]
    before = _errors_against(rec, out, gt)
    for n in out:
        rec.deregister_frame(rec.find_image_with_name(n).frame_id)
    rec, record = chain_views(rec, Workspace(small_ws).database, sfm_scene / "images", tmp_path / "chain")
    assert sorted(record["kept"]) == out and not record["rejected"]
    after = _errors_against(rec, out, gt)
    assert len(after) == len(before)
    assert np.median(after) < 0.5 and after.max() < 3.0
