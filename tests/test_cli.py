import subprocess
import sys

from click.testing import CliRunner

from heritage3d.cli import main


def test_help_lists_commands():
    out = CliRunner().invoke(main, ["--help"]).output
    assert "synth" in out


def test_expected_errors_are_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "heritage3d", "synth", str(tmp_path / "o"), "--views", "1"],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == ["error: --views must be at least 2 for a scene, got 1"]
    r = subprocess.run([sys.executable, "-m", "heritage3d", "synth", str(tmp_path / "o"), "--size", "0x0"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "--size" in r.stderr
    assert not (tmp_path / "o").exists()
