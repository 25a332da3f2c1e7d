import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from heritage3d.core.coco import decode_mask
from heritage3d.core.errors import InputError
from heritage3d.core.labels import load_schema
from heritage3d.segment import predict
from heritage3d.core.labels import load_probs
from heritage3d.segment.predict import label_map, probability_maps


def test_probability_maps_known_answer():
    # statue everywhere at 0.9; a left hand (model label 2) at 0.8 in the left half
    h, w = 4, 6
    statue = np.ones((h, w), np.float32)
    hand = np.zeros((h, w), np.float32)
    hand[:, :3] = 1
    det = {"masks": np.stack([statue, hand]), "labels": np.array([6, 2]), "scores": np.array([0.9, 0.8]),
           "size": (h, w), "scale": (1.0, 1.0)}
    p = probability_maps(det, 5, 6, 0.05)
    assert p.shape == (7, h, w)
    assert_allclose(p.sum(0), 1, atol=1e-6)
    assert_allclose(p[0], 0.1, atol=1e-6)  # background = 1 - statue
    assert_allclose(p[3][:, :3], 0.8, atol=1e-6)  # channel 3 = left_hand (label 2)
    assert_allclose(p[1][:, :3], 0.1, atol=1e-6)  # body = statue - parts
    assert_allclose(p[1][:, 3:], 0.9, atol=1e-6)
    ids = np.array([255, 0, 1, 2, 3, 4, 5])
    assert label_map(p, ids)[0].tolist() == [2, 2, 2, 0, 0, 0]


def test_overlapping_parts_are_scaled_into_the_statue():
    m = np.ones((1, 2, 2), np.float32)
    det = {"masks": np.concatenate([m * 0.5, m, m]), "labels": np.array([6, 1, 2]),
           "scores": np.array([1.0, 0.9, 0.9]), "size": (2, 2), "scale": (1.0, 1.0)}
    p = probability_maps(det, 5, 6, 0.05)
    assert_allclose(p.sum(0), 1, atol=1e-6)
    assert_allclose(p[0], 0.1, atol=1e-6)  # a part implies the statue: statue = 0.9
    assert_allclose(p[2], 0.45, atol=1e-6) and assert_allclose(p[1], 0, atol=1e-6)


def test_no_detections_is_all_background():
    det = {"masks": np.zeros((0, 3, 5), np.float32), "labels": np.zeros(0, int), "scores": np.zeros(0),
           "size": (3, 5), "scale": (1.0, 1.0)}
    p = probability_maps(det, 5, 6, 0.05)
    assert p.shape == (7, 3, 5) and (p[0] == 1).all()


def test_segment_writes_the_contract(photos, tiny_run, tmp_path):
    seg = predict.main({"score_threshold": 0.0, "device": "cpu", "batch_size": 3}, tiny_run[1],
                       photos / "images", tmp_path / "seg", image_names=["statue0003_00.jpg", "statue0003_01.jpg"])
    images = json.loads((seg / "images.json").read_text())
    assert [im["file_name"] for im in images] == ["statue0003_00.jpg", "statue0003_01.jpg"]
    inst = json.loads((seg / "instances.json").read_text())
    cats = {c["id"] for c in load_schema().categories()}
    for r in inst:
        assert {"file_name", "image_id", "category_id", "segmentation", "score", "bbox"} <= set(r)
        assert r["category_id"] in cats and isinstance(r["segmentation"]["counts"], str)
        assert decode_mask(r["segmentation"], 96, 128).shape == (96, 128)
    for im in images:
        stem = im["file_name"][:-4]
        raw = np.load(seg / "probs" / f"{stem}.npz")
        assert raw["probs"].dtype == np.uint8 and raw["probs"].shape == (8, 96, 128)
        assert raw["label_ids"].tolist() == [255, 0, 1, 2, 3, 4, 5, 7]
        s = raw["probs"].astype(int).sum(0)
        assert s.min() >= 255 - 4 and s.max() <= 255 + 4
        probs, ids = load_probs(seg / "probs" / f"{stem}.npz")
        assert probs.dtype == np.float32 and 0 <= probs.min() and probs.max() <= 1
        assert (seg / "preview" / f"{stem}.png").is_file()
    man = json.loads((seg / "segments.json").read_text())
    assert man["label_ids"] == [255, 0, 1, 2, 3, 4, 5, 7] and len(man["images"]) == 2
    assert man["zoom"] is False  # the tiny model was trained without statue crops
    # the results load into pycocotools
    from heritage3d.segment.evaluate import coco_metrics
    gt = {"images": images, "annotations": [], "categories": load_schema().categories()}
    coco_metrics(gt, [{k: v for k, v in r.items() if k != "file_name"} for r in inst], [1, 2])


