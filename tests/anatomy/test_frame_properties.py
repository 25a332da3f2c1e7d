"""Property-based test (hypothesis, profile in tests/conftest.py) of the statue frame:
turning the whole scene about the statue's up axis turns the frame with it."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from heritage3d.anatomy.frame import angle_deg, estimate_frame
from heritage3d.core.colmap_io import View, read_views
from heritage3d.core.io import read_json, read_ply
from heritage3d.core.labels import load_schema


def _model(ws):
    p = read_ply(ws / "model" / "points.ply")
    xyz = np.stack([p["x"], p["y"], p["z"]], 1).astype(float)
    nrm = np.stack([p["nx"], p["ny"], p["nz"]], 1).astype(float)
    return xyz, nrm, p["scalar_label"], read_json(ws / "model" / "manifest.json")["voxel_size"]


@pytest.fixture(scope="module")
def frame0(fused_ws):
    """The fused model, its cameras and its frame, estimated once."""
    xyz, nrm, lab, voxel = _model(fused_ws)
    views = list(read_views(fused_ws / "dense" / "sparse").values())
    return xyz, nrm, lab, voxel, views, estimate_frame(xyz, nrm, lab, views, load_schema(), voxel)


@settings(max_examples=3)  # one frame estimate of the whole model per example
@given(st.floats(-180.0, 180.0))
def test_frame_is_invariant_to_the_statues_yaw(frame0, yaw):
    """The frame of the scene turned by ``yaw`` about the frame's own up axis (through its
    origin) is the original frame turned the same: axes within 2 degrees, origin within
    2 % of the statue's height."""
    xyz, nrm, lab, voxel, views, f0 = frame0
    Q = Rotation.from_rotvec(np.radians(yaw) * f0.up).as_matrix()
    o = f0.origin
    turned = [View(v.name, v.K, v.R @ Q.T, v.t + v.R @ Q.T @ (Q @ o - o), v.width, v.height) for v in views]
    f1 = estimate_frame((xyz - o) @ Q.T + o, nrm @ Q.T, lab, turned, load_schema(), voxel)
    assert angle_deg(f1.up, Q @ f0.up) < 2
    assert f1.front_source == f0.front_source
    assert angle_deg(f1.front, Q @ f0.front) < 2
    assert angle_deg(f1.right, Q @ f0.right) < 2
    assert np.linalg.norm(f1.origin - (Q @ (f0.origin - o) + o)) < 0.02 * f0.height
