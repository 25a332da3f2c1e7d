"""SIGKILL in each stage of ``heritage3d run`` at a seeded random point inside it, then the
same command again: the result equals an uninterrupted run's (issue 30).

Every stage is driven through its command (``python -m heritage3d ...`` subprocesses,
``tests/conftest.py: killer``), so the tests hold whatever the stages' records look like
inside. The kill point is drawn once from a fixed seed: the k-th output file of the stage
to appear (k random), so the kill lands while the stage works, not before it starts.

- default run: ``prior`` (the segment stage of ``run`` without a trained segmenter) and
  ``export``, on the shared small scene's GT workspace;
- slow: ``reconstruct`` (killed in SfM, in dense stereo and in the depth filter, one
  workspace) and ``texture``.

``fuse`` (``tests/fuse/test_resume.py``), ``segment`` (``tests/segment/test_resume.py``),
``run`` as a whole (``tests/test_resume.py``) and ``batch`` (``tests/batch``) have
their own kill tests.
"""
from __future__ import annotations

import hashlib
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest

from heritage3d.core.io import read_json

SEED = 30  # the kill points: drawn once from this seed


def _kth(name: str, n: int) -> int:
    """The seeded kill point of test ``name``: after the k-th of ``n`` output files, 1 <= k < n."""
    digest = int(hashlib.sha256(name.encode()).hexdigest()[:8], 16)
    return int(np.random.default_rng([SEED, digest]).integers(1, n))


def _digests(root: Path, skip=()) -> dict[str, str]:
    """sha256 of every file under ``root`` by relative path (``skip``: names left out)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name not in skip}


def _killed(killer, argv, when) -> None:
    code = killer.kill(argv, when=when, timeout=900)
    assert code == -signal.SIGKILL, f"not killed while it worked (exit {code})"


def _rerun(killer, argv) -> None:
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
    drop = ("seconds",)
    ra, rb = read_json(a / "segments.json"), read_json(b / "segments.json")
    assert {k: v for k, v in ra.items() if k not in drop} == {k: v for k, v in rb.items() if k not in drop}


def test_prior_killed_while_it_writes_resumes_to_the_uninterrupted_output(small_scene, tmp_path, killer):
    ref, out = tmp_path / "ref", tmp_path / "prior"
    _rerun(killer, _prior_args(small_scene / "images", ref))
    found = len(list((ref / "probs").glob("*.npz")))
    assert found >= 2, "the prior found the figure in too few photos to kill it in between"
    k = _kth("prior", found)
    _killed(killer, _prior_args(small_scene / "images", out),
            lambda: len(list(tmp_path.glob(".prior.tmp-*/probs/*.npz"))) >= k)
    assert not out.exists(), "a killed prior left a folder under its final name"
    _rerun(killer, _prior_args(small_scene / "images", out))
    _same_segments(ref, out)
    assert killer.leftovers(tmp_path) == []


# ---- export ---------------------------------------------------------------------------------

EXPORT = ["--format", "ply,las,stl,glb"]


def test_export_killed_between_its_files_resumes_to_the_uninterrupted_files(fused, tmp_path, killer):
    ref, ws = tmp_path / "ref", tmp_path / "ws"
    for w in (ref, ws):
        shutil.copytree(fused, w)
    _rerun(killer, ["export", "-w", ref, *EXPORT])
    files = sorted((p for p in (ref / "exports").rglob("*") if p.is_file() and p.name != "export.json"),
                   key=lambda p: p.stat().st_mtime_ns)  # in the order export writes them
    assert len(files) >= 3, [p.name for p in files]
    k = _kth("export", len(files))
    first = [ws / p.relative_to(ref) for p in files[:k]]
    _killed(killer, ["export", "-w", ws, *EXPORT], lambda: all(p.exists() for p in first))
    _rerun(killer, ["export", "-w", ws, *EXPORT])
    assert _digests(ws / "exports", skip=("export.json",)) == _digests(ref / "exports", skip=("export.json",))
    assert killer.leftovers(ws) == [] and not (ws / ".heritage3d.core.lock").exists()
    # the rerun after the resume finds everything done and rewrites nothing
    before = {p: p.stat().st_mtime_ns for p in (ws / "exports").rglob("*") if p.is_file()}
    _rerun(killer, ["export", "-w", ws, *EXPORT])
    assert {p: p.stat().st_mtime_ns for p in (ws / "exports").rglob("*") if p.is_file()} == before
