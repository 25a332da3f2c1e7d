"""Viewer fixtures: a small fused workspace (GT cameras, depth and masks of the shared
12-view scene) and a headless Chromium driven by selenium."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest

CHROMIUM, CHROMEDRIVER = Path("/usr/bin/chromium"), Path("/usr/bin/chromedriver")


def build_model_ws(scene: Path, ws: Path) -> Path:
    """``scene`` (heritage3d synth) -> workspace with dense/ and the indexed model (vote, meshes)."""
    from heritage3d import fuse
    from heritage3d.testing.workspace import workspace_from_gt

    workspace_from_gt(scene, ws)
    fuse.main({"method": "vote"}, ws, annotations=scene / "gt" / "annotations.json")
    return ws


@pytest.fixture(scope="session")
def model_ws(small_scene, tmp_path_factory) -> Path:
    return build_model_ws(small_scene, tmp_path_factory.mktemp("viewer") / "ws")


@pytest.fixture(scope="session")
def viewer_index(model_ws) -> Path:
    from heritage3d.viewer import main

    return main(None, model_ws)


@pytest.fixture(scope="session")
def browser(tmp_path_factory):
    """A headless Chromium (software WebGL) at 800x600 CSS px; skips when it is not installed
    (``make install`` installs it)."""
    if not CHROMIUM.exists() or not CHROMEDRIVER.exists() or not shutil.which(str(CHROMEDRIVER)):
        pytest.skip(f"{CHROMIUM} / {CHROMEDRIVER} not installed (make install installs chromium)")
    pytest.importorskip("selenium", reason="selenium is a dev dependency (make install)")
    from heritage3d.viewer.browser import open_browser

    driver = open_browser(tmp_path_factory.mktemp("chromium"), 800, 600)
    yield driver
    driver.quit()
