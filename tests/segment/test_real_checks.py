"""Checks for real photos that need no part labels (statue IoU, contact sheet) and the
default segmenter (trained once, cached, fine-tuned with ``--weights default``)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
import yaml

from heritage3d.core.errors import InputError
from heritage3d.core.labels import load_schema
from heritage3d.segment import default, evaluate, predict, train
from heritage3d.segment.model import load_checkpoint
from heritage3d.synth import SynthConfig


def _gt_statue_masks(photos, out):
    """Binary statue masks of the validation photos, from the exact label maps."""
    schema = load_schema()
    out.mkdir()
    names = []
    for lab_path in sorted((photos / "gt" / "labels").glob("*.png"))[-2:]:
        lab = cv2.imread(str(lab_path), cv2.IMREAD_GRAYSCALE)
        cv2.imwrite(str(out / lab_path.name), schema.statue_mask(lab).astype(np.uint8) * 255)
        names.append(lab_path.stem)
    return names


def test_predicted_statue_excludes_background_and_plinth():
    schema = load_schema()
    n = len(schema.parts)
    m = np.zeros((3, 4, 6), np.float32)
    m[0, :, :3] = 1  # statue detection on the left half
    m[1, :2, 4:] = 1  # plinth detection top right
    m[2, 3, :] = 1  # a face along the bottom row
    plinth = schema.part_names.index("plinth") + 1
    det = {"masks": m, "labels": np.array([n + 1, plinth, 1]), "scores": np.array([0.9, 0.9, 0.9]),
           "size": (8, 12), "scale": (0.5, 0.5)}
    got = evaluate.predicted_statue(det, schema)
    want = np.zeros((4, 6), bool)
    want[:, :3] = True
    want[3, :] = True  # a part implies the statue
    assert got.shape == (8, 12)
    np.testing.assert_array_equal(got, np.kron(want, np.ones((2, 2), bool)))


def test_statue_iou_against_masks(photos, tiny_run, tmp_path, monkeypatch):
    names = _gt_statue_masks(photos, tmp_path / "masks")
    m = evaluate.statue_iou({"device": "cpu"}, tiny_run[1], photos / "images", tmp_path / "masks")
    assert m["images"] == 2 and set(m["per_image"]) == {f"{s}.jpg" for s in names}
    assert 0 <= m["statue_IoU"] <= 1

    # a model that predicts exactly the masks scores 1; one that predicts nothing scores 0
    def exact(net, rgbs, device, arch, *zoom):
        name = exact.names.pop(0)
        gt = cv2.imread(str(tmp_path / "masks" / f"{name}.png"), cv2.IMREAD_GRAYSCALE) > 0
        return [{"masks": gt[None].astype(np.float32), "labels": np.array([len(load_schema().parts) + 1]),
                 "scores": np.array([1.0]), "size": gt.shape, "scale": (1.0, 1.0)}]
    exact.names = list(names)
    monkeypatch.setattr(evaluate, "infer", exact)
    assert evaluate.statue_iou({"device": "cpu"}, tiny_run[1], photos / "images", tmp_path / "masks")[
        "statue_IoU"] == 1.0


def test_statue_iou_bad_masks_are_one_line_errors(photos, tiny_run, tmp_path):
    (tmp_path / "none").mkdir()
    with pytest.raises(InputError, match="no mask named like an image"):
        evaluate.statue_iou({"device": "cpu"}, tiny_run[1], photos / "images", tmp_path / "none")
    names = _gt_statue_masks(photos, tmp_path / "masks")
    cv2.imwrite(str(tmp_path / "masks" / f"{names[0]}.png"), np.zeros((5, 7), np.uint8))
    with pytest.raises(InputError, match=r"mask is 7x5 but .* is 128x96") as e:
        evaluate.statue_iou({"device": "cpu"}, tiny_run[1], photos / "images", tmp_path / "masks")
    assert "\n" not in str(e.value)


def test_contact_sheet_places_each_preview_in_its_cell():
    colours = [(255, 0, 0), (0, 255, 0), (0, 0, 255)]
    previews = [(f"p{i}.jpg", np.full((40, 80, 3), c, np.uint8)) for i, c in enumerate(colours)]
    page = predict.contact_sheet(previews, thumb=80, columns=2)
    assert page.shape == (2 * (80 + 18), 2 * 80, 3)
    for i, c in enumerate(colours):  # a 40x80 preview is centred in its 80x80 cell
        y, x = (i // 2) * 98 + 40, (i % 2) * 80 + 40
        assert tuple(page[y, x]) == c
    assert tuple(page[98 + 40, 80 + 40]) == (255, 255, 255)  # the empty fourth cell


def test_segment_sheet(photos, tiny_run, tmp_path):
    out = predict.main({"device": "cpu", "sheet": True}, tiny_run[1], photos / "images", tmp_path / "seg")
    sheet = cv2.imread(str(out / "contact_sheet.png"))
    n = len(list((photos / "images").iterdir()))
    assert sheet.shape[1] == 5 * 320 and sheet.shape[0] == -(-n // 5) * (320 + 18)
    assert sheet[:320, :320].std() > 5  # the first preview is there


@pytest.fixture
def tiny_default(tmp_path, monkeypatch, tiny_conf):
    """The default segmenter with a tiny recipe and photo set, cached in tmp_path."""
    recipe = tmp_path / "recipe.yaml"
    recipe.write_text(yaml.safe_dump({**tiny_conf, "epochs": 1, "val_split": 0}))
    monkeypatch.setattr(default, "RECIPE", recipe)
    monkeypatch.setattr(default, "photo_config", lambda: SynthConfig(mode="photos", statues=2, views=2, width=96,
                                                                     height=72, seed=5))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    return recipe, tmp_path / "xdg" / "heritage3d"


def test_default_segmenter_is_trained_once_and_cached(tiny_default, tiny_conf, tiny_run, monkeypatch):
    import shutil
    recipe, cache = tiny_default
    calls = []

    def fake_train(conf, images, annotations, out, val_annotations=None):  # the caching is under test
        calls.append(conf)
        out.mkdir(parents=True)
        shutil.copy(tiny_run[1], out / "model.pth")  # a readable checkpoint: a corrupt cache is retrained
        return out / "model.pth"
    monkeypatch.setattr(train, "main", fake_train)
    first = default.segmenter(cache)
    assert len(calls) == 1 and calls[0]["epochs"] == 1
    mtime = first.stat().st_mtime_ns
    assert default.segmenter(cache) == first and first.stat().st_mtime_ns == mtime
    recipe.write_text(yaml.safe_dump({**tiny_conf, "epochs": 1, "val_split": 0, "lr": 5e-4}))
    assert default.segmenter(cache) != first and len(calls) == 2  # another recipe, another model


def test_train_weights_default_fine_tunes_the_default_segmenter(tiny_default, photos, tiny_run, tmp_path,
                                                               monkeypatch):
    import shutil
    _, cache = tiny_default
    real_train = train.main

    def trained_already(conf, images, annotations, out, val_annotations=None):  # tiny_run has the recipe's arch
        out.mkdir(parents=True)
        shutil.copy(tiny_run[1], out / "model.pth")
        return out / "model.pth"
    monkeypatch.setattr(train, "main", trained_already)
    base = default.segmenter(cache)
    monkeypatch.setattr(train, "main", real_train)
    torch.manual_seed(0)
    conf = default.fine_tune_conf({"weights": "default", "epochs": 1, "val_split": 0, "device": "cpu",
                                   "progress": False, "threads": 1}, cache)
    model = real_train(conf, photos / "images", photos / "train.json", tmp_path / "ft")
    ckpt, _ = load_checkpoint(model)
    base_ckpt, _ = load_checkpoint(base)
    assert ckpt["arch"] == base_ckpt["arch"]  # the recipe's architecture, not train's resnet50 default
    assert ckpt["args"]["weights"] == str(base)


def test_default_photo_set_is_plain_procedural_photos():
    conf = default.photo_config()
    assert conf.mode == "photos" and conf.meshes == () and conf.dr_fraction == 0.0
