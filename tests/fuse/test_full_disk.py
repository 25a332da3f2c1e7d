"""A full disk while fuse writes the model: one line, and no model under its final name;
with a small real tmpfs (where this machine lets us mount one) and with a write wrapper
that raises ENOSPC at each of the model's writes in turn."""
from __future__ import annotations

import errno
import os
import shutil
import subprocess

import pytest

import heritage3d.index as index


def _du(path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


@pytest.mark.parametrize("nth", [0, 3])
def test_enospc_at_the_nth_write_leaves_no_model(nth, gt_ws, small_scene, tmp_path, monkeypatch, one_line_error):
    ws = tmp_path / "ws"
    shutil.copytree(gt_ws / "dense", ws / "dense")
    calls = []

    def full(real):
        def write(path, *a, **k):
            calls.append(path)
            if len(calls) > nth:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
            return real(path, *a, **k)
        return write

    monkeypatch.setattr(index, "write_ply", full(index.write_ply))
    monkeypatch.setattr(index, "write_json", full(index.write_json))
    one_line_error(["fuse", "-w", ws, "--annotations", small_scene / "gt" / "annotations.json", "--no-meshes",
                    "--no-views"], "No space left on device (free space or fix the folder's permissions, then rerun)",
                   absent=[ws / "model", ws / ".heritage3d.lock"])
    assert [p for p in ws.iterdir() if p.name != "dense"] == []  # no temporary folder left either


@pytest.fixture
def tmpfs(tmp_path):
    """mount(size_bytes) -> a fresh tmpfs of that size under tmp_path (skips without privilege)."""
    mounted = []

    def mount(size: int):
        point = tmp_path / f"fs{len(mounted)}"
        point.mkdir()
        if subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(point)],
                          capture_output=True).returncode != 0:
            pytest.skip("cannot mount a tmpfs here (no privilege)")
        mounted.append(point)
        return point
    yield mount
    for point in mounted:
        subprocess.run(["umount", "--lazy", str(point)], check=True)


@pytest.mark.slow
def test_a_really_full_disk_gives_one_line_or_a_complete_model(gt_ws, small_scene, tmp_path, tmpfs, one_line_error):
    """A tmpfs holding the workspace's inputs and 0-100 % more room than the model needs:
    each run either fails in one line leaving no model, or writes it whole."""
    from click.testing import CliRunner

    from heritage3d.cli import main
    from heritage3d.index import read_model

    ref = tmp_path / "ref"
    shutil.copytree(gt_ws / "dense", ref / "dense")
    args = ["--annotations", str(small_scene / "gt" / "annotations.json"), "--no-views"]
    assert CliRunner().invoke(main, ["fuse", "-w", str(ref), *args]).exit_code == 0
    need, model = _du(ref / "dense"), _du(ref / "model")
    outcomes = []
    for share in (0.0, 0.3, 0.7, 2.0):
        ws = tmpfs(need + 64 * 4096 + int(share * model)) / "ws"  # inodes and block rounding
        shutil.copytree(gt_ws / "dense", ws / "dense")
        r = CliRunner().invoke(main, ["fuse", "-w", str(ws), *args])
        if r.exit_code == 0:
            assert len(read_model(ws / "model").points["x"]) == read_model(ref / "model").manifest["points"]
            outcomes.append("complete")
        else:
            one_line_error(["fuse", "-w", ws, *args], "No space left on device", absent=[ws / "model"])
            assert sorted(p.name for p in ws.iterdir()) == ["dense"]
            outcomes.append("refused")
    assert outcomes[0] == "refused" and outcomes[-1] == "complete", outcomes
