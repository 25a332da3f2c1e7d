"""Bad inputs of ``heritage3d fuse``, one row each: the one-line error it gives and that no
model was written (docs/reliability.md lists every case)."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from heritage3d.core.colmap_io import read_views
from heritage3d.core.io import read_json, write_json


IDS = np.array([255, 0, 1, 2, 3, 4, 5], np.int32)  # background, body, the default schema's parts


def _one_hot(seg, names, label_map):
    """SEG/probs/<stem>.npz of each view in ``names``: probability 1 for the label
    ``label_map(name)`` gives each pixel ((H, W) label values)."""
    (seg / "probs").mkdir(parents=True, exist_ok=True)
    for name in names:
        probs = (label_map(name)[None] == IDS[:, None, None]).astype(np.uint8) * 255
        np.savez_compressed(seg / "probs" / f"{name.rsplit('.', 1)[0]}.npz", probs=probs, label_ids=IDS)
    return seg


def _bg_probs(seg, names, shape):
    """Background probability 1 everywhere."""
    return _one_hot(seg, names, lambda name: np.full(shape, 255, np.uint8))


def _views(ws):
    views = read_views(ws / "dense" / "sparse")
    v = next(iter(views.values()))
    return sorted(views), (v.height, v.width)


def _coco(t, change):
    coco = read_json(t.scene / "gt" / "annotations.json")
    return ["--annotations", write_json(t.tmp / "a.json", change(coco))]


def _text(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def _keep_depth(ws, n):
    for p in sorted((ws / "dense" / "stereo" / "depth_maps").iterdir())[n:]:
        p.unlink()


def _probs_npz(t, **arrays):
    names, _ = _views(t.ws)
    (t.tmp / "seg" / "probs").mkdir(parents=True)
    for n in names:
        np.savez(t.tmp / "seg" / "probs" / f"{n.rsplit('.', 1)[0]}.npz", **arrays)
    return ["--segments", t.tmp / "seg"]


def _truncate(path, keep=40):
    path.write_bytes(path.read_bytes()[:keep])


def _truncated_probs(t):
    seg = _bg_probs(t.tmp / "seg", *_views(t.ws))
    _truncate(sorted((seg / "probs").iterdir())[0])
    return ["--segments", seg]


_SCHEMA = """body: {id: 0, name: body, color: [1, 1, 1]}
statue: {id: 6, name: statue, color: [2, 2, 2]}
parts:
  - {id: 1, name: face, color: [3, 3, 3]}
  - {id: 1, name: head, color: [4, 4, 4]}
