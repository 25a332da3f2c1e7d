"""Honest reruns of fuse and export: the same options reuse, other options refuse in one
line naming them (or recompute with overwrite), more formats add files; the manifest's
sha256 are the files' own."""
from __future__ import annotations

import hashlib
import json
import shutil

import pytest
from click.testing import CliRunner

from heritage3d import export, fuse
from heritage3d.cli import main as cli
from heritage3d.core.errors import InputError


@pytest.fixture
def model_ws(vote_ws, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(vote_ws / "model", ws / "model")
    return ws


def _stamps(folder):
    return {p.relative_to(folder).as_posix(): p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()}


def test_export_reuses_adds_refuses_and_overwrites(model_ws):
    out = model_ws / "exports"
    export.main(None, model_ws, formats=["ply"])
    first = _stamps(out)
    assert set(first) == {"points.ply", "export.json"}
    assert export.main(None, model_ws, formats=["ply"]) == [out / "points.ply"]  # same: reused
    assert _stamps(out)["points.ply"] == first["points.ply"]
    written = export.main(None, model_ws, formats=["ply", "las"])  # one more format: added, ply untouched
    assert set(written) == {out / "points.ply", out / "points.las"}
    assert _stamps(out)["points.ply"] == first["points.ply"]
    assert set(json.loads((out / "export.json").read_text())["files"]) == {"ply", "las"}
    with pytest.raises(InputError) as e:  # another unit: refused, nothing rewritten
        export.main(None, model_ws, formats=["ply"], units="cm")
    assert "units ('m' -> 'cm')" in str(e.value) and "--overwrite" in str(e.value) and "\n" not in str(e.value)
    assert _stamps(out)["points.ply"] == first["points.ply"]
    export.main(None, model_ws, formats=["ply"], units="cm", overwrite=True)
    rec = json.loads((out / "export.json").read_text())
    assert rec["config"]["units"] == "cm" and set(rec["files"]) == {"ply"} and not (out / "points.las").exists()
    assert rec["inputs"]["model"]["sha256"] == hashlib.sha256((model_ws / "model" / "manifest.json").read_bytes()
                                                              ).hexdigest()


def test_export_refuses_files_it_cannot_account_for(model_ws):
    (model_ws / "exports").mkdir()
    (model_ws / "exports" / "points.ply").write_text("someone else's")
    r = CliRunner().invoke(cli, ["export", "-w", str(model_ws)])
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1 and "--overwrite" in r.output
    r = CliRunner().invoke(cli, ["export", "-w", str(model_ws), "--overwrite"])
    assert r.exit_code == 0, r.output
    assert (model_ws / "exports" / "points.ply").stat().st_size > 100


def test_fuse_rerun_reuses_refuses_or_recomputes(gt_ws, small_scene, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(gt_ws / "dense", ws / "dense")
    ann = tmp_path / "a.json"
    shutil.copy(small_scene / "gt" / "annotations.json", ann)
    conf = {"meshes": False, "views": False}
    fuse.main(conf, ws, annotations=ann)
    manifest = ws / "model" / "manifest.json"
    man = json.loads(manifest.read_text())
    assert man["inputs"]["masks"]["sha256"] == hashlib.sha256(ann.read_bytes()).hexdigest()
    names = sorted(man["inputs"]["depth_maps"]["files"])
    assert man["inputs"]["depth_maps"]["files"][names[0]] == hashlib.sha256(
        (ws / "dense" / "stereo" / "depth_maps" / names[0]).read_bytes()).hexdigest()
    stamp = manifest.stat().st_mtime_ns
    fuse.main(conf, ws, annotations=ann)  # same options and inputs: reused
    assert manifest.stat().st_mtime_ns == stamp
    with pytest.raises(InputError) as e:  # another option: refused, naming it
        fuse.main({**conf, "part_share": 0.4}, ws, annotations=ann)
    assert "part_share (0.3 -> 0.4)" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(InputError, match=r"sor_std \(3\.0 -> 2\.0\)"):  # an index-section option
        fuse.main({**conf, "sor_std": 2.0}, ws, annotations=ann)
    fuse.main({**conf, "view_chunk": 3}, ws, annotations=ann)  # how fast, not what: reused
    assert manifest.stat().st_mtime_ns == stamp
    data = json.loads(ann.read_text())
    data["annotations"] = data["annotations"][:-1]
    ann.write_text(json.dumps(data))
    with pytest.raises(InputError, match="input masks"):  # other masks: refused too
        fuse.main(conf, ws, annotations=ann)
    assert manifest.stat().st_mtime_ns == stamp
    fuse.main({**conf, "part_share": 0.4}, ws, annotations=ann, overwrite=True)
    man = json.loads(manifest.read_text())
    assert man["parameters"]["part_share"] == 0.4 and len(man["config_sha256"]) == 64
    assert man["config"]["part_share"] == 0.4 and man["config"]["meshes"] is False
    assert "view_chunk" not in man["config"] and man["version"] and man["stage"] == "fuse"
