"""One workspace, one writer (``heritage3d.core.lock``): a second command is refused naming
the holder, stale locks are taken over, two concurrent ``fuse`` calls leave one intact model."""
from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

import heritage3d
from heritage3d.core.errors import InputError
from heritage3d.core.lock import LOCK_NAME, WorkspaceBusy, holder, workspace_lock

ROOT = Path(heritage3d.__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}

_HOLD = """
import sys, time
from heritage3d.core.lock import workspace_lock
with workspace_lock(sys.argv[1], "fuse"):
    print("held", flush=True)
    time.sleep(60)
"""


@pytest.fixture
def held(tmp_path):
    """A workspace whose lock another (live) process holds: (workspace, that process)."""
    ws = tmp_path / "ws"
    ws.mkdir()
    p = subprocess.Popen([sys.executable, "-c", _HOLD, str(ws)], env=ENV, stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "held"
    yield ws, p
    p.kill()
    p.wait()


def test_a_second_writer_is_refused_naming_the_holder(held):
    ws, p = held
    with pytest.raises(WorkspaceBusy, match=rf"in use by `heritage3d fuse` \(pid {p.pid} on "
                                            rf"{socket.gethostname()}, since .*\); wait for it") as exc:
        with workspace_lock(ws, "export"):
            pass
    assert "\n" not in str(exc.value) and isinstance(exc.value, InputError)
    assert holder(ws)["pid"] == p.pid  # the holder's record is untouched


def test_the_cli_refuses_a_workspace_in_use(held, one_line_error):
    ws, p = held
    one_line_error(["export", "-w", ws, "--format", "ply"], f"in use by `heritage3d fuse` (pid {p.pid}",
                   absent=[ws / "exports"])


def test_a_lock_left_by_a_killed_process_is_taken_over(tmp_path, caplog):
    ws = tmp_path / "ws"
    ws.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (ws / LOCK_NAME).write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname(), "command": "fuse",
                                            "started": time.time()}))
    with workspace_lock(ws, "export"):
        assert holder(ws)["pid"] == os.getpid() and holder(ws)["command"] == "export"
    assert f"taking over the lock of `heritage3d fuse` (pid {dead.pid}" in caplog.text
    assert not (ws / LOCK_NAME).exists()


def test_a_lock_file_of_another_host_is_refused_and_kept(tmp_path):
    ws = tmp_path / "ws"
    ws.mkdir()
    record = {"pid": 1, "host": "elsewhere.example", "command": "run", "started": 0}
    (ws / LOCK_NAME).write_text(json.dumps(record))
    with pytest.raises(WorkspaceBusy, match=rf"{LOCK_NAME} was written by `heritage3d run` \(pid 1 on "
                                            r"elsewhere.example.*another host; remove it"):
        with workspace_lock(ws, "fuse"):
            pass
    assert json.loads((ws / LOCK_NAME).read_text()) == record


def test_reentrant_in_one_thread_and_a_new_empty_workspace_is_removed(tmp_path):
    ws = tmp_path / "new" / "ws"
    with workspace_lock(ws, "run"):
        with workspace_lock(ws, "run"):  # run's stages
            assert holder(ws)["command"] == "run"
        assert (ws / LOCK_NAME).exists()
        (ws / "report").mkdir()
    assert not ws.exists()  # nothing but an empty folder was written
    with workspace_lock(ws, "run"):
        (ws / "report").mkdir(parents=True)
        (ws / "report" / "x.json").write_text("{}")
    assert (ws / "report" / "x.json").exists() and not (ws / LOCK_NAME).exists()


def _fuse(ws, scene):
    return subprocess.Popen([sys.executable, "-m", "heritage3d", "fuse", "-w", str(ws), "--annotations",
                             str(scene / "gt" / "annotations.json"), "--no-views"],
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_two_concurrent_fuse_calls_one_proceeds_one_is_refused(tmp_path, small_scene, same_model):
    from heritage3d.testing.workspace import workspace_from_gt

    ws = workspace_from_gt(small_scene, tmp_path / "ws")
    first = _fuse(ws, small_scene)
    t0 = time.monotonic()
    while not (ws / LOCK_NAME).exists():
        assert first.poll() is None and time.monotonic() - t0 < 60, first.communicate()
        time.sleep(0.05)
    second = _fuse(ws, small_scene)
    out2, err2 = second.communicate(timeout=120)
    assert first.poll() is None, "the first finished before the second was refused: no overlap tested"
    out1, err1 = first.communicate(timeout=300)
    assert first.returncode == 0, err1
    assert second.returncode == 2 and "Traceback" not in err2, err2
    lines = err2.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and f"in use by `heritage3d fuse` (pid {first.pid}" \
        in lines[0], err2
    # the model is intact: complete, readable, and the same as one fused alone
    alone = tmp_path / "alone"
    shutil.copytree(ws / "dense", alone / "dense")
    assert _fuse(alone, small_scene).wait(timeout=300) == 0
    same_model(ws, alone)
    assert not (ws / LOCK_NAME).exists()


_POOL = """
import multiprocessing as mp, os, sys, time
from concurrent.futures import ProcessPoolExecutor
from heritage3d.core.lock import die_with_parent
def work(_):
    time.sleep(60)
if __name__ == "__main__":
    init = die_with_parent if sys.argv[1] == "1" else None
    with ProcessPoolExecutor(2, mp_context=mp.get_context("spawn"), initializer=init) as pool:
        [pool.submit(work, i) for i in range(2)]
        time.sleep(3)
        print(" ".join(str(p.pid) for p in pool._processes.values()), flush=True)
        time.sleep(60)
"""


def _alive_workers(script, flag):
    p = subprocess.Popen([sys.executable, str(script), flag], env=ENV, stdout=subprocess.PIPE, text=True)
    pids = [int(x) for x in p.stdout.readline().split()]
    p.kill()
    p.wait()
    time.sleep(1.0)
    alive = [q for q in pids if Path(f"/proc/{q}").exists() and "State:\tZ" not in Path(f"/proc/{q}/status").read_text()]
    for q in alive:
        os.kill(q, 9)
    return pids, alive


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_pool_workers_die_with_a_sigkilled_command(tmp_path):
    """A SIGKILLed command's worker processes (dense stereo's pool) die with it instead of
    writing on into a workspace whose lock is gone; without the initializer they live on."""
    script = tmp_path / "pool.py"
    script.write_text(_POOL)
    pids, alive = _alive_workers(script, "0")
    assert len(pids) == 2 and alive == pids  # the hazard is real
    pids, alive = _alive_workers(script, "1")
    assert len(pids) == 2 and alive == []