def test_large_photos_are_segmented_at_full_size(photos, tiny_run, tmp_path):
    import cv2
    big = tmp_path / "big"
    big.mkdir()
    im = cv2.imread(str(photos / "images" / "statue0000_00.jpg"))
    cv2.imwrite(str(big / "x.jpg"), cv2.resize(im, (512, 384)))
    seg = predict.main({"device": "cpu"}, tiny_run[1], big, tmp_path / "seg")
    probs, _ = load_probs(seg / "probs" / "x.npz")
    assert probs.shape == (8, 384, 512)


def test_segment_errors(photos, tiny_run, tmp_path):
    with pytest.raises(InputError, match="model file not found"):
        predict.main(None, tmp_path / "none.pth", photos / "images", tmp_path / "s")
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"123")
    with pytest.raises(InputError, match="not a readable torch checkpoint"):
        predict.main(None, junk, photos / "images", tmp_path / "s")
    other = tmp_path / "labels.yaml"
    other.write_text("parts:\n  - {id: 1, name: face}\n")
    with pytest.raises(InputError, match="trained for labels"):
        predict.main({"labels": str(other)}, tiny_run[1], photos / "images", tmp_path / "s")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "broken.jpg").write_bytes(b"\xff\xd8garbage")
    with pytest.raises(InputError, match="broken.jpg: cannot decode image"):
        predict.main({"device": "cpu"}, tiny_run[1], bad, tmp_path / "s")
    assert not (tmp_path / "s").exists()  # nothing half-written


