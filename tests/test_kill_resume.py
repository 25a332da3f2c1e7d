"""SIGKILL in each stage of ``heritage3d run`` at a seeded random point inside it, then the
same command again: the result equals an uninterrupted run's (issue 30).

Every stage is driven through its command (``python -m heritage3d ...`` subprocesses,
``tests/conftest.py: killer``), so the tests hold whatever the stages' records look like
inside. The kill point is drawn once from a fixed seed: after the k-th output file of the
stage appears (k random), so the kill lands while the stage works, not before it starts;
where a stage's files appear only at its end (SfM, texture), a drawn delay.

- default run: ``prior`` (the segment stage of ``run`` without a trained segmenter) and
  ``export``, on the shared small scene's GT workspace;
- slow: ``reconstruct`` (killed in SfM, in dense stereo and in the depth filter, one
  workspace), ``texture`` and ``batch`` (the driver, with its Dask workers).

``fuse`` (``tests/fuse/test_resume.py``), ``segment`` (``tests/segment/test_resume.py``)
and ``run`` as a whole (``tests/test_resume.py``) have their own kill tests.
"""
from __future__ import annotations

import hashlib
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest

from heritage3d.core.geometry import relative_rotation_errors
from heritage3d.core.io import read_json
from heritage3d.testing.sfm import FAST_CLI

SEED = 30  # the kill points: drawn once from this seed


def _kth(name: str, n: int) -> int:
    """The seeded kill point of test ``name``: after the k-th of ``n`` output files, 1 <= k < n."""
    digest = int(hashlib.sha256(name.encode()).hexdigest()[:8], 16)
    return int(np.random.default_rng([SEED, digest]).integers(1, n))


def _digests(root: Path, skip=(), temporary: bool = False) -> dict[str, str]:
    """sha256 of every file under ``root`` by relative path (``skip``: names left out;
    ``temporary``: killed writers' temporary files left out too, checked apart)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name not in skip
            and not (temporary and ".tmp" in p.name)}


def _killed(killer, argv, when) -> None:
    code = killer.kill(argv, when=when, timeout=900)
    assert code == -signal.SIGKILL, f"not killed while it worked (exit {code})"


def _complete(killer, argv) -> None:
    r = killer.run(argv)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Traceback" not in r.stderr


@pytest.fixture(scope="module")
def fused(small_scene, tmp_path_factory, killer) -> Path:
    """The shared small scene's GT workspace, fused from its GT masks (no label views)."""
    from heritage3d.testing.workspace import workspace_from_gt

    ws = workspace_from_gt(small_scene, tmp_path_factory.mktemp("kill") / "ws")
    r = killer.run(["fuse", "-w", ws, "--annotations", small_scene / "gt" / "annotations.json", "--no-views"])
    assert r.returncode == 0, r.stderr[-2000:]
    return ws


# ---- segment (the pose prior) ---------------------------------------------------------------

def _prior_args(images: Path, out: Path) -> list:
    return ["prior", images, "--out", out, "--threads", "1"]


def _same_segments(a: Path, b: Path) -> None:
    """Two segment-format folders hold the same probabilities, previews and records."""
    assert sorted(p.name for p in (a / "probs").iterdir()) == sorted(p.name for p in (b / "probs").iterdir())
    for p in sorted((a / "probs").iterdir()):
        with np.load(p) as x, np.load(b / "probs" / p.name) as y:
            assert sorted(x.files) == sorted(y.files), p.name
            for k in x.files:
                np.testing.assert_array_equal(x[k], y[k], err_msg=f"{p.name}: {k}")
    assert _digests(a / "preview") == _digests(b / "preview")
    drop = ("seconds",)
    ra, rb = read_json(a / "segments.json"), read_json(b / "segments.json")
    assert {k: v for k, v in ra.items() if k not in drop} == {k: v for k, v in rb.items() if k not in drop}


def test_prior_killed_while_it_writes_resumes_to_the_uninterrupted_output(small_scene, tmp_path, killer):
    images, ref, out = tmp_path / "images", tmp_path / "ref", tmp_path / "prior"
    images.mkdir()
    for p in sorted((small_scene / "images").iterdir())[:6]:  # half the scene: the test's time
        shutil.copy(p, images / p.name)
    _complete(killer, _prior_args(images, ref))
    found = len(list((ref / "probs").glob("*.npz")))
    assert found >= 2, "the prior found the figure in too few photos to kill it in between"
    k = _kth("prior", found)
    _killed(killer, _prior_args(images, out),
            lambda: len(list(tmp_path.glob(".prior.tmp-*/probs/*.npz"))) >= k)
    assert not out.exists(), "a killed prior left a folder under its final name"
    _complete(killer, _prior_args(images, out))
    _same_segments(ref, out)
    assert killer.leftovers(tmp_path) == []


