"""Fixtures of the batch tests: tiny synthetic collections.

Two kinds of statue:
- ``seeded``: a small render whose workspace is pre-completed up to reconstruct from
  its exact GT cameras and depth (``workspace_from_gt`` plus a complete
  ``report/stages.json``), so the batch's reconstruct task is the pipeline's own
  "already complete, skipped" path and fuse / export / catalogue run for real. Seconds
  per statue: this is what fits the default test run.
- ``real``: 24 views at 560x420 (slow tests): the smallest ring scene that pycolmap
  reconstructs reliably here (12 and 16 views at 320x240, 16 at 480x360 and 24 at
  400x300 registered 0-4 views; 24 at 560x420 registered 23/24).
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

# reconstruct settings for the slow real-pipeline collection (as tests/reconstruct's FAST)
FAST = {"max_num_features": 1024, "num_neighbors": 4, "best_k": 3, "filter_neighbors": 5, "dense_max_size": 200}


def render(out: Path, seed: int, views: int, width: int, height: int) -> Path:
    from heritage3d.synth import SynthConfig, main
    return main(SynthConfig(views=views, width=width, height=height, seed=seed, surface_points=5000), out)


def seed_workspace(scene: Path, ws: Path) -> Path:
    """``ws`` with reconstruct complete, from the scene's exact cameras and depth."""
    from heritage3d.testing.sfm import record_reconstruct
    from heritage3d.testing.workspace import workspace_from_gt

    workspace_from_gt(scene, ws)
    record_reconstruct(ws, scene / "images")
    return ws


def broken_statue(scene: Path, folder: Path) -> Path:
    """A photo folder of only 2 of the scene's photos: SfM cannot register it."""
    folder.mkdir(parents=True)
    for p in sorted((scene / "images").iterdir())[:2]:
        shutil.copy(p, folder / p.name)
    return folder


def write_manifest(path: Path, rows: list[dict]) -> Path:
    import pandas as pd
    pd.DataFrame(rows).to_csv(path, index=False)
    return path


@pytest.fixture(scope="session")
def tiny_scenes(tmp_path_factory) -> list[Path]:
    """Three 8-view 256x192 statues (seeds 11-13)."""
    root = tmp_path_factory.mktemp("batch_scenes")
    return [render(root / f"s{seed}", seed, 8, 256, 192) for seed in (11, 12, 13)]


def heritage3d_cli(*args, log: Path | None = None, **kw) -> subprocess.Popen:
    """The console script in a subprocess (so that SIGTERM hits a real batch process), its
    output piped, or into the file ``log`` for a caller that polls instead of reading (a
    full pipe would block the batch: COLMAP logs much)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    stdout = open(log, "w") if log is not None else subprocess.PIPE
    try:
        return subprocess.Popen([sys.executable, "-m", "heritage3d", *map(str, args)], env=env,
                                stdout=stdout, stderr=subprocess.STDOUT, text=True, **kw)
    finally:
        if log is not None:
            stdout.close()  # the child holds its own copy


def mtimes(folder: Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in sorted(folder.rglob("*")) if p.is_file()}


def batch_args(manifest: Path, out: Path, conf: Path, *extra) -> list:
    return ["batch", manifest, "-o", out, "--workers", 2, "--threads", 1, "--format", "ply", "--config", conf, *extra]


def kill_after_first_and_restart(args: list, out: Path, first_id: str, timeout: float = 240):
    """Start the batch, SIGTERM it once ``first_id`` is in the catalogue, snapshot the
    mtimes of what is finished, run the batch again to the end. Returns
    ((rc, output) of both runs, snapshot)."""
    log = out.parent / f"{out.name}.first.log"
    first = heritage3d_cli(*args, log=log)
    done = out / "catalogue" / "statues" / f"{first_id}.parquet"
    deadline = time.time() + timeout
    while not done.exists() and first.poll() is None and time.time() < deadline:
        time.sleep(0.2)
    assert done.exists(), log.read_text()[-3000:]
    first.send_signal(signal.SIGTERM)
    first.wait(timeout=120)
    first_out = log.read_text()
    snap = {"first": mtimes(out / "statues" / first_id),
            "catalogue": {t: (out / "catalogue" / t / f"{first_id}.parquet").stat().st_mtime_ns
                          for t in ("statues", "parts", "views")},
            # every stage output complete at the kill: the restart must not rewrite it
            "models": {p: p.stat().st_mtime_ns for p in out.glob("statues/*/model/manifest.json")},
            "stages": {p: p.read_text() for p in out.glob("statues/*/report/stages.json")}}
    second = heritage3d_cli(*args)
    second_out = second.communicate(timeout=timeout * 2)[0]
    return (first.returncode, first_out), (second.returncode, second_out), snap


def check_resumed(first, second, snap: dict, out: Path, first_id: str) -> None:
    """The killed run printed its dashboard and died; the restart finished without
    rewriting the first statue's files or any model that was complete at the kill."""
    rc, text = first
    assert rc != 0  # killed
    assert "dashboard: http" in text
    rc, text = second
    assert rc == 0, text[-3000:]
    assert mtimes(out / "statues" / first_id) == snap["first"]
    for t, stamp in snap["catalogue"].items():
        assert (out / "catalogue" / t / f"{first_id}.parquet").stat().st_mtime_ns == stamp
    for path, stamp in snap["models"].items():
        assert path.stat().st_mtime_ns == stamp, f"{path} was redone"
    for path, text in snap["stages"].items():  # reconstruct steps done at the kill keep their record
        before, after = json.loads(text), json.loads(path.read_text())
        steps = {k: v for k, v in before.items() if isinstance(v, dict) and "seconds" in v}  # sfm, dense, ...
        assert all(after.get(k) == v for k, v in steps.items()), f"{path}: a finished step was redone"
