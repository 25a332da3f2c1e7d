"""Anatomy fixtures: the small scene's GT workspace fused from GT masks (with views)."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def anatomy_gt_ws(small_scene, tmp_path_factory) -> Path:
    from heritage3d.testing.workspace import workspace_from_gt

    return workspace_from_gt(small_scene, tmp_path_factory.mktemp("anatomy") / "gt_ws")


def copy_ws(src: Path, dst: Path) -> Path:
    shutil.copytree(src / "dense", dst / "dense")
    return dst


@pytest.fixture(scope="session")
def fused_ws(anatomy_gt_ws, small_scene, tmp_path_factory) -> Path:
    """Fused by vote from the GT annotations, sides in 3D, labels propagated to the views."""
    from heritage3d import fuse

    ws = copy_ws(anatomy_gt_ws, tmp_path_factory.mktemp("anatomy_fused") / "ws")
    fuse.main({"meshes": False}, ws, annotations=small_scene / "gt" / "annotations.json")
    return ws


@pytest.fixture(scope="session")
def yaw_deg(small_scene) -> float:
    from heritage3d.core.io import read_json

    return float(read_json(small_scene / "gt" / "scene.json")["scenes"][0]["statue"]["yaw_deg"])


@pytest.fixture(scope="session")
def small_handheld_fused(tmp_path_factory) -> Path:
    """A 12-view 320x240 hand-held capture (roll, pointing and distance jitter), fused."""
    from heritage3d import fuse
    from heritage3d.synth import SynthConfig, main
    from heritage3d.testing.workspace import workspace_from_gt

    root = tmp_path_factory.mktemp("handheld")
    scene = main(SynthConfig(views=12, width=320, height=240, seed=5, handheld=True, surface_points=20_000),
                 root / "scene")
    ws = workspace_from_gt(scene, root / "ws")
    fuse.main({"meshes": False, "views": False}, ws, annotations=scene / "gt" / "annotations.json")
    return ws


@pytest.fixture(scope="session")
def small_handheld_yaw(small_handheld_fused) -> float:
    from heritage3d.core.io import read_json

    scene = small_handheld_fused.parent / "scene"
    return float(read_json(scene / "gt" / "scene.json")["scenes"][0]["statue"]["yaw_deg"])
