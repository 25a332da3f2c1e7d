"""Shared fixtures: small synthetic scenes rendered once per test session."""
from __future__ import annotations

import os
import sys
import types
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

# property tests: few, fixed examples so the default run keeps its time budget and never
# flakes (HYPOTHESIS_PROFILE=thorough for a longer random search)
settings.register_profile("ci", max_examples=20, deadline=None, derandomize=True, database=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
settings.register_profile("thorough", max_examples=500, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture(scope="session")
def small_scene(tmp_path_factory) -> Path:
    """A 12-view 320x240 scene (about 8 s to render)."""
    from heritage3d.synth import SynthConfig, main

    out = tmp_path_factory.mktemp("scene") / "scene"
    return main(SynthConfig(views=12, width=320, height=240, seed=3, surface_points=30_000), out)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not (SHARED / "data").is_dir():
        pytest.skip(f"test data folder {SHARED / 'data'} is absent")
    return SHARED / "data"


@pytest.fixture
def fake_reconstruct(monkeypatch, small_scene):
    """The reconstruct stage replaced by the GT workspace builder; records its calls."""
    from heritage3d.testing.workspace import workspace_from_gt

    calls = []

    def reconstruct(conf, images, workspace, overwrite=False):
        calls.append(conf)
        if not (workspace / "dense").exists() or overwrite:
            workspace_from_gt(small_scene, workspace, overwrite=overwrite)
        return workspace

    monkeypatch.setitem(sys.modules, "heritage3d.reconstruct", types.SimpleNamespace(main=reconstruct))
    return calls


@pytest.fixture
def one_line_error():
    """check(args, message, absent=()): ``heritage3d ARGS`` exits 2 printing one
    ``error: ...`` line containing ``message``, no traceback, and none of ``absent`` exists."""
    from click.testing import CliRunner

    from heritage3d.cli import main

    def check(args, message: str, absent=()):
        r = CliRunner().invoke(main, [str(a) for a in args])
        errors = [line for line in r.output.splitlines() if line.startswith("error: ")]
        assert r.exit_code == 2 and "Traceback" not in r.output, (r.output, r.exception)
        assert len(errors) == 1 and message in errors[0], r.output
        assert not [p for p in absent if Path(p).exists()], f"written after the error: {absent}"
        return errors[0]
    return check


@pytest.fixture
def same_model():
    """check(ws_a, ws_b): the two workspaces' indexed models are the same: points.ply
    byte for byte, the part table equal, except the mesh area within 5 % and the volume
    within 25 % (open3d's surface reconstruction is multi-threaded, so not bit-reproducible;
    a small part's volume moved 14 % between two runs on a loaded machine)."""
    import numpy as np

    from heritage3d.index import read_model

    def check(a: Path, b: Path):
        assert (a / "model" / "points.ply").read_bytes() == (b / "model" / "points.ply").read_bytes()
        pa, pb = read_model(a / "model").parts, read_model(b / "model").parts
        mesh = ["mesh_area", "mesh_volume"]
        assert pa.drop(columns=mesh).equals(pb.drop(columns=mesh))
        np.testing.assert_allclose(pa["mesh_area"].to_numpy(float), pb["mesh_area"].to_numpy(float), rtol=0.05)
        np.testing.assert_allclose(pa["mesh_volume"].to_numpy(float), pb["mesh_volume"].to_numpy(float), rtol=0.25)
    return check


@pytest.fixture(scope="session")
def killer():
    """kill(argv, delay_s, sig, when) -> returncode: run ``python -m heritage3d ARGV`` in a
    subprocess and send it ``sig`` after ``delay_s`` or once ``when()`` holds;
    run(argv) -> the CompletedProcess of an uninterrupted call; leftovers(root) -> the
    temporary files of killed writers under root."""
    import signal
    import subprocess
    import time

    import heritage3d

    env = {**os.environ, "PYTHONPATH": str(Path(heritage3d.__file__).resolve().parents[1]), "OMP_NUM_THREADS": "1"}

    class Killer:
        @staticmethod
        def run(argv, timeout=900):
            return subprocess.run([sys.executable, "-m", "heritage3d", *map(str, argv)], env=env,
                                  capture_output=True, text=True, timeout=timeout)

        @staticmethod
        def kill(argv, delay_s: float = 0.0, sig=signal.SIGKILL, when=None, timeout: float = 600) -> int:
            """Send ``sig`` ``delay_s`` after the start, or after ``when()`` first holds (polled
            every 10 ms); returns the process's exit code (negative: the signal)."""
            p = subprocess.Popen([sys.executable, "-m", "heritage3d", *map(str, argv)], env=env,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            t0 = time.monotonic()
            while p.poll() is None and time.monotonic() - t0 < timeout:
                if (when() if when is not None else time.monotonic() - t0 >= delay_s):
                    p.send_signal(sig)
                    break
                time.sleep(0.01)
            p.communicate(timeout=timeout)
            return p.returncode

        @staticmethod
        def leftovers(root: Path) -> list[Path]:
            """Temporary files and folders of killed writers under ``root``."""
            return sorted(p for p in Path(root).rglob("*") if ".tmp" in p.name)

    return Killer
