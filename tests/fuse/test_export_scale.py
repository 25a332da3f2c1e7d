"""`export --scale/--units`: every written coordinate is model x scale x unit factor."""
from __future__ import annotations

import shutil

import numpy as np
import trimesh

from heritage3d import export
from heritage3d.core.io import read_ply


def _exported(vote_ws, tmp_path, name, **kw):
    ws = tmp_path / name
    shutil.copytree(vote_ws / "model", ws / "model")
    export.main(None, ws, formats=["ply", "stl"], **kw)
    pts = read_ply(ws / "exports" / "points.ply")
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64)
    stl = sorted((ws / "exports" / "parts").glob("*.stl"))
    return xyz, {p.name: trimesh.load(p, force="mesh").vertices for p in stl}


def test_scale_and_units_multiply_every_coordinate(vote_ws, tmp_path):
    xyz, meshes = _exported(vote_ws, tmp_path, "m")
    xyz_cm, meshes_cm = _exported(vote_ws, tmp_path, "cm", units="cm", scale=2.5)
    assert len(xyz) > 1000 and len(meshes) >= 4 and sorted(meshes) == sorted(meshes_cm)
    # float32 PLY coordinates: relative precision ~1e-7 of the largest value
    np.testing.assert_allclose(xyz_cm, 250.0 * xyz, rtol=1e-6, atol=1e-6 * 250 * np.abs(xyz).max())
    for name, v in meshes.items():
        np.testing.assert_allclose(meshes_cm[name], 250.0 * v, rtol=1e-5, atol=1e-5 * 250 * np.abs(v).max())

