"""Fusion fixtures: a GT workspace of the shared small scene and its fused models."""
from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def gt_ws(small_scene, tmp_path_factory) -> Path:
    from heritage3d.testing.workspace import workspace_from_gt

    return workspace_from_gt(small_scene, tmp_path_factory.mktemp("fuse") / "ws")


def _fused(gt_ws, small_scene, tmp_path_factory, method: str) -> Path:
    import shutil

    from heritage3d import fuse

    ws = tmp_path_factory.mktemp(f"fuse_{method}") / "ws"
    shutil.copytree(gt_ws / "dense", ws / "dense")
    fuse.main({"method": method}, ws, annotations=small_scene / "gt" / "annotations.json")
    return ws


@pytest.fixture(scope="session")
def vote_ws(gt_ws, small_scene, tmp_path_factory) -> Path:
    """Workspace fused by `vote` from the GT annotations (model with meshes)."""
    return _fused(gt_ws, small_scene, tmp_path_factory, "vote")
