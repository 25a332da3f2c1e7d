"""Export fixtures: the shared 12-view scene fused into an indexed model with its labels
propagated to the photos (views/, annotations.json), copied into a fresh workspace per test."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def fused_ws(small_scene, tmp_path_factory) -> Path:
    from heritage3d import fuse
    from heritage3d.testing.workspace import workspace_from_gt

    ws = workspace_from_gt(small_scene, tmp_path_factory.mktemp("export") / "ws")
    fuse.main({"method": "vote"}, ws, annotations=small_scene / "gt" / "annotations.json")
    return ws


@pytest.fixture
def ws(fused_ws, tmp_path) -> Path:
    """A copy of the fused workspace (dense/ and model/) to export into."""
    out = tmp_path / "ws"
    for d in ("dense", "model"):
        shutil.copytree(fused_ws / d, out / d)
    return out
