"""Kill ``heritage3d fuse`` (SIGKILL, SIGTERM) at random points, then rerun: the model
equals an uninterrupted run's, and no half-written model ever sits under its final name."""
from __future__ import annotations

import shutil
import signal
import time

import numpy as np
import pytest

from heritage3d.index import read_model

# kill points: fractions of an uninterrupted run's wall time (drawn once, fixed)
FRACTIONS = np.random.default_rng(30).uniform(0.1, 0.95, 4).round(2).tolist()


@pytest.fixture(scope="module")
def reference(gt_ws, small_scene, tmp_path_factory, killer):
    """An uninterrupted fuse: (its workspace, its wall time in s)."""
    ws = tmp_path_factory.mktemp("fuse_ref") / "ws"
    shutil.copytree(gt_ws / "dense", ws / "dense")
    t = time.perf_counter()
    r = killer.run(_args(ws, small_scene))
    assert r.returncode == 0, r.stderr
    return ws, time.perf_counter() - t


def _args(ws, scene):
    return ["fuse", "-w", ws, "--annotations", scene / "gt" / "annotations.json"]


def _check_killed(ws):
    """After the kill: no model, or a complete one (it was renamed into place whole)."""
    if (ws / "model").exists():
        model = read_model(ws / "model")
        assert len(model.points["x"]) == model.manifest["points"]


def _kill_and_resume(gt_ws, small_scene, tmp_path, killer, same_model, reference, sig, fraction=None, when=None):
    ref, seconds = reference
    ws = tmp_path / "ws"
    shutil.copytree(gt_ws / "dense", ws / "dense")
    code = killer.kill(_args(ws, small_scene), (fraction or 0) * seconds, sig, when=when and (lambda: when(ws)))
    assert code in (-sig, 1) if when else code in (-sig, 0, 1), code  # 1: SIGTERM in Python's default handler
    _check_killed(ws)
    r = killer.run(_args(ws, small_scene))
    assert r.returncode == 0, r.stderr
    same_model(ref, ws)
    assert (ws / "model" / "annotations.json").read_bytes() == (ref / "model" / "annotations.json").read_bytes()
    assert sorted(p.name for p in (ws / "model" / "views").iterdir()) == \
        sorted(p.name for p in (ref / "model" / "views").iterdir())
    assert killer.leftovers(ws) == [] and not (ws / ".heritage3d.lock").exists()


def _writing_model(ws):
    return any(ws.glob(".model.tmp-*/points.ply"))


def _propagating(ws):
    return any(ws.glob("model/.views.tmp-*/*.png"))


def test_sigkill_while_the_model_is_written_then_rerun_gives_the_same_model(gt_ws, small_scene, tmp_path, killer,
                                                                            same_model, reference):
    _kill_and_resume(gt_ws, small_scene, tmp_path, killer, same_model, reference, signal.SIGKILL,
                     when=_writing_model)


def test_a_model_without_its_propagated_labels_gets_them_on_a_rerun(gt_ws, small_scene, tmp_path):
    """What a kill while propagating leaves (a complete model, no views/annotations.json):
    the rerun reuses the model and writes the labels, instead of reporting it complete."""
    from heritage3d import fuse

    ws = tmp_path / "ws"
    shutil.copytree(gt_ws / "dense", ws / "dense")
    conf = {"meshes": False}
    fuse.main(conf, ws, annotations=small_scene / "gt" / "annotations.json")
    before = (ws / "model" / "points.ply").stat().st_mtime_ns
    expect = (ws / "model" / "annotations.json").read_bytes()
    shutil.rmtree(ws / "model" / "views")
    (ws / "model" / "annotations.json").unlink()
    fuse.main(conf, ws, annotations=small_scene / "gt" / "annotations.json")
    assert (ws / "model" / "points.ply").stat().st_mtime_ns == before  # reused
    assert (ws / "model" / "annotations.json").read_bytes() == expect
    assert len(list((ws / "model" / "views").glob("*.png"))) == 12  # a label map per view


@pytest.mark.slow
def test_sigkill_while_labels_are_propagated_then_rerun_writes_them(gt_ws, small_scene, tmp_path, killer,
                                                                    same_model, reference):
    """The model is complete, the views are not: the rerun reuses the model and writes them."""
    _kill_and_resume(gt_ws, small_scene, tmp_path, killer, same_model, reference, signal.SIGKILL,
                     when=_propagating)


@pytest.mark.slow
@pytest.mark.parametrize("fraction", FRACTIONS)
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_killed_at_random_points_fuse_resumes_to_the_same_model(gt_ws, small_scene, tmp_path, killer, same_model,
                                                                reference, fraction, sig):
    _kill_and_resume(gt_ws, small_scene, tmp_path, killer, same_model, reference, sig, fraction=fraction)
