"""The procedural statue: a head whose face and back differ (the 3D stage finds the
statue's front from the face, so a segmenter must be able to tell them apart)."""
from __future__ import annotations

import numpy as np
import open3d as o3d

from heritage3d.core.labels import BODY, load_schema
from heritage3d.synth.statue import StatueParams, build_statue


def _statue(**pose):
    p = StatueParams(height=1.7, plinth=(0.8, 0.7, 0.4), hip_width=0.1, leg_spread_deg=5, stride_deg=0,
                     arm_raise_deg=(20, 20), arm_forward_deg=(0, 0), elbow_deg=(10, 10), head_yaw_deg=0,
                     head_pitch_deg=0, girth=1.0, material="marble", texture_seed=7, yaw_deg=0, **pose)
    return build_statue(p, load_schema())


def _look(mesh, towards: np.ndarray, centre: np.ndarray, half=0.08, n=40):
    """Labels and depths of parallel rays cast along `towards` over a square around `centre`."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh.vertices.astype(np.float32), mesh.triangles.astype(np.uint32))
    side = np.cross(towards, [0, 0, 1.0])
    g = np.linspace(-half, half, n)
    origins = centre - 2 * towards + g[:, None, None] * side + g[None, :, None] * np.array([0, 0, 1.0])
    rays = np.concatenate([origins.reshape(-1, 3), np.broadcast_to(towards, (n * n, 3))], 1)
    hit = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
    t, tri = hit["t_hit"].numpy(), hit["primitive_ids"].numpy()
    ok = np.isfinite(t)
    return mesh.labels[tri[ok]], t[ok]


def test_the_face_is_seen_from_the_front_only_and_the_back_of_the_head_is_hair():
    mesh = _statue()
    face = load_schema()["face"].id
    faces = mesh.triangles[mesh.labels == face]
    centre = mesh.vertices[faces].reshape(-1, 3).mean(0)
    centre[1] = 0.0  # on the body axis, at face height (the statue faces +y)
    front_labels, _ = _look(mesh, np.array([0, -1.0, 0]), centre)
    back_labels, back_t = _look(mesh, np.array([0, 1.0, 0]), centre)
    assert (front_labels == face).mean() > 0.4
    assert (back_labels == face).sum() == 0 and (back_labels == BODY).all()
    # the curls stand out of the skull, whose back is 0.084 m behind the head centre (y 0.01)
    # and 1.926 m from the rays' origins (y -2)
    assert back_t.min() < 1.926 - 0.02
