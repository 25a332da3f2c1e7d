"""Bad input to ``export``: one-line errors naming the file and the problem, exit status 2."""
from __future__ import annotations

import shutil

import pytest
from click.testing import CliRunner

from heritage3d import export
from heritage3d.cli import main as cli
from heritage3d.core.errors import InputError


def one_line_error(args) -> str:
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), res.output
    return lines[0]


def test_workspace_without_a_model(tmp_path):
    (tmp_path / "ws").mkdir()
    msg = one_line_error(["export", "-w", str(tmp_path / "ws"), "--format", "iiif"])
    assert str(tmp_path / "ws" / "model") in msg and "run fuse first" in msg


def test_export_before_fusion(ws, tmp_path):
    shutil.rmtree(ws / "model")  # reconstructed (dense/) but not fused
    msg = one_line_error(["export", "-w", str(ws), "--format", "e57,deposit"])
    assert "no indexed model (run fuse first)" in msg


def test_unknown_format(ws):
    msg = one_line_error(["export", "-w", str(ws), "--format", "e57,obj"])
    assert "unknown obj" in msg and "iiif" in msg and "deposit" in msg and "laz" in msg
    assert not (ws / "exports").exists()


def test_iiif_without_the_labels_on_the_photos(ws):
    shutil.rmtree(ws / "model" / "views")
    (ws / "model" / "annotations.json").unlink()
    with pytest.raises(InputError, match="annotations.json: the model's labels were not propagated"):
        export.main(None, ws, formats=["iiif"])


def test_iiif_without_photos_of_the_label_maps_size(ws, tmp_path):
    small = tmp_path / "small"
    small.mkdir()
    for p in (ws / "dense" / "images").iterdir():
        shutil.copy(p, small / p.name)
    shutil.rmtree(ws / "dense" / "images")
    msg = one_line_error(["export", "-w", str(ws), "--format", "iiif", "--images", str(small / "nothing")])
    assert "--images is not a folder" in msg
    with pytest.raises(InputError, match=r"no photo view_000\.jpg of 320x240 px"):
        export.main(None, ws, formats=["iiif"])


def test_bad_base_url(ws):
    msg = one_line_error(["export", "-w", str(ws), "--format", "iiif", "--iiif-base-url", "exports/iiif"])
    assert "iiif-base-url must be an http(s) URL" in msg
