"""The global bundle adjustment after the last views (:func:`register.adjust_last_views`) on a
synthetic wide-baseline scene: 7 views 35-45 deg apart round a sphere of points, the
focal length unknown (the model starts at COLMAP's prior, 1.2 x the image width), the two
last views placed a few degrees off, as a pose along one pair is."""
from __future__ import annotations

import numpy as np
import pycolmap

from heritage3d.core.geometry import relative_rotation_errors
from heritage3d.reconstruct.config import ReconstructConfig
from heritage3d.reconstruct.sfm.lastviews.register import adjust_last_views

W, H, F = 640, 480, 800.0
AZIMUTHS = (0, 40, 85, 130, 170, 210, 250)  # deg, the wide-baseline benchmark's


def _rotation(axis, deg: float) -> np.ndarray:
    return np.asarray(pycolmap.Rotation3d(np.asarray(axis, float) / np.linalg.norm(axis) * np.radians(deg)).matrix())


def _pose(az: float) -> tuple[np.ndarray, np.ndarray]:
    a = np.radians(az)
    C = np.array([4 * np.sin(a), 0.8, -4 * np.cos(a)])
    z = -C / np.linalg.norm(C)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z]), C


def _scene(tmp_path, wrong_view: bool = False, seed: int = 0):
    """(model, database, GT rotations): 800 points on a unit sphere, each seen by the views
    it faces (0.3 px noise). The model has every view, views 5 and 6 off by 3 deg and
    0.15 units; the database every view's keypoints and its verified matches with
    the views 40-90 deg away. ``wrong_view``: view 6's observations in the model are those
    of a pose 30 deg off (a wrong registration that its own points fit), its keypoints in the
    database the true ones."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(800, 3))
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    truth = pycolmap.Camera.create_from_model_name(1, "SIMPLE_RADIAL", F, W, H)
    cam = pycolmap.Camera.create_from_model_name(1, "SIMPLE_RADIAL", 1.2 * W, W, H)  # the unknown-focal prior
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(cam)
    db = pycolmap.Database.open(tmp_path / "database.db")
    db.write_camera(truth, use_camera_id=True)
    gt, seen, kps = {}, {}, {}
    tracks = [pycolmap.Track() for _ in X]
    for v, az in enumerate(AZIMUTHS):
        R, C = _pose(az)
        gt[f"v{v}"] = R
        vis = np.flatnonzero(np.einsum("ij,ij->i", X, C - X) > 0.3)
        uv = np.asarray(truth.img_from_cam((X[vis] - C) @ R.T)) + rng.normal(0, 0.3, (len(vis), 2))
        inside = (uv[:, 0] > 0) & (uv[:, 0] < W) & (uv[:, 1] > 0) & (uv[:, 1] < H)
        vis, uv = vis[inside], uv[inside]
        seen[v], kps[v] = vis, uv
        obs = uv
        if v >= 5:  # the last views, placed a little off
            R = _rotation(rng.normal(size=3), 3.0) @ R
            C = C + 0.15 * rng.normal(size=3) / np.sqrt(3)
        if wrong_view and v == 6:
            R = _rotation([0, 1, 0], 30.0) @ R
            obs = np.asarray(truth.img_from_cam((X[vis] - C) @ R.T))
        img = pycolmap.Image(name=f"v{v}", camera_id=1, image_id=v + 1)
        img.points2D = pycolmap.Point2DList([pycolmap.Point2D(p) for p in obs])
        rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(pycolmap.Rotation3d(R), -R @ C))
        for k, p in enumerate(vis):
            tracks[p].add_element(v + 1, k)
        db.write_image(pycolmap.Image(name=f"v{v}", camera_id=1, image_id=v + 1), use_image_id=True)
        db.write_keypoints(v + 1, uv.astype(np.float32))
    for p, t in enumerate(tracks):
        if len(t.elements) >= 2:
            pid = rec.add_point3D(X[p] + rng.normal(0, 0.01, 3), t)
            for e in t.elements:
                rec.image(e.image_id).points2D[e.point2D_idx].point3D_id = pid
    for a in range(len(AZIMUTHS)):
        for b in range(a + 1, len(AZIMUTHS)):
            if 30 <= AZIMUTHS[b] - AZIMUTHS[a] <= 90:
                common, ia, ib = np.intersect1d(seen[a], seen[b], return_indices=True)
                g = pycolmap.TwoViewGeometry()
                g.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
                g.inlier_matches = np.stack([ia, ib], 1).astype(np.uint32)
                db.write_two_view_geometry(a + 1, b + 1, g)
    db.close()
    return rec, tmp_path / "database.db", gt


def _errors(rec, gt) -> np.ndarray:
    est = {img.name: img.cam_from_world().rotation.matrix() for img in rec.images.values() if img.has_pose}
    return relative_rotation_errors(est, gt)


def test_global_adjustment_makes_the_last_views_accurate(tmp_path):
    rec, db, gt = _scene(tmp_path)
    before = _errors(rec, gt)
    assert np.median(before) > 1.0  # the last views' 3 deg show in the median
    out, dropped = adjust_last_views(pycolmap.Reconstruction(rec), ReconstructConfig(), db, ["v5", "v6"])
    assert dropped == {} and out.num_reg_images() == 7
    err = _errors(out, gt)
    assert np.median(err) < 0.1 and err.max() < 0.3, err  # deg
    f = next(iter(out.cameras.values())).params[0]
    assert abs(f / F - 1) < 0.01, f  # the focal length found from 768 px


def test_a_last_view_that_no_longer_fits_its_pairs_is_dropped(tmp_path):
    rec, db, gt = _scene(tmp_path, wrong_view=True)
    out, dropped = adjust_last_views(pycolmap.Reconstruction(rec), ReconstructConfig(), db, ["v5", "v6"])
    assert list(dropped) == ["v6"] and "disagrees" in dropped["v6"]
    names = {img.name for img in out.images.values() if img.has_pose}
    assert names == {f"v{v}" for v in range(6)}
    assert np.median(_errors(out, gt)) < 0.1
