"""Bad input: a schema without a face, too few views, adapt without a model."""
from __future__ import annotations

import shutil

import pytest
import yaml
from click.testing import CliRunner

from heritage3d import fuse
from heritage3d.anatomy.adapt import main as adapt, training_set
from heritage3d.cli import main as cli
from heritage3d.core.colmap_io import read_views, write_model
from heritage3d.core.errors import InputError
from heritage3d.core.io import read_json, write_json
from heritage3d.core.labels import load_schema

from .conftest import copy_ws


def test_no_face_in_the_schema_reports_the_fallback(anatomy_gt_ws, small_scene, tmp_path):
    """Mirror pairs but no face: the front is unknown; the lateral axis still separates the
    sides and the 2D votes give its sign; the report says so."""
    data = yaml.safe_load(open(load_schema().source).read())
    data["parts"] = [p for p in data["parts"] if p["name"] != "face"]
    schema_file = tmp_path / "noface.yaml"
    schema_file.write_text(yaml.safe_dump(data))
    coco = read_json(small_scene / "gt" / "annotations.json")
    face = load_schema()["face"].id
    coco = {**coco, "annotations": [a for a in coco["annotations"] if a["category_id"] != face],
            "categories": [c for c in coco["categories"] if c["id"] != face]}
    ws = copy_ws(anatomy_gt_ws, tmp_path / "ws")
    fuse.main({"meshes": False, "views": False, "sides": "3d", "labels": str(schema_file)}, ws,
              annotations=write_json(tmp_path / "noface.json", coco))
    man = read_json(ws / "model" / "manifest.json")
    assert man["frame"]["front_source"] == "2d-votes"
    assert "front unknown" in man["sides"]["fallback"]
    assert all(i["label_3d"] == i["label_2d"] for i in man["sides"]["instances"])  # GT 2D votes kept


def test_fewer_than_3_views_is_one_line(anatomy_gt_ws, small_scene, tmp_path):
    ws = copy_ws(anatomy_gt_ws, tmp_path / "ws")
    views = read_views(ws / "dense" / "sparse")
    shutil.rmtree(ws / "dense" / "sparse")
    write_model(ws / "dense" / "sparse", [views[n] for n in sorted(views)[:2]])
    r = CliRunner().invoke(cli, ["fuse", "-w", str(ws), "--annotations", str(small_scene / "gt" / "annotations.json")])
    assert r.exit_code == 2
    assert "2 registered views" in r.output and "at least 3" in r.output and len(r.output.strip().splitlines()) == 1


def test_adapt_without_a_model_is_one_line(anatomy_gt_ws, tmp_path):
    ws = copy_ws(anatomy_gt_ws, tmp_path / "ws")
    ckpt = tmp_path / "m.pth"
    ckpt.write_bytes(b"x")
    r = CliRunner().invoke(cli, ["adapt", "-w", str(ws), "--model", str(ckpt), "--out", str(tmp_path / "run")])
    assert r.exit_code == 2 and "no indexed model (run fuse first)" in r.output
    with pytest.raises(InputError, match="unknown option"):
        adapt({"epoch": 3}, ws, ckpt, tmp_path / "run")


def test_adapt_training_set_ignores_unreliable_instances():
    coco = {"images": [{"id": 1}], "annotations": [
        {"id": 1, "category_id": 2, "score": 0.9, "attributes": {"part": "left_hand"}},
        {"id": 2, "category_id": 3, "score": 0.9, "attributes": {"part": "right_hand"}},
        {"id": 3, "category_id": 1, "score": 0.3, "attributes": {"part": "face"}},
        {"id": 4, "category_id": 6, "score": 1.0}]}
    out, ignored = training_set(coco, {"right_hand": True}, 0.5)
    assert ignored == 2
    assert [a.get("iscrowd", 0) for a in out["annotations"]] == [0, 1, 1, 0]
