"""Reruns of reconstruct on a finished workspace: other options or other photos are
refused in one line naming them (never the old model silently kept); --overwrite redoes;
a run killed before any step finished starts afresh."""
from __future__ import annotations

import shutil

import pytest
from click.testing import CliRunner

from heritage3d.cli import main as cli
from heritage3d.core.errors import ChangedOptions
from heritage3d.core.io import write_json
from heritage3d.core.workspace import Workspace
from heritage3d.reconstruct import main
from heritage3d.reconstruct.sfm import mapper as sfm
from heritage3d.testing.sfm import FAST_CLI

from .conftest import FAST



class Reached(Exception):
    """SfM was started (stood in for)."""


def _reached(*a, **k):
    raise Reached


def _one_line(res) -> str:
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1, res.output
    return lines[0]


def test_other_features_are_refused_naming_the_key_and_the_model_is_kept(ws_copy, sfm_scene, monkeypatch):
    """``reconstruct photos -w ws`` then ``... --features xfeat``: one line naming the
    changed key, the SIFT model untouched; the same command again is a skip."""
    model = (Workspace(ws_copy).sfm / "images.bin").read_bytes()
    monkeypatch.setattr(sfm, "run_sfm", _reached)
    args = ["-q", "reconstruct", str(sfm_scene / "images"), "-w", str(ws_copy), *FAST_CLI]
    line = _one_line(CliRunner().invoke(cli, [*args, "--features", "xfeat"]))
    assert line.startswith("error: reconstruct: ") and "features ('auto' -> 'xfeat')" in line
    assert "use --overwrite" in line
    assert (Workspace(ws_copy).sfm / "images.bin").read_bytes() == model
    res = CliRunner().invoke(cli, args)  # the same options: every step skipped, SfM not reached
    assert res.exit_code == 0 and "registered" in res.output, res.output


def test_another_photo_folder_is_refused(ws_copy, sfm_scene, tmp_path, monkeypatch):
    other = tmp_path / "photos"
    shutil.copytree(sfm_scene / "images", other)
    (other / "view_023.jpg").unlink()
    monkeypatch.setattr(sfm, "run_sfm", _reached)
    with pytest.raises(ChangedOptions, match=r"reconstruct: .* other options or inputs \(input photos\)"):
        main(FAST, other, ws_copy)
    with pytest.raises(Reached):  # --overwrite redoes
        main(FAST, other, ws_copy, overwrite=True)


@pytest.mark.parametrize("old", [None, {"sfm": {"seconds": 1.0}, "undistort": {"seconds": 1.0}}])
def test_an_output_without_a_record_is_refused(ws_copy, sfm_scene, old):
    """No stages.json, or an older heritage3d's (finished steps, no options)."""
    (Workspace(ws_copy).reconstruct_record).unlink()
    if old is not None:
        write_json(Workspace(ws_copy).reconstruct_record, old)
    with pytest.raises(ChangedOptions, match="exists and no record says how it was made"):
        main(FAST, sfm_scene / "images", ws_copy)


def test_a_workspace_recorded_by_testing_sfm_is_skipped(small_scene, tmp_path, monkeypatch):
    """A workspace made from ground truth (no reconstruct run) and recorded with
    ``testing.sfm.record_reconstruct`` counts as reconstructed from those photos."""
    from heritage3d.testing.sfm import record_reconstruct
    from heritage3d.testing.workspace import workspace_from_gt

    ws = workspace_from_gt(small_scene, tmp_path / "ws")
    record_reconstruct(ws, small_scene / "images")
    monkeypatch.setattr(sfm, "run_sfm", _reached)
    assert main({"num_threads": 1}, small_scene / "images", ws) == ws
    with pytest.raises(ChangedOptions, match=r"seed \(0 -> 1\)"):
        main({"seed": 1}, small_scene / "images", ws)


def test_a_run_killed_before_any_step_finished_starts_afresh(ws_copy, sfm_scene, monkeypatch):
    """The record is saved before SfM starts; with no step done it made nothing, so other
    options are no reason to refuse (the half-made files are cleared)."""
    write_json(Workspace(ws_copy).reconstruct_record, {"stage": "reconstruct", "config": FAST, "complete": False})
    monkeypatch.setattr(sfm, "run_sfm", _reached)
    with pytest.raises(Reached):
        main({**FAST, "features": "sift"}, sfm_scene / "images", ws_copy)
    assert not (Workspace(ws_copy).sfm).exists() and not (Workspace(ws_copy).dense).exists()
