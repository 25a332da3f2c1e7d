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


def test_principal_point_option_reaches_the_conf(tmp_path, monkeypatch):
    import heritage3d.reconstruct as rec

    seen = []

    def fake_main(conf, images, ws, overwrite=False):
        seen.append(conf)
        raise rec.InputError("stop here")

    monkeypatch.setattr(rec, "main", fake_main)
    for choice, value in (("fixed", False), ("refine", True), ("auto", "auto")):
        res = CliRunner().invoke(main, ["-q", "reconstruct", str(tmp_path), "-w", str(tmp_path / "ws"),
                                        "--principal-point", choice])
        assert res.exit_code == 2 and seen[-1]["refine_principal_point"] == value
