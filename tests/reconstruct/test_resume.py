"""Completed steps are skipped on a rerun with the same options and photos; a killed run
resumes; overwrite redoes them."""
from __future__ import annotations

import pytest

from heritage3d.core.io import read_json, write_json
from heritage3d.core.workspace import Workspace
from heritage3d.reconstruct import STAGES, main
from heritage3d.reconstruct.dense import mvs
from heritage3d.reconstruct.sfm import mapper as sfm

from .conftest import FAST


def _boom(*a, **k):
    raise AssertionError("a completed stage was run again")


def test_complete_workspace_is_skipped(ws_copy, sfm_scene, monkeypatch):
    monkeypatch.setattr(sfm, "run_sfm", _boom)
    monkeypatch.setattr(mvs, "run_dense", _boom)
    before = read_json(Workspace(ws_copy).reconstruct_record)
    assert all(s in before for s in STAGES) and before["complete"]
    main({**FAST, "num_threads": 1}, sfm_scene / "images", ws_copy)  # threads change how fast, not what
    assert read_json(Workspace(ws_copy).reconstruct_record) == before


def test_interrupted_filter_resumes_without_redoing_sfm_or_dense(ws_copy, sfm_scene, monkeypatch):
    state = read_json(Workspace(ws_copy).reconstruct_record)
    for stage in ("filter", "report"):
        state.pop(stage)
    write_json(Workspace(ws_copy).reconstruct_record, state)
    geo = sorted((Workspace(ws_copy).stereo / "depth_maps").glob("*.geometric.bin"))
    geo[0].unlink()
    monkeypatch.setattr(sfm, "run_sfm", _boom)
    monkeypatch.setattr(mvs, "run_dense", _boom)
    main(FAST, sfm_scene / "images", ws_copy)
    after = read_json(Workspace(ws_copy).reconstruct_record)
    assert all(s in after for s in STAGES) and after["sfm"] == state["sfm"] and after["complete"]
    assert geo[0].exists() and (Workspace(ws_copy).sfm_report).exists()


def test_dense_resumes_per_view(ws_copy, sfm_scene, monkeypatch):
    state = read_json(Workspace(ws_copy).reconstruct_record)
    for stage in ("dense", "filter", "report"):
        state.pop(stage)
    write_json(Workspace(ws_copy).reconstruct_record, state)
    raw = sorted((Workspace(ws_copy).stereo / "depth_maps").glob("*.photometric.bin"))
    raw[0].unlink()
    computed = []
    real = mvs.estimate_view  # once per view (a view's statue windows are swept one by one)
    monkeypatch.setattr(mvs, "estimate_view", lambda ref, *a, **k: computed.append(ref) or real(ref, *a, **k))
    monkeypatch.setattr(sfm, "run_sfm", _boom)
    main(FAST, sfm_scene / "images", ws_copy)
    assert len(computed) == 1 and raw[0].exists()


def test_overwrite_redoes(ws_copy, sfm_scene, monkeypatch):
    monkeypatch.setattr(sfm, "run_sfm", _boom)
    with pytest.raises(AssertionError, match="run again"):
        main(FAST, sfm_scene / "images", ws_copy, overwrite=True)