"""

# id: (setup(t) -> extra command-line arguments, the error's expected text)
CASES = {
    "all_background_masks": (lambda t: ["--segments", _bg_probs(t.tmp / "seg", *_views(t.ws))],
                             "is background where there is depth; nothing to fuse (no statue found in any view)"),
    "a_wall_no_statue_in_any_view": (lambda t: _coco(t, lambda c: {**c, "annotations": []}),
                                     "no statue or part mask in any view"),
    "no_probs_folder": (lambda t: ["--segments", (t.tmp / "seg").mkdir() or t.tmp / "seg"],
                        "no probs/ folder (run segment first)"),
    "empty_probs_folder": (lambda t: ["--segments", (t.tmp / "seg" / "probs").mkdir(parents=True)
                                      or t.tmp / "seg"], "no .npz probability files"),
    "probs_of_other_photos": (lambda t: ["--segments", _bg_probs(t.tmp / "seg", ["other_1.jpg", "other_2.jpg"],
                                                                 (8, 8))], "no masks for any of the 12 views"),
    "truncated_probs_file": (_truncated_probs, "not a segments probability file"),
    "probs_with_unknown_label_ids": (lambda t: _probs_npz(t, probs=np.zeros((2, 240, 320), np.uint8),
                                                          label_ids=np.array([255, 77], np.int32)),
                                     "unknown label ids [77]"),
    "probs_of_the_wrong_type": (lambda t: _probs_npz(t, probs=np.zeros((2, 240, 320), np.float64),
                                                     label_ids=np.array([255, 0], np.int32)),
                                "probs must be uint8 (K, H, W) with K label_ids"),
    "coco_of_other_images": (lambda t: _coco(t, lambda c: {**c, "images": [{**i, "file_name": "x" + i["file_name"]}
                                                                            for i in c["images"]]}),
                             "no masks for any of the 12 views (image names must match the workspace's)"),
    "coco_file_that_is_not_coco": (lambda t: ["--annotations", write_json(t.tmp / "a.json", {"x": 1})],
                                   "not a COCO file (no 'annotations')"),
    "coco_malformed_json": (lambda t: ["--annotations", _text(t.tmp / "a.json", "{\"images\": [")],
                            "malformed JSON"),
    "coco_unknown_category": (lambda t: _coco(t, lambda c: {**c, "categories": c["categories"]
                                                            + [{"id": 99, "name": "tail"}]}),
                              "unknown label names tail"),
    "coco_annotation_of_no_image": (lambda t: _coco(t, lambda c: {**c, "annotations": c["annotations"] + [
        {"id": 9999, "image_id": 9999, "category_id": 1, "segmentation": []}]}),
        "annotation 9999 names no known image"),
    "schema_whose_ids_collide": (lambda t: ["--annotations", t.scene / "gt" / "annotations.json", "--labels",
                                            _text(t.tmp / "schema.yaml", _SCHEMA)],
                                 "label ids and names must be unique"),
    "no_depth_maps": (lambda t: shutil.rmtree(t.ws / "dense" / "stereo")
                      or ["--annotations", t.scene / "gt" / "annotations.json"], "run reconstruct first"),
    "no_camera_model": (lambda t: shutil.rmtree(t.ws / "dense" / "sparse")
                        or ["--annotations", t.scene / "gt" / "annotations.json"],
                        "no camera model in the workspace (run reconstruct first)"),
    "two_views_only": (lambda t: _keep_depth(t.ws, 2) or ["--annotations", t.scene / "gt" / "annotations.json"],
                       "2 registered views with depth maps; fusion needs at least 3"),
    "truncated_depth_map": (lambda t: _truncate(sorted((t.ws / "dense" / "stereo" / "depth_maps").iterdir())[3],
                                                5000)
                            or ["--annotations", t.scene / "gt" / "annotations.json"],
                            "not a COLMAP dense array, or truncated (5000 bytes)"),
    "corrupt_camera_model": (lambda t: _truncate(t.ws / "dense" / "sparse" / "images.bin", 30)
                             or ["--annotations", t.scene / "gt" / "annotations.json"],
                             "not a readable COLMAP model"),
    "segments_and_annotations": (lambda t: ["--annotations", t.scene / "gt" / "annotations.json",
                                            "--segments", (t.tmp / "seg").mkdir() or t.tmp / "seg"],
                                 "give exactly one of --segments or --annotations"),
}


class _T:
    def __init__(self, ws, tmp, scene):
        self.ws, self.tmp, self.scene = ws, tmp, scene


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_gives_one_line_and_no_model(case, gt_ws, small_scene, tmp_path, one_line_error):
    ws = tmp_path / "ws"
    shutil.copytree(gt_ws / "dense", ws / "dense")
    setup, message = CASES[case]
    args = setup(_T(ws, tmp_path, small_scene))
    one_line_error(["fuse", "-w", ws, "--no-meshes", "--no-views", *args], message,
                   absent=[ws / "model", ws / ".heritage3d.lock"])


def _gt_probs(scene, seg, names):
    """The GT label maps, one-hot."""
    import cv2

    from heritage3d.synth import gt_labels_path

    return _one_hot(seg, names, lambda name: cv2.imread(str(gt_labels_path(scene / "gt", name)), cv2.IMREAD_UNCHANGED))


def test_a_single_view_with_parts_gives_a_reported_one_sided_model(gt_ws, small_scene, tmp_path, caplog):
    """The documented fallback: masks for one view only fuse what that view sees; the
    warning and the manifest name the 11 views without masks, every part has 1 view."""
    import logging

    from heritage3d import fuse
    from heritage3d.index import read_model

    ws = tmp_path / "ws"
    shutil.copytree(gt_ws / "dense", ws / "dense")
    names, _ = _views(ws)
    with caplog.at_level(logging.WARNING, logger="heritage3d"):
        fuse.main({"meshes": False, "views": False}, ws, segments=_gt_probs(small_scene, tmp_path / "seg", names[:1]))
    assert "no masks for 11 of 12 views" in caplog.text
    model = read_model(ws / "model")
    assert model.manifest["views_without_masks"] == names[1:]
    parts = model.parts
    assert set(parts["name"]) >= {"face", "body"} and (parts["views"] == 1).all()
