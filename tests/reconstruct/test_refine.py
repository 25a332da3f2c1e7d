"""Refinement drops a lens distortion that the photos do not have, and keeps a real one."""
from __future__ import annotations

import numpy as np
import pycolmap
import pytest

from heritage3d.reconstruct.config import ReconstructConfig
from heritage3d.reconstruct.sfm.refine import _without_distortion

W, H, F = 640, 480, 800.0


def _scene(k_true: float, k_model: float, seed: int = 0) -> pycolmap.Reconstruction:
    """8 views on a ring round 400 points, observed through a SIMPLE_RADIAL camera with
    distortion ``k_true`` (0.2 px noise); the model's camera starts at ``k_model``."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-2.5, 2.5, (400, 3))  # out to 0.4 x the focal length off the axis
    truth = pycolmap.Camera.create_from_model_name(1, "SIMPLE_RADIAL", F, W, H)
    truth.params = [F, W / 2, H / 2, k_true]
    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera.create_from_model_name(1, "SIMPLE_RADIAL", F, W, H)
    cam.params = [F, W / 2, H / 2, k_model]
    rec.add_camera_with_trivial_rig(cam)
    tracks = [pycolmap.Track() for _ in X]
    for v in range(8):
        a = 2 * np.pi * v / 8
        C = 6 * np.array([np.sin(a), 0.0, -np.cos(a)])
        z = -C / np.linalg.norm(C)
        x = np.cross([0.0, 1.0, 0.0], z)
        R = np.stack([x, np.cross(z, x), z])
        uv = np.asarray(truth.img_from_cam((X - C) @ R.T)) + rng.normal(0, 0.2, (len(X), 2))
        img = pycolmap.Image(name=f"v{v}", camera_id=1, image_id=v + 1)
        img.points2D = pycolmap.Point2DList([pycolmap.Point2D(p) for p in uv])
        rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(pycolmap.Rotation3d(R), -R @ C))
        for k, t in enumerate(tracks):
            t.add_element(v + 1, k)
    for k, t in enumerate(tracks):
        pid = rec.add_point3D(X[k], t)
        for e in t.elements:
            rec.image(e.image_id).points2D[e.point2D_idx].point3D_id = pid
    return rec


@pytest.mark.parametrize("k_true, k_model, kept_k", [(0.0, -0.3, 0.0), (-0.15, -0.15, None)])
def test_a_distortion_the_photos_do_not_have_is_dropped(k_true, k_model, kept_k):
    """Undistorted photos and a model at k = -0.3 (the temple ring's mapper ended at
    -0.43): the model is adjusted again at k = 0, held there. Photos with a real
    k = -0.15: the distortion stays."""
    rec = _scene(k_true, k_model)
    rec.update_point_3d_errors()
    out, _ = _without_distortion(rec, ReconstructConfig(), free_pp=False, rounds=[])
    k = out.cameras[1].params[3]
    if kept_k is None:
        assert k == k_true
    else:
        assert k == kept_k
        assert out.compute_mean_reprojection_error() < 0.3
