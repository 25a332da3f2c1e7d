import subprocess
import sys

from click.testing import CliRunner

from heritage3d.cli import main


def _declared_commands() -> dict:
    """name -> click command, from every heritage3d.cli module's COMMANDS list (what the
    group is supposed to register), found without asking the group."""
    import importlib
    import pkgutil

    import heritage3d.cli as pkg

    out = {}
    for info in pkgutil.iter_modules(pkg.__path__):
        for cmd in getattr(importlib.import_module(f"heritage3d.cli.{info.name}"), "COMMANDS", []):
            out[cmd.name] = cmd
    return out


def test_help_lists_every_declared_command_with_its_summary():
    declared = _declared_commands()
    assert {"synth", "reconstruct", "segment", "train", "fuse", "export", "evaluate", "run", "demo"} <= set(declared)
    r = CliRunner().invoke(main, ["--help"], terminal_width=200)
    assert r.exit_code == 0
    listed = {}
    section = r.output.split("Commands:", 1)[1]
    for line in section.splitlines():
        if line.startswith("  ") and line.strip():
            name, _, summary = line.strip().partition(" ")
            listed[name] = summary.strip()
    assert set(listed) == set(declared)
    for name, cmd in declared.items():
        assert listed[name] == cmd.get_short_help_str(200), name


def test_each_command_help_runs_and_names_the_command():
    for name in _declared_commands():
        r = CliRunner().invoke(main, [name, "--help"], terminal_width=200)
        assert r.exit_code == 0, (name, r.output)
        assert r.output.startswith(f"Usage: main {name} ") or r.output.startswith(f"Usage: heritage3d {name} "), \
            r.output.splitlines()[0]


def test_expected_errors_are_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "heritage3d", "synth", str(tmp_path / "o"), "--views", "1"],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == ["error: synth: views must be at least 2 for a scene, got 1"]
    r = subprocess.run([sys.executable, "-m", "heritage3d", "synth", str(tmp_path / "o"), "--size", "0x0"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "--size" in r.stderr
    assert not (tmp_path / "o").exists()
