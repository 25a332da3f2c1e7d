"""Bad inputs of the commands after fuse and of ``run``, one row each: the one-line error
and no output written (docs/reliability.md lists every case, with fuse's, segment's and
reconstruct's in their packages' test_bad_inputs.py)."""
from __future__ import annotations

import contextlib
import os
import shutil
import subprocess

import pytest

from heritage3d.core.io import read_json, write_json


@pytest.fixture(scope="module")
def model_ws(small_scene, tmp_path_factory):
    """The small scene's GT workspace fused from its GT masks (no meshes, no views)."""
    from heritage3d import fuse
    from heritage3d.testing.workspace import workspace_from_gt

    ws = workspace_from_gt(small_scene, tmp_path_factory.mktemp("bad") / "ws")
    fuse.main({"meshes": False, "views": False}, ws, annotations=small_scene / "gt" / "annotations.json")
    return ws


def _older(ws):
    man = read_json(ws / "model" / "manifest.json")
    write_json(ws / "model" / "manifest.json", {k: v for k, v in man.items() if k not in ("voxel_size", "software")}
               | {"software": {"heritage3d": "0.0.9"}})
    (ws / "model" / "parts.csv").unlink()


def _no_model(ws):
    shutil.rmtree(ws / "model")


def _truncated_checkpoint(t):
    """A torch checkpoint cut in half (a full disk, a killed copy)."""
    import torch

    p = t / "model.pth"
    torch.save({"model": {"w": torch.zeros(1000)}}, p)
    p.write_bytes(p.read_bytes()[:p.stat().st_size // 2])
    return p


# id: (change to a copy of the fused workspace, command line (after the command), its output, the error)
CASES = {
    "export_without_a_model": (_no_model, ["export", "--format", "ply"], "exports", "no indexed model (run fuse first)"),
    "texture_without_a_model": (_no_model, ["texture"], "exports", "no indexed model (run fuse first)"),
    "view_without_a_model": (_no_model, ["view"], "viewer", "no indexed model in the workspace (run fuse first)"),
    "export_of_a_model_from_an_older_version": (
        _older, ["export", "--format", "ply"], "exports",
        "made by heritage3d 0.0.9 (no voxel_size, parts.csv); rerun fuse with --overwrite"),
    "export_of_a_model_without_its_points": (
        lambda ws: (ws / "model" / "points.ply").unlink(), ["export", "--format", "ply"], "exports",
        "(no points.ply); rerun fuse with --overwrite"),
    "export_of_an_unknown_part": (None, ["export", "--format", "ply", "--parts", "tail"], "exports",
                                  "tail"),
}


def _copy(model_ws, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(model_ws, ws)
    return ws


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_gives_one_line_and_no_output(case, model_ws, tmp_path, one_line_error):
    change, args, output, message = CASES[case]
    ws = _copy(model_ws, tmp_path)
    if change:
        change(ws)
    one_line_error([args[0], "-w", ws, *args[1:]], message, absent=[ws / output, ws / ".heritage3d.lock"])


def test_run_with_a_model_and_annotations(small_scene, tmp_path, one_line_error):
    one_line_error(["run", small_scene / "images", "-w", tmp_path / "ws", "--model", _truncated_checkpoint(tmp_path),
                    "--annotations", small_scene / "gt" / "annotations.json"],
                   "give --model or --annotations, not both", absent=[tmp_path / "ws"])


def test_run_with_a_truncated_checkpoint(small_scene, tmp_path, one_line_error):
    one_line_error(["run", small_scene / "images", "-w", tmp_path / "ws", "--model", _truncated_checkpoint(tmp_path)],
                   "model.pth: not a torch checkpoint", absent=[tmp_path / "ws"])


def test_run_on_identical_photos(small_scene, tmp_path, one_line_error):
    photos = tmp_path / "photos"
    photos.mkdir()
    first = sorted((small_scene / "images").iterdir())[0]
    for i in range(5):
        shutil.copy(first, photos / f"copy_{i}.jpg")
    one_line_error(["run", photos, "-w", tmp_path / "ws", "--annotations", small_scene / "gt" / "annotations.json"],
                   "identical photos have no baseline", absent=[tmp_path / "ws"])


@contextlib.contextmanager
def _read_only(path):
    """``path`` read-only for this process: a read-only bind mount as root (permission bits
    do not stop root), chmod otherwise; skips where neither is possible."""
    if os.geteuid() != 0:
        os.chmod(path, 0o555)
        try:
            yield
        finally:
            os.chmod(path, 0o755)
        return
    if subprocess.run(["mount", "--bind", str(path), str(path)], capture_output=True).returncode != 0:
        pytest.skip("cannot bind-mount here (no privilege) to make a read-only workspace")
    try:
        if subprocess.run(["mount", "-o", "remount,ro,bind", str(path)], capture_output=True).returncode != 0:
            pytest.skip("cannot remount read-only here")
        yield
    finally:
        subprocess.run(["umount", str(path)], check=True)


@pytest.mark.parametrize("command", ["export", "fuse"])
def test_read_only_workspace(command, model_ws, small_scene, tmp_path, one_line_error):
    ws = _copy(model_ws, tmp_path)
    if command == "fuse":
        shutil.rmtree(ws / "model")
    args = ["--format", "ply"] if command == "export" else ["--annotations", small_scene / "gt" / "annotations.json"]
    with _read_only(ws):
        one_line_error([command, "-w", ws, *args], f"{ws}: workspace is not writable (Read-only file system)",
                       absent=[ws / ("exports" if command == "export" else "model"), ws / ".heritage3d.lock"])
