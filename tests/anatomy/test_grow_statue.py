"""grow_statue: what a coarse statue mask misses (a raised arm, the head) joins the statue
in 3D; the floor, the plinth and the room stay out."""
from __future__ import annotations

import numpy as np

from heritage3d.anatomy.statue import grow_statue
from heritage3d.core.colmap_io import View
from heritage3d.core.geometry import intrinsics, look_at


def _grid(lo, hi, step):
    axes = [np.arange(a, b + 1e-9, step) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def test_arm_and_head_join_the_torso_the_floor_plinth_and_wall_do_not():
    step = 0.02
    parts = {
        "plinth": _grid((-0.3, -0.3, 0.0), (0.3, 0.3, 0.5), step),
        "legs": _grid((-0.1, -0.05, 0.52), (0.1, 0.05, 1.2), step),
        "torso": _grid((-0.15, -0.08, 1.22), (0.15, 0.08, 1.7), step),
        "arm": _grid((0.16, -0.02, 1.5), (0.2, 0.02, 2.2), step),  # raised, touching the torso
        "head": _grid((-0.08, -0.08, 1.72), (0.08, 0.08, 1.9), step),
        "floor": _grid((-3, -3, -0.02), (3, 3, 0.0), 0.05),
        "wall": _grid((6, -3, 0), (6.02, 3, 3), 0.05),  # beyond the cameras
        "stool": _grid((1.0, 1.0, 0.0), (1.2, 1.2, 0.7), step),  # near, not touching the statue
    }
    xyz = np.concatenate(list(parts.values()))
    which = np.concatenate([[k] * len(v) for k, v in parts.items()])
    masked = np.isin(which, ["legs", "torso", "plinth"])  # what the masks call statue
    standing = np.isin(which, ["legs", "torso"])  # ... less the plinth
    views = []
    for a in np.linspace(0, 2 * np.pi, 12, endpoint=False):
        R, t = look_at(np.array([4 * np.cos(a), 4 * np.sin(a), 1.5]), np.array([0, 0, 1.0]))
        views.append(View(f"v{a:.2f}", intrinsics(500, 500, 320, 240), R, t, 640, 480))
    added, info = grow_statue(xyz, masked, standing, views, voxel=step)
    assert set(which[added]) == {"arm", "head"}
    assert added[which == "arm"].all() and added[which == "head"].all()
    assert info["added"] == int(((which == "arm") | (which == "head")).sum())
    # no statue points standing on anything: nothing to grow from
    assert not grow_statue(xyz, masked, np.zeros(len(xyz), bool), views, voxel=step)[0].any()
