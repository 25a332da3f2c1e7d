"""The CLI convention: options generated from the stage configs, --config files, -w,
-v/-vv/-q."""
from __future__ import annotations

import logging

import click
import cv2
import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from heritage3d import logger
from heritage3d.cli import main
from heritage3d.cli.options import _help, cli_fields, option_name

# commands whose options are not generated from a stage config: demo takes --config (run's
# options); catalogue, synth-preview, install-models and train-default have only paths
NO_CONFIG = {"catalogue", "demo", "synth-preview", "install-models", "train-default"}


def _commands():
    return sorted(main.commands.items())


def test_every_stage_command_has_its_config_and_one_option_per_field():
    configured = {name for name, cmd in _commands() if hasattr(cmd.callback, "config_class")}
    assert configured == set(main.commands) - NO_CONFIG
    checked = 0
    for name, cmd in _commands():
        cls = getattr(cmd.callback, "config_class", None)
        if cls is None:
            continue
        params = {opt: p for p in cmd.params if isinstance(p, click.Option) for opt in p.opts}
        assert "--config" in params, name
        help_text = CliRunner().invoke(main, [name, "--help"], terminal_width=200).output
        for prefix, f, _, _ in cli_fields(cls):
            if prefix + f.name in cmd.callback.config_exclude:
                continue
            opt = option_name(prefix, f)
            assert opt in params, f"{name}: no {opt} for {cls.__name__}.{f.name}"
            assert params[opt].help == _help(f) and f.metadata["doc"], f"{name} {opt}"
            assert opt in help_text, f"{name} --help lacks {opt}"
            checked += 1
    assert checked > 150


SYNTH_OPTIONS = ("--mode", "--views", "--statues", "--size", "--seed", "--handheld", "--blur-fraction",
                 "--moving-object", "--meshes", "--regions", "--scanned-fraction", "--mesh", "--exclude-mesh",
                 "--backgrounds", "--dr-materials", "--no-dr-materials", "--dr-lighting", "--no-dr-lighting",
                 "--dr-backgrounds", "--no-dr-backgrounds", "--dr-camera", "--no-dr-camera", "--dr-occluders",
                 "--no-dr-occluders", "--dr-fraction", "--bust-fraction", "--labels", "--overwrite", "--config")


def test_synth_options_are_generated_and_keep_their_names(tmp_path, monkeypatch):
    """synth's options come from SynthConfig (one per field, --size for width and height),
    under the names they had when they were written by hand; repeatable ones still repeat."""
    from heritage3d import synth

    opts = {o for p in main.commands["synth"].params if isinstance(p, click.Option) for o in (*p.opts, *p.secondary_opts)}
    assert set(SYNTH_OPTIONS) <= opts
    seen = {}
    monkeypatch.setattr(synth, "main", lambda conf, out, overwrite=False: seen.update(conf=conf) or out)
    r = CliRunner().invoke(main, ["synth", str(tmp_path / "o"), "--mode", "photos", "--size", "64x48",
                                  "--meshes", "a", "--meshes", "b,c", "--mesh", "x", "--no-dr-camera"])
    assert r.exit_code == 0, r.output
    conf = seen["conf"]
    assert (conf.width, conf.height, conf.views, conf.statues) == (64, 48, 4, 20)  # photos' defaults
    assert conf.meshes == ("a", "b", "c") and conf.only_meshes == ("x",) and conf.dr_camera is False
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({"mode": "video", "views": 30, "seed": 4}))
    r = CliRunner().invoke(main, ["synth", str(tmp_path / "o"), "--config", str(cfg), "--seed", "5"])
    assert r.exit_code == 0, r.output
    conf = seen["conf"]
    assert (conf.mode, conf.views, conf.seed, conf.width, conf.height) == ("video", 30, 5, 800, 600)


def test_every_command_with_options_takes_config():
    have = {name for name, cmd in _commands() if any("--config" in p.opts for p in cmd.params
                                                        if isinstance(p, click.Option))}
    assert have == set(main.commands) - {"catalogue", "synth-preview", "install-models", "train-default"}


