"""``heritage3d texture`` killed (SIGKILL) while it works, then rerun: no textured mesh
under its final name in between, and the rerun's mesh matches the uninterrupted run's. Slow:
three processes that each texture the sphere."""
from __future__ import annotations

import shutil
import signal
import time

import pandas as pd
import pytest
import trimesh

pytestmark = pytest.mark.slow


def _glb(ws):
    return trimesh.load(ws / "exports" / "textured.glb", force="mesh")


def test_killed_texture_resumes_to_the_same_mesh(sphere_ws, tmp_path, killer):
    ref, ws = tmp_path / "ref", tmp_path / "ws"
    for w in (ref, ws):
        shutil.copytree(getattr(sphere_ws, "root", sphere_ws), w)
    t = time.perf_counter()
    assert killer.run(["texture", "-w", ref]).returncode == 0
    seconds = time.perf_counter() - t
    code = killer.kill(["texture", "-w", ws], 0.7 * seconds, signal.SIGKILL)
    assert code == -signal.SIGKILL, code  # killed before it finished
    assert not (ws / "exports" / "textured.glb").exists() or len(_glb(ws).vertices) == len(_glb(ref).vertices)
    r = killer.run(["texture", "-w", ws])
    assert r.returncode == 0, r.stderr
    a, b = _glb(ref), _glb(ws)
    # the atlas (xatlas) is not bit-reproducible between two uninterrupted runs either:
    # the same faces, seam vertices within 0.1 %
    assert len(a.faces) == len(b.faces) and abs(len(a.vertices) - len(b.vertices)) <= 1e-3 * len(a.vertices)
    pa, pb = (pd.read_csv(w / "model" / "parts.csv")[["part_id", "name", "points"]] for w in (ref, ws))
    assert pa.equals(pb)
    assert killer.leftovers(ws) == []
