"""The SfM crop of the figure: triangulated centre, height and up from a ring of views."""
from __future__ import annotations

import numpy as np

from heritage3d.core.colmap_io import pinhole_view
from heritage3d.core.geometry import look_at, project
from heritage3d.prior.blaze import Pose
from heritage3d.prior.hints import agrees, figure_frame, hint

X, UP, H = np.array([0.3, -0.2, 1.0]), np.array([0.0, 0.0, 1.0]), 1.6


def _ring(n=8, r=5.0):
    views = {}
    for k in range(n):
        a = 2 * np.pi * k / n
        c = X + [r * np.cos(a), r * np.sin(a), 0.4]
        R, t = look_at(c, X, up=UP)
        views[f"v{k}.jpg"] = pinhole_view(f"v{k}.jpg", 800, 800, 320, 240, R, t, 640, 480)
    return views


def _pose(view, center, height):
    """A pose whose hip centre and full-body circle point are the figure's, projected."""
    uv, _ = project(np.stack([center, center + UP * height / 2]), view.K, view.R, view.t)
    lm = np.zeros((39, 2))
    lm[33], lm[34] = uv
    z = np.zeros(39)
    return Pose(lm, z, np.ones(39), np.ones(39), 1.0, None, None)


def test_frame_from_a_ring_recovers_centre_height_and_up_despite_a_passer_by():
    views = _ring()
    poses = {n: _pose(v, X, H) for n, v in views.items()}
    poses["v3.jpg"] = _pose(views["v3.jpg"], X + [1.5, 0.0, -0.5], 0.5)  # someone else
    fr = figure_frame(views, poses)
    np.testing.assert_allclose(fr.center, X, atol=1e-6)
    np.testing.assert_allclose(fr.up, UP, atol=0.1)  # the cameras' mean up (they look down a little)
    assert abs(fr.height - H) / H < 0.1
    roi = hint(views["v3.jpg"], fr)
    uv, _ = project(X[None], views["v3.jpg"].K, views["v3.jpg"].R, views["v3.jpg"].t)
    np.testing.assert_allclose([roi.cx, roi.cy], uv[0], atol=1e-6)
    assert abs(roi.rotation) < 0.1  # upright photos
    assert not agrees(poses["v3.jpg"], roi) and agrees(poses["v0.jpg"], hint(views["v0.jpg"], fr))


def test_too_few_views_give_no_frame():
    views = _ring()
    poses = {n: _pose(views[n], X, H) for n in list(views)[:2]}
    assert figure_frame(views, poses) is None
