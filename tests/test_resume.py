"""``heritage3d run`` killed in each of its stages (SIGKILL, once SIGTERM), then rerun with
the same command: the result equals an uninterrupted run's. SfM itself is not
bit-reproducible between two uninterrupted runs (pycolmap), so a kill there is compared
within their spread; a kill in a later stage starts from the uninterrupted run's own SfM
(its later stages undone) and must give that run's outputs exactly. Slow: every test
reconstructs (minutes)."""
from __future__ import annotations

import json
import shutil
import signal

import pytest

from heritage3d.core.colmap_io import read_views
from heritage3d.core.io import read_json, write_json

pytestmark = pytest.mark.slow

RECONSTRUCT = ("sfm", "undistort", "dense", "filter", "report")
FAST = ["--reconstruct.max-num-features", "1024", "--reconstruct.neighbors", "5", "--reconstruct.best-k", "3",
        "--reconstruct.filter-neighbors", "6", "--reconstruct.dense-max-size", "280", "--fuse.no-views",
        "--format", "ply,las,glb"]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """24 views at 560x420: what SfM needs on the synthetic statue (tests/reconstruct)."""
    from heritage3d.synth import SynthConfig, main

    return main(SynthConfig(views=24, width=560, height=420, seed=1, surface_points=20_000),
                tmp_path_factory.mktemp("resume") / "scene")


def _args(scene, ws):
    return ["run", scene / "images", "-w", ws, "--annotations", scene / "gt" / "annotations.json", *FAST]


@pytest.fixture(scope="module")
def reference(scene, tmp_path_factory, killer):
    ws = tmp_path_factory.mktemp("resume_ref") / "ws"
    r = killer.run(_args(scene, ws), timeout=1800)
    assert r.returncode == 0, r.stderr[-2000:]
    return ws


def _undo(ws, stage: str) -> None:
    """Undo ``stage`` and every stage after it in a finished workspace (what a kill before
    ``stage`` started would have left)."""
    order = [*RECONSTRUCT, "fuse", "export"]
    later = order[order.index(stage):]
    run = read_json(ws / "report" / "run.json")  # the run's record: its finished stages
    undone = {"export"}
    if stage in RECONSTRUCT:
        state = read_json(ws / "report" / "stages.json")
        write_json(ws / "report" / "stages.json", {k: v for k, v in state.items() if k not in later})
        undone.add("reconstruct")
        for p in (ws / "dense" / "stereo").rglob("*.bin"):
            if stage == "dense" or ".geometric." in p.name:
                p.unlink()
    if "fuse" in later:
        undone.add("fuse")
        shutil.rmtree(ws / "model")
    shutil.rmtree(ws / "exports")
    run.update(stages=[s for s in run["stages"] if s not in undone], complete=False)
    write_json(ws / "report" / "run.json", run)


def _stages(ws):
    p = ws / "report" / "stages.json"
    return json.loads(p.read_text()) if p.exists() else {}


WHEN = {  # the kill point: the stage is under way
    "sfm": lambda ws: (ws / ".sfm.tmp" / "sift" / "models").exists(),
    "dense": lambda ws: len(list(ws.glob("dense/stereo/depth_maps/*.photometric.bin"))) >= 6,
    "filter": lambda ws: "dense" in _stages(ws) and len(list(ws.glob("dense/stereo/depth_maps/*.geometric.bin"))) >= 3,
    "fuse": lambda ws: any(ws.glob(".model.tmp-*/*")),
    "export": lambda ws: (ws / "exports" / "points.ply").exists(),
}


def _same_reconstruction(a, b):
    assert (a / "sparse" / "images.bin").read_bytes() == (b / "sparse" / "images.bin").read_bytes()
    for p in sorted((a / "dense" / "stereo").rglob("*.geometric.bin")):
        assert p.read_bytes() == (b / p.relative_to(a)).read_bytes(), p.name


def _close_models(a, b, rel=0.2):
    """Two runs from separately computed SfM: the same views registered, the same labels,
    each label's point count within ``rel`` (two uninterrupted runs differed by up to
    about 10 % on the smallest part, and may split a part into another instance)."""
    from heritage3d.index import read_model

    pa, pb = (read_model(w / "model").parts.groupby("label_id")["points"].sum() for w in (a, b))
    assert list(pa.index) == list(pb.index)
    for x, y in zip(pa, pb):
        assert abs(x - y) <= rel * max(x, y), (pa.to_dict(), pb.to_dict())
    assert sorted(read_views(a / "dense" / "sparse")) == sorted(read_views(b / "dense" / "sparse"))  # registered


@pytest.mark.parametrize("stage, sig", [("sfm", signal.SIGKILL), ("dense", signal.SIGKILL),
                                        ("filter", signal.SIGTERM), ("fuse", signal.SIGKILL),
                                        ("export", signal.SIGKILL)])
def test_run_killed_in_a_stage_resumes_to_the_uninterrupted_result(stage, sig, scene, reference, tmp_path, killer,
                                                                   same_model):
    ws = tmp_path / "ws"
    if stage != "sfm":
        shutil.copytree(reference, ws)
        # export: the model is fused again too, as a model records the workspace's own paths
        _undo(ws, "fuse" if stage == "export" else stage)
    code = killer.kill(_args(scene, ws), sig=sig, when=lambda: WHEN[stage](ws), timeout=1800)
    assert code in (-sig, 1), f"not killed in {stage} (exit {code})"
    assert not (ws / "model").exists() or stage == "export"  # nothing half-made under a final name
    r = killer.run(_args(scene, ws), timeout=1800)
    assert r.returncode == 0, r.stderr[-2000:]
    if stage == "sfm":
        _close_models(reference, ws)
    else:
        _same_reconstruction(reference, ws)
        same_model(reference, ws)
    for name in ("points.ply", "points.las"):
        if stage != "sfm":
            assert (ws / "exports" / name).read_bytes() == (reference / "exports" / name).read_bytes(), name
    assert (ws / "exports" / "model.glb").stat().st_size > 0
    assert killer.leftovers(ws) == [] and not (ws / ".heritage3d.lock").exists()
