"""Bad inputs of ``heritage3d segment``, one row each: the one-line error and no segments
folder; and the documented fallbacks: undecodable photos skipped and recorded, black and
1x1 photos segmented, a corrupt cached default segmenter trained again."""
from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
import torch

from heritage3d.core.io import read_json


def _photos(t, n_junk=0, keep=2):
    """A folder of ``keep`` of the test photos and ``n_junk`` undecodable .jpg files."""
    d = t.tmp / "photos"
    d.mkdir()
    for p in sorted((t.photos / "images").iterdir())[:keep]:
        shutil.copy(p, d / p.name)
    for i in range(n_junk):
        (d / f"junk_{i}.jpg").write_bytes(b"\xff\xd8 not really a JPEG")
    return d


def _file(path, data: bytes):
    path.write_bytes(data)
    return path


def _torch_file(path, obj):
    torch.save(obj, path)
    return path


def _truncated(t):
    data = t.model.read_bytes()
    return _file(t.tmp / "short.pth", data[:len(data) // 2])


CASES = {
    "every_photo_undecodable": (lambda t: [_photos(t, 2, keep=0), "--model", t.model],
                                "none of the 2 images can be decoded (e.g. junk_0.jpg: cannot decode image)"),
    "empty_folder": (lambda t: [(t.tmp / "photos").mkdir() or t.tmp / "photos", "--model", t.model], "no images"),
    "missing_folder": (lambda t: [t.tmp / "nowhere", "--model", t.model], "images folder not found"),
    "missing_checkpoint": (lambda t: [_photos(t), "--model", t.tmp / "none.pth"], "model file not found"),
    "truncated_checkpoint": (lambda t: [_photos(t), "--model", _truncated(t)], "not a readable torch checkpoint"),
    "text_file_as_checkpoint": (lambda t: [_photos(t), "--model", _file(t.tmp / "m.pth", b"weights")],
                                "not a readable torch checkpoint"),
    "torch_file_of_something_else": (lambda t: [_photos(t), "--model", _torch_file(t.tmp / "m.pth", {"a": 1})],
                                     "not a heritage3d segmentation checkpoint"),
    "labels_other_than_the_checkpoints": (
        lambda t: [_photos(t), "--model", t.model, "--labels", _file(t.tmp / "s.yaml", (
            b"body: {id: 0, name: body, color: [1, 1, 1]}\nstatue: {id: 6, name: statue, color: [2, 2, 2]}\n"
            b"parts:\n  - {id: 1, name: face, color: [3, 3, 3]}\n"))],
        "checkpoint was trained for labels"),
}


class _T:
    def __init__(self, tmp, photos, model):
        self.tmp, self.photos, self.model = tmp, photos, model


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_gives_one_line_and_no_segments(case, photos, tiny_run, tmp_path, one_line_error):
    setup, message = CASES[case]
    args = setup(_T(tmp_path, photos, tiny_run[1]))
    one_line_error(["segment", *args, "--out", tmp_path / "seg", "--device", "cpu", "--threads", 1], message,
                   absent=[tmp_path / "seg"])


def test_existing_output_is_refused(photos, tiny_run, tmp_path, one_line_error):
    (tmp_path / "seg").mkdir()
    (tmp_path / "seg" / "mine.txt").write_text("x")
    one_line_error(["segment", photos / "images", "--model", tiny_run[1], "--out", tmp_path / "seg"],
                   "exists and no record says how it was made; use --overwrite")
    assert [p.name for p in (tmp_path / "seg").iterdir()] == ["mine.txt"]


def test_undecodable_black_and_1x1_photos(photos, tiny_run, tmp_path, caplog):
    """One undecodable file among the photos is skipped with a warning and recorded in
    segments.json; an all-black photo and a 1x1 PNG are segmented (all background)."""
    from heritage3d.segment import predict

    d = _photos(_T(tmp_path, photos, None), n_junk=1, keep=3)
    cv2.imwrite(str(d / "black.png"), np.zeros((96, 128, 3), np.uint8))
    cv2.imwrite(str(d / "dot.png"), np.full((1, 1, 3), 200, np.uint8))
    out = predict.main({"device": "cpu", "threads": 1, "batch_size": 2}, tiny_run[1], d, tmp_path / "seg")
    man = read_json(out / "segments.json")
    assert man["skipped"] == [{"file_name": "junk_0.jpg", "why": "cannot decode image"}]
    assert "segment: skipping" in caplog.text and "junk_0.jpg: cannot decode image" in caplog.text
    names = sorted(i["file_name"] for i in man["images"])
    assert names == sorted(p.name for p in d.iterdir() if p.name != "junk_0.jpg")
    for name, size in (("black.png", (96, 128)), ("dot.png", (1, 1))):
        with np.load(out / "probs" / f"{name[:-4]}.npz") as z:
            assert z["probs"].shape[1:] == size
    assert len(json.loads((out / "images.json").read_text())) == 5


def test_a_corrupt_cached_default_segmenter_is_trained_again(tiny_run, tmp_path, monkeypatch, caplog):
    from heritage3d.segment import default, train

    trained = []

    def fake_train(recipe, images, annotations, out, val_annotations=None):
        trained.append(out)
        out.mkdir(parents=True)
        shutil.copy(tiny_run[1], out / "model.pth")
        return out / "model.pth"

    monkeypatch.setattr(train, "main", fake_train)
    monkeypatch.setattr(default, "synth_once", lambda conf, out: out)
    model = default.segmenter(tmp_path)
    assert len(trained) == 1 and default.segmenter(tmp_path) == model and len(trained) == 1  # cached
    model.write_bytes(model.read_bytes()[:1000])  # a truncated cache
    assert default.segmenter(tmp_path) == model and len(trained) == 2
    assert "is unreadable (not a readable torch checkpoint" in caplog.text and "training it again" in caplog.text
    assert model.read_bytes() == tiny_run[1].read_bytes()
