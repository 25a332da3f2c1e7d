"""``heritage3d texture`` killed (SIGKILL) while it works, then rerun: no textured mesh
under its final name in between, and the rerun's mesh matches the uninterrupted run's. Slow:
three processes that each texture the sphere."""
from __future__ import annotations

import json
import shutil
import signal

import pandas as pd
import pytest
import trimesh

pytestmark = pytest.mark.slow


def _glb(ws):
    return trimesh.load(ws / "exports" / "textured.glb", force="mesh")


def _under_way(ws) -> bool:
    """The record says the stage started and has not finished."""
    try:
        return json.loads((ws / "report" / "texture.json").read_text()).get("complete") is False
    except (FileNotFoundError, ValueError):
        return False


def test_killed_texture_resumes_to_the_same_mesh(sphere_ws, tmp_path, killer):
    ref, ws = tmp_path / "ref", tmp_path / "ws"
    for w in (ref, ws):
        shutil.copytree(getattr(sphere_ws, "root", sphere_ws), w)
        shutil.rmtree(w / "exports", ignore_errors=True)  # the session's workspace: other modules texture it
        (w / "report" / "texture.json").unlink(missing_ok=True)
    assert killer.run(["texture", "-w", ref]).returncode == 0
    code = killer.kill(["texture", "-w", ws], when=lambda: _under_way(ws), sig=signal.SIGKILL)
    assert code == -signal.SIGKILL, code  # killed before it finished
    assert not (ws / "exports" / "textured.glb").exists()
    r = killer.run(["texture", "-w", ws])  # the same options: redone, not refused
    assert r.returncode == 0, r.stderr
    a, b = _glb(ref), _glb(ws)
    # the atlas (xatlas) is not bit-reproducible between two uninterrupted runs either:
    # the same faces, seam vertices within 0.1 %
    assert len(a.faces) == len(b.faces) and abs(len(a.vertices) - len(b.vertices)) <= 1e-3 * len(a.vertices)
    pa, pb = (pd.read_csv(w / "model" / "parts.csv")[["part_id", "name", "points"]] for w in (ref, ws))
    assert pa.equals(pb)
    assert killer.leftovers(ws) == []
