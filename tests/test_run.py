"""``heritage3d run``: every option and the checkpoint checked before the first stage;
reruns that reuse only what was made the same way."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from heritage3d.cli import main as cli


def _run(small_scene, ws, *args):
    return CliRunner().invoke(cli, ["run", str(small_scene / "images"), "-w", str(ws), "--annotations",
                                    str(small_scene / "gt" / "annotations.json"), *map(str, args)])


@pytest.mark.parametrize("args, message", [
    (["--format", "ply,obj"], "error: run: formats: unknown obj (choose from ply, las, laz, e57, stl, 3mf, glb, iiif, deposit)"),
    (["--fuse.part-share", "0.9"], "error: run: fuse: part_share must be in (0, 0.5], got 0.9"),
    (["--reconstruct.max-image-size", "8"], "error: run: reconstruct: max_image_size and dense_max_size must be "
                                            "at least 32 px"),
])
def test_bad_options_fail_at_once_before_any_stage(args, message, small_scene, tmp_path, fake_reconstruct):
    r = _run(small_scene, tmp_path / "ws", *args)
    assert r.exit_code == 2 and r.output.strip() == message
    assert fake_reconstruct == [] and not (tmp_path / "ws").exists()


def test_a_bad_checkpoint_fails_at_once_before_any_stage(small_scene, tmp_path, fake_reconstruct):
    bad = tmp_path / "model.pth"
    bad.write_bytes(b"not a checkpoint")
    for model, message in ((tmp_path / "none.pth", "does not exist"), (bad, f"error: {bad}: not a torch checkpoint")):
        r = CliRunner().invoke(cli, ["run", str(small_scene / "images"), "-w", str(tmp_path / "ws"), "--model",
                                     str(model)])
        assert r.exit_code == 2 and message in r.output, r.output
    assert fake_reconstruct == [] and not (tmp_path / "ws").exists()


def test_rerun_reuses_refuses_or_recomputes(small_scene, tmp_path, fake_reconstruct):
    ws = tmp_path / "ws"
    r = _run(small_scene, ws, "--format", "ply", "--fuse.no-meshes", "--fuse.no-views")
    assert r.exit_code == 0, r.output
    manifest = ws / "model" / "manifest.json"
    stamp = manifest.stat().st_mtime_ns
    # same options: every stage reused, reconstruct not even called
    r = _run(small_scene, ws, "--format", "ply", "--fuse.no-meshes", "--fuse.no-views")
    assert r.exit_code == 0 and manifest.stat().st_mtime_ns == stamp and len(fake_reconstruct) == 1
    # a changed option: refused in one line naming it, before any stage
    calls = len(fake_reconstruct)
    r = _run(small_scene, ws, "--format", "ply", "--fuse.no-meshes", "--fuse.no-views", "--fuse.part-share", "0.4")
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1, r.output
    assert "fuse.part_share (0.3 -> 0.4)" in r.output and "--overwrite" in r.output
    assert len(fake_reconstruct) == calls and manifest.stat().st_mtime_ns == stamp
    # another format is not skipped because exports/ is not empty
    ply = (ws / "exports" / "points.ply").stat().st_mtime_ns
    r = _run(small_scene, ws, "--format", "ply,las", "--fuse.no-meshes", "--fuse.no-views")
    assert r.exit_code == 0, r.output
    assert (ws / "exports" / "points.las").exists() and (ws / "exports" / "points.ply").stat().st_mtime_ns == ply
    # --overwrite recomputes with the new option
    r = _run(small_scene, ws, "--format", "ply", "--fuse.no-meshes", "--fuse.no-views", "--fuse.part-share", "0.4",
             "--overwrite")
    assert r.exit_code == 0, r.output
    assert json.loads(manifest.read_text())["parameters"]["part_share"] == 0.4
    record = json.loads((ws / "report" / "run.json").read_text())
    assert record["config"]["fuse"]["part_share"] == 0.4 and record["complete"] is True
    assert record["stages"] == ["reconstruct", "segment", "fuse", "export"]
    assert set(record["inputs"]["images"]["files"]) == {p.name for p in (small_scene / "images").iterdir()}


def test_mask_background_segments_the_photos_before_sfm(small_scene, tmp_path, fake_reconstruct, monkeypatch):
    """``run --mask-background``: the segmenter runs on the original photos first, and SfM
    gets their statue masks as keypoint masks (here the "segmenter" hands back the GT
    labels, so the masks have a known answer)."""
    import shutil

    import cv2
    import numpy as np

    import heritage3d.pipeline as pipeline
    import heritage3d.segment.predict as predict

    seen = []

    def fake_predict(conf, model, images, out):
        seen.append((Path(images), len(fake_reconstruct)))
        shutil.copytree(small_scene / "gt" / "labels", out)
        (out / "segments.json").write_text("{}")
        return out

    monkeypatch.setattr(predict, "main", fake_predict)
    monkeypatch.setattr(pipeline, "check_model", Path)
    model = tmp_path / "model.pth"
    model.write_bytes(b"a checkpoint")
    ws = tmp_path / "ws"
    assert pipeline.run(small_scene / "images", ws, model=model, mask_background=True, mask_margin=4,
                        stages=("segment", "reconstruct")) is None
    assert seen == [(small_scene / "images", 0)]  # the photos themselves, before SfM
    assert len(fake_reconstruct) == 1 and fake_reconstruct[0].mask_dir == str(ws / "keypoint_masks")
    masks = sorted((ws / "keypoint_masks").glob("*.png"))
    assert len(masks) == len(list((small_scene / "images").iterdir())) == 12
    m = cv2.imread(str(ws / "keypoint_masks" / "view_000.jpg.png"), cv2.IMREAD_UNCHANGED)
    lab = cv2.imread(str(small_scene / "gt" / "labels" / "view_000.png"), cv2.IMREAD_UNCHANGED)
    assert (m[lab != 255] == 255).all() and (m == 0).mean() > 0.5
    assert set(np.unique(m)) <= {0, 255}


def test_the_prior_labels_alone_only_where_it_found_the_figure_in_half_the_photos(tmp_path):
    from heritage3d import pipeline
    from heritage3d.core.io import write_json

    def prior(found: int, photos: int):
        out = tmp_path / f"p{found}_{photos}"
        images = [{"file_name": f"{i}.jpg", "found": "figure" if i < found else None} for i in range(photos)]
        write_json(out / "segments.json", {"found": found, "images": images})
        return out

    assert pipeline.prior_is_enough(prior(16, 32)) and pipeline.prior_is_enough(prior(32, 32))
    assert not pipeline.prior_is_enough(prior(3, 11))  # the plush kermit: the segmenter is trained
    assert not pipeline.prior_is_enough(prior(0, 9)) and not pipeline.prior_is_enough(tmp_path / "none")


def test_a_stale_reconstruction_is_refused_not_reused(small_scene, tmp_path, fake_reconstruct):
    """Another feature type, or another photo folder, on a workspace run before: one line
    naming what changed, and no stage runs (the old cameras are never silently kept)."""
    import shutil

    ws = tmp_path / "ws"
    assert _run(small_scene, ws, "--format", "ply", "--fuse.no-meshes", "--fuse.no-views").exit_code == 0
    r = _run(small_scene, ws, "--format", "ply", "--fuse.no-meshes", "--fuse.no-views",
             "--reconstruct.features", "xfeat")
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1, r.output
    assert "reconstruct.features ('auto' -> 'xfeat')" in r.output
    other = tmp_path / "other"
    shutil.copytree(small_scene / "images", other)
    (other / "view_000.jpg").unlink()
    r = CliRunner().invoke(cli, ["run", str(other), "-w", str(ws), "--annotations",
                                 str(small_scene / "gt" / "annotations.json"), "--format", "ply",
                                 "--fuse.no-meshes", "--fuse.no-views"])
    assert r.exit_code == 2 and "input images" in r.output, r.output
    assert len(fake_reconstruct) == 1