# ---- export ---------------------------------------------------------------------------------

EXPORT = ["--format", "ply,las,stl,glb"]


def test_export_killed_between_its_files_resumes_to_the_uninterrupted_files(fused, tmp_path, killer):
    ref, ws = tmp_path / "ref", tmp_path / "ws"
    for w in (ref, ws):
        shutil.copytree(fused, w)
    _complete(killer, ["export", "-w", ref, *EXPORT])
    files = sorted((p for p in (ref / "exports").rglob("*") if p.is_file() and p.name != "export.json"),
                   key=lambda p: p.stat().st_mtime_ns)  # in the order export writes them
    assert len(files) >= 3, [p.name for p in files]
    k = _kth("export", len(files))
    first = [ws / p.relative_to(ref) for p in files[:k]]
    _killed(killer, ["export", "-w", ws, *EXPORT], lambda: all(p.exists() for p in first))
    _complete(killer, ["export", "-w", ws, *EXPORT])
    assert _digests(ws / "exports", skip=("export.json",)) == _digests(ref / "exports", skip=("export.json",))
    assert killer.leftovers(ws) == [] and not (ws / ".heritage3d.lock").exists()
    # the rerun after the resume finds everything done and rewrites nothing
    before = {p: p.stat().st_mtime_ns for p in (ws / "exports").rglob("*") if p.is_file()}
    _complete(killer, ["export", "-w", ws, *EXPORT])
    assert {p: p.stat().st_mtime_ns for p in (ws / "exports").rglob("*") if p.is_file()} == before


# ---- reconstruct: SfM, dense stereo, depth filter ---------------------------------------------

RECONSTRUCT = ["--features", "sift", *FAST_CLI]


@pytest.fixture(scope="module")
def sfm_scene(tmp_path_factory) -> Path:
    """24 views at 560x420: the smallest ring scene SIFT reconstructs reliably here."""
    from heritage3d.synth import SynthConfig, main

    return main(SynthConfig(views=24, width=560, height=420, seed=1, surface_points=5_000),
                tmp_path_factory.mktemp("kill_sfm") / "scene")


def _after(seconds: float, started):
    """A kill predicate: ``seconds`` after ``started()`` first holds."""
    import time

    t0 = []

    def when():
        if not t0 and started():
            t0.append(time.monotonic())
        return bool(t0) and time.monotonic() - t0[0] >= seconds
    return when


@pytest.mark.slow
def test_reconstruct_killed_in_sfm_dense_and_filter_resumes_to_the_uninterrupted_result(sfm_scene, tmp_path,
                                                                                         killer):
    """One workspace killed three times: in SfM (at a seeded delay), in dense stereo (after
    the k-th raw depth map) and in the filter (after the k-th filtered one), each time run
    again. SfM is not bit-reproducible between two uninterrupted runs (pycolmap), so its
    cameras are checked against the truth, within what an uninterrupted run gives; dense
    and filter are deterministic given the cameras: a copy taken at the dense kill and run
    through uninterrupted must give the same files byte for byte."""
    from heritage3d.core.colmap_io import read_views
    from heritage3d.core.workspace import Workspace

    ws, ref = tmp_path / "ws", tmp_path / "ref"
    args = ["reconstruct", sfm_scene / "images", "-w", ws, *RECONSTRUCT]
    maps = Workspace(ws).stereo / "depth_maps"
    n = len(list((sfm_scene / "images").iterdir()))
    delay = float(np.random.default_rng(SEED).uniform(2.0, 8.0))

    def started():  # SfM under way: the command wrote something besides its lock
        return ws.exists() and any(not p.name.endswith(".lock") for p in ws.iterdir())

    _killed(killer, args, _after(delay, started))
    assert not maps.exists() or not any(maps.iterdir()), "killed after SfM"
    k = _kth("dense", n)
    _killed(killer, args, lambda: len(list(maps.glob("*.photometric.bin"))) >= k)
    assert not list(maps.glob("*.geometric.bin")), "killed after dense"
    shutil.copytree(ws, ref)
    _complete(killer, ["reconstruct", sfm_scene / "images", "-w", ref, *RECONSTRUCT])
    k = _kth("filter", n)
    _killed(killer, args, lambda: len(list(maps.glob("*.geometric.bin"))) >= k)
    _complete(killer, args)
    assert not (ws / ".heritage3d.lock").exists()
    # SfM: the killed run's cameras are as good as an uninterrupted run's (tests/reconstruct)
    est, gt = read_views(Workspace(ws).sparse), read_views(sfm_scene / "gt" / "sparse")
    assert len(est) >= n - 1, f"{len(est)} of {n} views registered"
    err = relative_rotation_errors({n: v.R for n, v in est.items()}, {n: v.R for n, v in gt.items()})
    assert np.median(err) < 0.5 and err.max() < 3.0, (np.median(err), err.max())
    # dense and filter: byte for byte the uninterrupted result from the same cameras
    assert _digests(Workspace(ws).dense, temporary=True) == _digests(Workspace(ref).dense, temporary=True)
    assert killer.leftovers(ws) == []  # a killed map write leaves a temporary the rewrite clears


