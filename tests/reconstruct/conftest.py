"""Fixtures of the reconstruct tests: one reconstruction of the session's small scene."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest

# Small enough for the test budget: fewer features, dense at half size.
FAST = {"max_num_features": 1024, "num_neighbors": 5, "best_k": 3, "filter_neighbors": 6,
        "dense_max_size": 280}


@pytest.fixture(scope="session")
def sfm_scene(tmp_path_factory) -> Path:
    """A 24-view 560x420 scene: SIFT needs this resolution and baseline on the synthetic
    statue (the shared 12-view 320x240 scene is too wide-baseline for SfM)."""
    from heritage3d.synth import SynthConfig, main

    out = tmp_path_factory.mktemp("sfm_scene") / "scene"
    return main(SynthConfig(views=24, width=560, height=420, seed=1, surface_points=20_000), out)


@pytest.fixture(scope="session")
def small_ws(sfm_scene, tmp_path_factory) -> Path:
    """``heritage3d.reconstruct.main`` run once on ``sfm_scene`` (about 1.5 min here)."""
    from heritage3d.reconstruct import main

    ws = tmp_path_factory.mktemp("reconstruct") / "ws"
    return main(FAST, sfm_scene / "images", ws)


@pytest.fixture
def ws_copy(small_ws, tmp_path) -> Path:
    """A private copy of the session workspace that a test may modify."""
    dst = tmp_path / "ws"
    shutil.copytree(small_ws, dst)
    return dst
