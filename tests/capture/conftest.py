"""A short synthetic statue video rendered once per session (about 10 s)."""
from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def small_video(tmp_path_factory) -> Path:
    """40 frames at 200x150 with 20 % blurred frames, a visitor and one out-of-frame jerk."""
    from heritage3d.synth import SynthConfig, main

    out = tmp_path_factory.mktemp("video") / "video"
    return main(SynthConfig(mode="video", views=40, width=200, height=150, seed=1, blur_fraction=0.2,
                            moving_object=True, surface_points=20_000), out)
