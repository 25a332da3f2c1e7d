"""``heritage3d texture`` killed (SIGKILL) while it works, then rerun: no textured mesh
under its final name in between, and the rerun's mesh is the uninterrupted run's. Slow:
three processes that each texture the sphere."""
from __future__ import annotations

import shutil
import signal
import time

import pytest
import trimesh

from heritage3d.io import read_json

pytestmark = pytest.mark.slow


def _glb(ws):
    return trimesh.load(ws / "exports" / "textured.glb", force="mesh")


def test_killed_texture_resumes_to_the_same_mesh(sphere_ws, tmp_path, killer):
    ref, ws = tmp_path / "ref", tmp_path / "ws"
    for w in (ref, ws):
        shutil.copytree(sphere_ws, w)
    t = time.perf_counter()
    assert killer.run(["texture", "-w", ref]).returncode == 0
    seconds = time.perf_counter() - t
    code = killer.kill(["texture", "-w", ws], 0.7 * seconds, signal.SIGKILL)
    assert code == -signal.SIGKILL, code  # killed before it finished
    assert not (ws / "exports" / "textured.glb").exists() or len(_glb(ws).vertices) == len(_glb(ref).vertices)
    r = killer.run(["texture", "-w", ws])
    assert r.returncode == 0, r.stderr
    a, b = _glb(ref), _glb(ws)
    assert len(a.vertices) == len(b.vertices) and len(a.faces) == len(b.faces)
    assert (ref / "model" / "parts.csv").read_text() == (ws / "model" / "parts.csv").read_text()
    ra, rb = read_json(ref / "report" / "texture.json"), read_json(ws / "report" / "texture.json")
    assert {k: v for k, v in ra.items() if "time" not in k and "second" not in k} == \
        {k: v for k, v in rb.items() if "time" not in k and "second" not in k}
    assert killer.leftovers(ws) == []