class _CentreModel:
    """A stand-in Mask R-CNN: on every input it finds one statue (model label 6, score 0.9)
    filling the middle half of that input, and records the input sizes it was given."""

    def __init__(self):
        self.seen = []

    def __call__(self, tensors):
        import torch

        outs = []
        for t in tensors:
            h, w = t.shape[1:]
            self.seen.append((h, w))
            masks = torch.zeros((1, 1, h, w))
            masks[..., h // 4:3 * h // 4, w // 4:3 * w // 4] = 1
            outs.append({"boxes": torch.tensor([[w / 4, h / 4, 3 * w / 4, 3 * h / 4]]), "labels": torch.tensor([6]),
                         "scores": torch.tensor([0.9]), "masks": masks})
        return outs


def test_zoom_pass_runs_on_the_statue_window_and_maps_back():
    arch = {"min_size": 100, "max_size": 200}
    photo = np.zeros((300, 400, 3), np.uint8)
    model = _CentreModel()
    det = predict.infer(model, [photo], "cpu", arch, statue_label=6)[0]
    # first pass at 1/3: statue x 100..300, y 75..225 -> window grown by 15 % a side
    assert det["window"] == (70, 52, 330, 248)
    assert model.seen == [(100, 133), (100, 133)]  # the 260 x 196 window, at its own working size
    assert_allclose(det["boxes"], [[70 + 260 / 4, 52 + 196 / 4, 70 + 3 * 260 / 4, 52 + 3 * 196 / 4]], atol=1.5)
    full = predict.full_mask(det["masks"][0], det["size"]) > 0.5
    ys, xs = np.nonzero(full)
    assert_allclose([xs.min(), xs.max() + 1, ys.min(), ys.max() + 1], [135, 265, 101, 199], atol=3)
    # without the statue label: one pass, as before
    model.seen.clear()
    one = predict.infer(model, [photo], "cpu", arch)[0]
    assert "window" not in one and len(model.seen) == 1


def test_statue_window_skips_when_little_to_gain():
    det = {"size": (300, 400), "boxes": np.array([[10, 10, 390, 290], [100, 100, 120, 120]], np.float32),
           "labels": np.array([6, 1]), "scores": np.array([0.9, 0.9])}
    assert predict.statue_window(det, 6) is None  # the statue fills the photo
    det["boxes"][0] = [180, 130, 220, 170]
    det["scores"][0] = 0.3
    assert predict.statue_window(det, 6) is None  # no confident statue
    det["scores"][0] = 0.9
    # a small statue: grown by its touching hand (100..120 does not touch 180..220: not grown),
    # then to a third of the photo at least, centred on it
    x0, y0, x1, y1 = predict.statue_window(det, 6)
    assert (x0 + x1) / 2 == 200 and (y0 + y1) / 2 == 150
    assert x1 - x0 >= 400 / 3 and y1 - y0 >= 300 / 3


def test_zoom_follows_the_training_unless_set(tiny_run, tmp_path):
    import torch

    from heritage3d.segment.model import load_model, zoom_labels

    schema = load_schema()
    statue, face = len(schema.parts) + 1, 1 + schema.part_names.index("face")
    args = load_model(tiny_run[1])[0].train_args
    assert zoom_labels(args, schema, None) == (None, None)  # trained without statue crops: one pass
    assert zoom_labels(args, schema, True) == (statue, face) and zoom_labels(args, schema, False) == (None, None)
    assert zoom_labels(args, schema, True, head_zoom=False) == (statue, None)
    ckpt = torch.load(tiny_run[1], weights_only=True)
    ckpt["args"]["statue_crop"] = 0.5
    torch.save(ckpt, tmp_path / "cropped.pth")
    assert zoom_labels(load_model(tmp_path / "cropped.pth")[0].train_args, schema, None) == (statue, face)


class _HeadModel:
    """A stand-in Mask R-CNN for the head pass: a statue (label 6) filling its input, and a
    face (label 1, score 0.8) on the photo's white patch while that patch is small in the
    input (a head from afar); up close only a patch with a red dot is a face (a real one),
    a plain patch (the back of a head) is not."""

    def __call__(self, tensors):
        import torch

        outs = []
        for t in tensors:
            h, w = t.shape[1:]
            boxes, labels, masks = [[0, 0, w, h]], [6], [torch.ones((h, w))]
            ys, xs = torch.nonzero(t[1] > 0.9, as_tuple=True)
            if len(ys):
                y0, y1, x0, x1 = int(ys.min()), int(ys.max()) + 1, int(xs.min()), int(xs.max()) + 1
                close = (y1 - y0) > 0.3 * h
                if not close or bool((t[0] > 0.9).any() & (t[2] < 0.1).any()):
                    m = torch.zeros((h, w))
                    m[y0:y1, x0:x1] = 1
                    boxes.append([x0, y0, x1, y1])
                    labels.append(1)
                    masks.append(m)
            outs.append({"boxes": torch.tensor(boxes, dtype=torch.float32), "labels": torch.tensor(labels),
                         "scores": torch.tensor([0.9] + [0.8] * (len(labels) - 1)),
                         "masks": torch.stack(masks)[:, None]})
        return outs


def test_head_pass_keeps_real_faces_and_drops_backs_of_heads():
    arch = {"min_size": 150, "max_size": 200}
    face, back = (np.full((600, 800, 3), 60, np.uint8) for _ in range(2))
    for im in (face, back):
        im[200:230, 390:414] = 255  # a head 30 px tall: 7 px at the working size
    face[212:216, 400:404] = (255, 255, 0)  # a feature only a close look resolves
    dets = predict.infer(_HeadModel(), [face, back], "cpu", arch, statue_label=6, face_label=1)
    for det in dets:  # the window: 2.5 x the face box, the photo's aspect, centred on it
        x0, y0, x1, y1 = det["head_window"]
        assert_allclose([(x0 + x1) / 2, (y0 + y1) / 2, y1 - y0], [402, 215, 600 / 8], atol=2)
    assert list(dets[1]["labels"]) == [6]  # from behind: the close look finds no face
    assert list(dets[0]["labels"]) == [6, 1]
    mask = predict.full_mask(dets[0]["masks"][1], dets[0]["size"]) > 0.5
    ys, xs = np.nonzero(mask)
    assert_allclose([xs.min(), xs.max() + 1, ys.min(), ys.max() + 1], [390, 414, 200, 230], atol=3)
    # without the face label: the statue pass's face stays
    assert list(predict.infer(_HeadModel(), [back], "cpu", arch, statue_label=6)[0]["labels"]) == [6, 1]
