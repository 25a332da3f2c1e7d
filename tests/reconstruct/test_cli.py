"""The command reports bad input as one line and exit status 2."""
from __future__ import annotations

from click.testing import CliRunner

from heritage3d.cli import main


def test_empty_folder_one_line_error(tmp_path):
    (tmp_path / "imgs").mkdir()
    res = CliRunner().invoke(main, ["-q", "reconstruct", str(tmp_path / "imgs"), "-w", str(tmp_path / "ws")])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and "no image files" in lines[0]
    assert not (tmp_path / "ws").exists()


def test_help_lists_options():
    res = CliRunner().invoke(main, ["reconstruct", "--help"])
    assert res.exit_code == 0
    for opt in ("--max-size", "--mask-dir", "--matcher", "--mapper", "--stereo", "--device", "--overwrite"):
        assert opt in res.output


def _seen_conf(tmp_path, monkeypatch, *args) -> dict:
    """The config the command hands the stage for these options (the stage stood in for)."""
    import heritage3d.reconstruct as rec

    seen = []

    def fake_main(conf, images, ws, overwrite=False):
        seen.append(rec.ReconstructConfig.from_dict(conf))
        raise rec.InputError("stop here")

    monkeypatch.setattr(rec, "main", fake_main)
    res = CliRunner().invoke(main, ["-q", "reconstruct", str(tmp_path), "-w", str(tmp_path / "ws"), *map(str, args)])
    assert res.exit_code == 2 and "stop here" in res.output, res.output
    return seen[-1]


def test_principal_point_option_reaches_the_conf(tmp_path, monkeypatch):
    for choice in ("fixed", "refine", "auto"):
        assert _seen_conf(tmp_path, monkeypatch, "--principal-point", choice).principal_point == choice


def test_shorthand_options_are_config_options(tmp_path, monkeypatch):
    """--max-size sets both image sizes unless one is given; --camera-per-image is
    --no-single-camera; a --config file sets them as the command line does."""
    cfg = _seen_conf(tmp_path, monkeypatch, "--max-size", 800, "--dense-max-size", 400, "--camera-per-image")
    assert (cfg.max_image_size, cfg.dense_max_size, cfg.single_camera) == (800, 400, False)
    path = tmp_path / "reconstruct.yaml"
    path.write_text("max_size: 640\nprincipal_point: fixed\nmask_background: true\nmask_margin: 12\n")
    cfg = _seen_conf(tmp_path, monkeypatch, "--config", path)
    assert (cfg.max_image_size, cfg.dense_max_size, cfg.principal_point) == (640, 640, "fixed")
    assert cfg.mask_background and cfg.mask_margin == 12


def test_bad_principal_point_is_a_one_line_error(tmp_path):
    res = CliRunner().invoke(main, ["-q", "reconstruct", str(tmp_path), "-w", str(tmp_path / "ws"),
                                    "--principal-point", "free"])
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and "principal_point: expected one of auto, fixed, refine" in lines[0]
