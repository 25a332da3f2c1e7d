"""geometry.normals_from_depth: the one depth -> normal estimator (reconstruct's normal
maps, fusion's fallback), with and without blanking across depth jumps."""
from __future__ import annotations

import numpy as np

from heritage3d.core import geometry
from heritage3d.core.geometry import intrinsics


def _step():
    """Two fronto-parallel planes, z = 2 on the left half and z = 4 on the right."""
    depth = np.full((20, 30), 2.0, np.float32)
    depth[:, 15:] = 4.0
    return depth, intrinsics(50, 50, 15, 10)


def test_max_jump_blanks_normals_across_a_silhouette_and_keeps_the_rest():
    depth, K = _step()
    n = geometry.normals_from_depth(depth, K, radius=1, max_jump=0.05)
    # pixels whose 5x5 support crosses the step (cols 13..16) or the border: no normal
    assert (n[:, 13:17] == 0).all() and (n[:2] == 0).all() and (n[:, :2] == 0).all()
    inner = np.r_[2:13, 17:28]
    np.testing.assert_allclose(n[2:-2][:, inner].reshape(-1, 3), np.tile([0, 0, -1], (16 * 22, 1)), atol=1e-5)


def test_without_max_jump_the_silhouette_gets_tilted_normals():
    depth, K = _step()
    n = geometry.normals_from_depth(depth, K, radius=1)
    assert (np.linalg.norm(n, axis=-1) > 0.99).all()  # every valid pixel has a unit normal
    tilt = np.degrees(np.arccos(np.clip(-n[5:15, 14:16, 2], -1, 1)))
    assert tilt.min() > 10  # averaged across the step: what max_jump is for


def test_a_sphere_gets_its_normals_up_to_the_image_border():
    """The differences are one-sided at the border (they once wrapped around to the
    opposite edge, which on a curved surface tilted the border pixels' normals)."""
    K = intrinsics(60, 60, 20, 15)
    c, r = np.array([0.0, 0.0, 3.0]), 2.0  # a sphere filling the view
    rays = geometry.camera_rays(K, 40, 30)
    b, a = rays @ c, (rays * rays).sum(-1)
    s = (b - np.sqrt(b * b - a * (c @ c - r * r))) / a  # nearest hit, ray z = 1 so s is depth
    depth = s.astype(np.float32)
    truth = rays * s[..., None] - c
    truth /= np.linalg.norm(truth, axis=-1, keepdims=True)
    n = geometry.normals_from_depth(depth, K)
    err = np.degrees(np.arccos(np.clip((n * truth).sum(-1), -1, 1)))
    assert n.dtype == np.float32 and err.max() < 3.0, err.max()