# ---- texture --------------------------------------------------------------------------------

@pytest.mark.slow
def test_texture_killed_at_a_seeded_point_resumes_to_the_uninterrupted_mesh(fused, tmp_path, killer):
    """Killed at a seeded share of an uninterrupted run's time. The atlas (xatlas) is not
    bit-reproducible between two uninterrupted runs either (nor, on the statue, the
    decimated surface: a face more or less): faces and vertices within 0.1 %, the same
    files and part table."""
    import time

    import pandas as pd
    import trimesh

    ref, ws = tmp_path / "ref", tmp_path / "ws"
    for w in (ref, ws):
        shutil.copytree(fused, w)
    t = time.monotonic()
    _complete(killer, ["texture", "-w", ref])
    seconds = time.monotonic() - t
    share = float(np.random.default_rng([SEED, 7]).uniform(0.4, 0.9))
    _killed(killer, ["texture", "-w", ws], _after(share * seconds, lambda: True))
    _complete(killer, ["texture", "-w", ws])
    a, b = (trimesh.load(w / "exports" / "textured.glb", force="mesh") for w in (ref, ws))
    for x, y in ((a.faces, b.faces), (a.vertices, b.vertices)):
        assert abs(len(x) - len(y)) <= 1e-3 * len(x), (len(x), len(y))
    assert sorted(p.name for p in (ref / "exports").iterdir()) == sorted(p.name for p in (ws / "exports").iterdir())
    pa, pb = (pd.read_csv(w / "model" / "parts.csv") for w in (ref, ws))
    assert pa.drop(columns=[c for c in pa if c.startswith("texture")]).equals(
        pb.drop(columns=[c for c in pb if c.startswith("texture")]))
    assert killer.leftovers(ws) == [] and not (ws / ".heritage3d.lock").exists()


# ---- batch ----------------------------------------------------------------------------------

def _batch_fixtures():
    """tests/batch/conftest.py as a module: its tiny-collection helpers (seeded workspaces)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("batch_fixtures", Path(__file__).parent / "batch" / "conftest.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _collection(B, scenes, root: Path) -> tuple[list, Path]:
    """(the batch command line, its output folder) of two tiny statues whose reconstruct is done."""
    out = root / "out"
    rows = []
    for i, scene in enumerate(scenes):
        B.seed_workspace(scene, out / "statues" / f"statue_{i}")
        rows.append({"statue_id": f"statue_{i}", "images": scene / "images",
                     "annotations": scene / "gt" / "annotations.json"})
    conf = root / "conf.yaml"
    conf.write_text("pipeline: {fuse: {meshes: false}}\n")
    return B.batch_args(B.write_manifest(root / "collection.csv", rows), out, conf), out


@pytest.mark.slow
def test_batch_killed_after_its_first_statue_resumes_to_the_uninterrupted_collection(tmp_path, killer):
    """SIGKILL on the batch driver once its first statue is catalogued: its Dask workers
    die with it, and the rerun finishes the collection as an uninterrupted batch does."""
    import time

    import psutil

    B = _batch_fixtures()
    scenes = [B.render(tmp_path / f"s{seed}", seed, 8, 256, 192) for seed in (11, 12)]
    ref_args, ref = _collection(B, scenes, tmp_path / "ref")
    _complete(killer, ref_args)
    args, out = _collection(B, scenes, tmp_path / "killed")
    workers = []

    def first_done():
        if (out / "catalogue" / "statues" / "statue_0.parquet").exists():
            return True
        for p in psutil.Process().children():  # the driver, then its workers
            workers.extend(c for c in p.children(recursive=True) if c not in workers)
        return False
    _killed(killer, args, first_done)
    time.sleep(10)  # a nanny notices its parent is gone within seconds
    alive = [w for w in workers if w.is_running() and w.status() != psutil.STATUS_ZOMBIE]
    assert workers and not alive, f"workers of the killed batch still run: {alive}"
    _complete(killer, args)
    for i in range(len(scenes)):
        a, b = ref / "statues" / f"statue_{i}" / "model", out / "statues" / f"statue_{i}" / "model"
        assert (a / "points.ply").read_bytes() == (b / "points.ply").read_bytes(), f"statue_{i}"
        assert (a / "parts.csv").read_text() == (b / "parts.csv").read_text(), f"statue_{i}"
    assert sorted(p.name for p in (ref / "catalogue" / "parts").iterdir()) == \
        sorted(p.name for p in (out / "catalogue" / "parts").iterdir())
    assert killer.leftovers(out / "statues") == []
