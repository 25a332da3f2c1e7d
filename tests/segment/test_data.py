import json
import logging

import cv2
import numpy as np
import pytest

from heritage3d.core.errors import InputError
from heritage3d.core.labels import load_schema
from heritage3d.segment.data import AspectRatioBatchSampler, CocoSegmentation, read_coco, split_ids
from heritage3d.segment.model import class_names


def _coco(tmp_path, categories, anns, size=(40, 30), name="a.png", write_image=True):
    w, h = size
    if write_image:
        cv2.imwrite(str(tmp_path / name), np.full((h, w, 3), 128, np.uint8))
    data = {"images": [{"id": 1, "file_name": name, "width": w, "height": h}],
            "annotations": anns, "categories": categories}
    p = tmp_path / "ann.json"
    p.write_text(json.dumps(data))
    return p


def test_synth_photos_map_to_model_labels(photos):
    schema = load_schema()
    ds = CocoSegmentation(photos / "images", photos / "train.json", schema)
    assert len(ds) == 6
    img, t = ds[0]
    assert img.shape[0] == 3 and img.shape[1:] == t["masks"].shape[1:] == (96, 128)
    names = class_names(schema)
    assert names[int(t["labels"][-1])] == "statue"  # synth writes the statue instance last
    # the statue box holds every part box but the plinth's (a part outside the statue)
    sb = t["boxes"][-1]
    inside = t["boxes"][t["labels"] != names.index("plinth")]
    assert (inside[:, :2] >= sb[:2]).all() and (inside[:, 2:] <= sb[2:]).all()


def test_category_ids_matched_by_name_not_id(tmp_path):
    # a CVAT-style export numbering categories its own way
    cats = [{"id": 10, "name": "statue"}, {"id": 11, "name": "right_hand"}]
    anns = [{"id": 1, "image_id": 1, "category_id": 11, "segmentation": [[5, 5, 15, 5, 15, 15, 5, 15]]}]
    ds = CocoSegmentation(tmp_path, _coco(tmp_path, cats, anns), load_schema())
    assert ds.cat_to_label == {10: 7, 11: 3}  # model labels: parts 1..6 (plinth 6), statue 7
    _, t = ds[0]
    assert t["labels"].tolist() == [3] and t["boxes"].tolist() == [[5.0, 5.0, 15.0, 15.0]]


def test_crowd_instances_stay_with_negated_labels(tmp_path):
    cats = [{"id": 10, "name": "statue"}, {"id": 11, "name": "right_hand"}]
    anns = [{"id": 1, "image_id": 1, "category_id": 10, "segmentation": [[2, 2, 30, 2, 30, 25, 2, 25]]},
            {"id": 2, "image_id": 1, "category_id": 11, "iscrowd": 1,
             "segmentation": [[5, 5, 15, 5, 15, 15, 5, 15]]}]
    _, t = CocoSegmentation(tmp_path, _coco(tmp_path, cats, anns), load_schema())[0]
    assert t["labels"].tolist() == [7, -3] and t["iscrowd"].tolist() == [0, 1]
    assert t["boxes"][1].tolist() == [5.0, 5.0, 15.0, 15.0]


def test_unknown_category_is_named(tmp_path):
    cats = [{"id": 1, "name": "statue"}, {"id": 2, "name": "tail"}, {"id": 3, "name": "wing"}]
    with pytest.raises(InputError, match="tail, wing"):
        CocoSegmentation(tmp_path, _coco(tmp_path, cats, []), load_schema())


def test_image_without_annotations(tmp_path):
    ds = CocoSegmentation(tmp_path, _coco(tmp_path, [{"id": 1, "name": "face"}], []), load_schema())
    _, t = ds[0]
    assert t["boxes"].shape == (0, 4) and t["masks"].shape == (0, 30, 40)


def test_polygon_outside_image_is_clipped(tmp_path, caplog):
    anns = [{"id": 1, "image_id": 1, "category_id": 1, "segmentation": [[-10, -10, 20, -10, 20, 10, -10, 10]]}]
    ds = CocoSegmentation(tmp_path, _coco(tmp_path, [{"id": 1, "name": "face"}], anns), load_schema())
    with caplog.at_level(logging.WARNING, logger="heritage3d"):
        _, t = ds[0]
    assert "clipped" in caplog.text
    assert t["boxes"].tolist() == [[0.0, 0.0, 20.0, 10.0]]


def test_missing_image_is_named(tmp_path):
    p = _coco(tmp_path, [{"id": 1, "name": "face"}], [], name="gone.jpg", write_image=False)
    with pytest.raises(InputError, match="missing.*gone.jpg"):
        CocoSegmentation(tmp_path, p, load_schema())


def test_undecodable_image(tmp_path):
    p = _coco(tmp_path, [{"id": 1, "name": "face"}], [], name="bad.jpg", write_image=False)
    (tmp_path / "bad.jpg").write_bytes(b"not a jpeg at all")
    with pytest.raises(InputError, match="bad.jpg: cannot decode image"):
        CocoSegmentation(tmp_path, p, load_schema())


def test_malformed_json(tmp_path):
    p = tmp_path / "x.json"
    p.write_text('{"images": [')
    with pytest.raises(InputError, match="x.json: malformed JSON"):
        read_coco(p)
    p.write_text('{"images": []}')
    with pytest.raises(InputError, match="not a COCO instances file"):
        read_coco(p)


def test_aspect_ratio_batches_do_not_mix_orientation():
    ratios = [4 / 3, 3 / 4, 4 / 3, 3 / 4, 4 / 3, 16 / 9, 4 / 3]
    s = AspectRatioBatchSampler(ratios, 2, seed=1)
    batches = list(s)
    assert sorted(i for b in batches for i in b) == list(range(7)) and len(batches) == len(s)
    for b in batches:
        assert len({ratios[i] > 1 for i in b}) == 1


def test_split_ids_is_seeded():
    data = {"images": [{"id": i} for i in range(1, 11)]}
    tr, va = split_ids(data, 0.2, 0)
    assert len(va) == 2 and sorted(tr + va) == list(range(1, 11)) and split_ids(data, 0.2, 0) == (tr, va)