@pytest.mark.parametrize("command", ["synth", "demo"])
def test_synth_and_demo_config_files_are_checked(command, tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("viewz: 3\n")
    r = CliRunner().invoke(main, [command, str(tmp_path / "o"), "--config", str(cfg)])
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1, r.output
    assert r.output.startswith(f"error: {cfg}: unknown") and "viewz" in r.output
    assert not (tmp_path / "o").exists()


def _args(tmp_path) -> dict[str, list[str]]:
    """Minimal valid arguments of each configured command (the config is read before anything runs)."""
    d, f = tmp_path / "d", tmp_path / "f.json"
    d.mkdir(exist_ok=True)
    f.write_text("{}")
    return {"frames": [str(d), "-o", str(tmp_path / "o")], "reconstruct": [str(d), "-w", str(d)],
            "train": [], "segment": [str(d), "--out", str(tmp_path / "o"), "--model", str(f)],
            "evaluate-seg": ["--images", str(d), "--annotations", str(f), "--model", str(f)],
            "fuse": ["-w", str(d)], "export": ["-w", str(d)], "evaluate": ["-w", str(d), "--gt", str(d)],
            "run": [str(d), "-w", str(tmp_path / "ws")], "adapt": ["-w", str(d), "--model", str(f), "--out", str(d)],
            "batch": [str(d), "-o", str(tmp_path / "o")], "texture": ["-w", str(d)], "view": ["-w", str(d)]}


@pytest.mark.parametrize("command", sorted(set(
    ["frames", "reconstruct", "train", "segment", "evaluate-seg", "fuse", "export", "evaluate", "run", "adapt",
     "batch", "texture", "view"])))
def test_a_misspelt_key_in_a_config_file_is_one_line_naming_file_and_key(command, tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({"thresold": 1}))
    r = CliRunner().invoke(main, [command, *_args(tmp_path)[command], "--config", str(cfg)])
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {cfg}: unknown option(s) thresold (known: "), r.output
    assert not (tmp_path / "o").exists() and not (tmp_path / "ws").exists()


def test_run_config_sections_and_command_line_precedence(tmp_path, monkeypatch):
    """A section per stage in run's --config; options on the command line win."""
    from heritage3d import pipeline

    seen = {}
    monkeypatch.setattr(pipeline, "run", lambda images, ws, conf=None, **kw: seen.update(conf.to_dict()) or _Stop())
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({"formats": ["ply"], "fuse": {"part_share": 0.2, "sides": "2d"},
                                   "reconstruct": {"num_neighbors": 5}}))
    (tmp_path / "img").mkdir()
    r = CliRunner().invoke(main, ["run", str(tmp_path / "img"), "-w", str(tmp_path / "ws"), "--config", str(cfg),
                                  "--fuse.part-share", "0.4", "--format", "ply,glb", "--fuse.no-meshes"])
    assert isinstance(r.exception, _Stop.Raised), r.output
    assert seen["formats"] == ["ply", "glb"] and seen["reconstruct"]["num_neighbors"] == 5
    assert seen["fuse"]["part_share"] == 0.4 and seen["fuse"]["sides"] == "2d" and seen["fuse"]["meshes"] is False
    cfg.write_text(yaml.safe_dump({"fuse": {"metod": "vote"}}))
    r = CliRunner().invoke(main, ["run", str(tmp_path / "img"), "-w", str(tmp_path / "ws"), "--config", str(cfg)])
    assert r.exit_code == 2 and r.output.strip() == (
        f"error: {cfg}: fuse: unknown option(s) metod (known: "
        + ", ".join([n for n in pipeline.FuseConfig.option_names() if n != "index"]
                    + pipeline.FuseConfig.flat_sections()[0][1].option_names()) + ")")


class _Stop:
    class Raised(Exception):
        pass

    def __init__(self):
        raise _Stop.Raised()


def test_workspace_is_w_everywhere_no_old_spellings(tmp_path):
    """-w/--workspace on every command with a workspace, the one spelling: export's old
    positional WORKSPACE (and adapt's) is refused."""
    for name in ("fuse", "export", "evaluate", "run", "adapt", "texture", "view", "reconstruct"):
        out = CliRunner().invoke(main, [name, "--help"]).output
        assert "-w, --workspace" in out, name
        assert "WORKSPACE" not in out.split("\n")[0] and " -o," not in out, name
    ws = tmp_path / "ws"
    ws.mkdir()
    r = CliRunner().invoke(main, ["export", "-w", str(ws)])
    assert r.exit_code == 2 and ("no indexed model" in r.output.lower() or "manifest" in r.output), r.output
    (tmp_path / "m.pth").write_bytes(b"")
    for args in (["export", str(ws)], ["adapt", str(ws), "--model", str(tmp_path / "m.pth"), "--out", str(tmp_path / "r")]):
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 2 and "unexpected extra argument" in r.output, r.output
    r = CliRunner().invoke(main, ["export"])
    assert r.exit_code == 2 and "Missing option '-w'" in r.output


@pytest.fixture
def photos(tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(6):
        cv2.imwrite(str(folder / f"p{i}.jpg"), rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    return folder


@pytest.mark.parametrize("flags, level", [([], logging.WARNING), (["-v"], logging.INFO),
                                          (["-vv"], logging.DEBUG), (["-q"], logging.ERROR)])
def test_verbosity_sets_the_package_logger_only(flags, level, photos, tmp_path):
    r = CliRunner().invoke(main, [*flags, "frames", str(photos), "-o", str(tmp_path / "sel"), "--count", "2",
                                  "--strategy", "nth"])
    assert r.exit_code == 0, r.output
    assert logger.level == level
    assert logging.getLogger().level == logging.WARNING  # libraries: warnings, whatever -v says
    assert ("capture: 2 of 6 frames selected" in r.output) == (level <= logging.INFO)
    assert ("score frames" in r.output) == (flags != ["-q"])  # -q hides the progress bars


def test_quiet_restores_progress_bars_afterwards(photos, tmp_path):
    from tqdm import tqdm

    CliRunner().invoke(main, ["-q", "frames", str(photos), "-o", str(tmp_path / "a"), "--count", "2"])
    assert not tqdm(range(3), disable=False).disable
