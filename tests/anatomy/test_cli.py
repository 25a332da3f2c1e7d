"""`heritage3d fuse` anatomy options from the command line."""
from __future__ import annotations

from click.testing import CliRunner

from heritage3d.testing.masks import side_free
from heritage3d.cli import main as cli
from heritage3d.core.io import read_json, write_json
from heritage3d.core.labels import load_schema

from .conftest import copy_ws


def test_fuse_cli_reports_frame_and_sides(anatomy_gt_ws, small_scene, tmp_path):
    ws = copy_ws(anatomy_gt_ws, tmp_path / "ws")
    ann = write_json(tmp_path / "free.json", side_free(read_json(small_scene / "gt" / "annotations.json"),
                                                      load_schema()))
    r = CliRunner().invoke(cli, ["fuse", "-w", str(ws), "--annotations", str(ann), "--no-views", "--no-meshes"])
    assert r.exit_code == 0, r.output
    assert "frame: up from plane, front from torso+face" in r.output
    assert "sides (3D): 4 hand/leg instances, 2 differ from the 2D votes" in r.output
    assert not (ws / "model" / "views").exists()
    r = CliRunner().invoke(cli, ["fuse", "-w", str(ws), "--annotations", str(ann), "--sides", "2d",
                                 "--no-views", "--no-meshes", "--overwrite"])
    assert r.exit_code == 0 and "sides (3D)" not in r.output
    r = CliRunner().invoke(cli, ["fuse", "-w", str(ws), "--annotations", str(ann), "--sides", "1d"])
    assert r.exit_code == 2
