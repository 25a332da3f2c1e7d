"""`synth --handheld`: the scene cameras get hand-held roll, distance and aim jitter."""
from __future__ import annotations

import numpy as np
from click.testing import CliRunner

from heritage3d.cli import main
from heritage3d.core.colmap_io import read_views


def _cameras(tmp_path, name, *flags):
    out = tmp_path / name
    r = CliRunner().invoke(main, ["synth", str(out), "--views", "8", "--size", "64x48", "--seed", "2", *flags])
    assert r.exit_code == 0, r.output
    assert len(list((out / "images").iterdir())) == 8
    return read_views(out / "gt" / "sparse")


def _roll_deg(v) -> float:
    """Angle of the camera's x axis (image right) out of the horizontal plane (world z up)."""
    return float(np.degrees(np.arcsin(abs(v.R[0, 2]))))


def test_handheld_cameras_roll_and_wander(tmp_path):
    steady, held = _cameras(tmp_path, "steady"), _cameras(tmp_path, "held", "--handheld")
    assert sorted(steady) == sorted(held)
    # a tripod ring keeps the horizon level; hand-held views roll by ~N(0, 3 deg)
    assert max(_roll_deg(v) for v in steady.values()) < 1e-6
    rolls = [_roll_deg(v) for v in held.values()]
    assert np.mean(rolls) > 0.5 and max(rolls) < 15
    # distance to the statue axis varies more (x U(0.93, 1.07) on top of the ring's own)
    dist = {k: np.array([np.linalg.norm(v.center[:2]) for v in cams.values()]) for k, cams in
            (("steady", steady), ("held", held))}
    assert not np.allclose(dist["steady"], dist["held"])
