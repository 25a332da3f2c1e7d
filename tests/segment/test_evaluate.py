import math

import pytest

from numpy.testing import assert_allclose

from heritage3d.core.io import read_json
from heritage3d.segment import evaluate
from heritage3d.segment.evaluate import coco_metrics, format_table


def test_perfect_detections_score_one(photos):
    gt = read_json(photos / "val.json")
    results = [{"image_id": a["image_id"], "category_id": a["category_id"], "segmentation": a["segmentation"],
                "bbox": a["bbox"], "score": 1.0} for a in gt["annotations"]]
    m = coco_metrics(gt, results, [im["id"] for im in gt["images"]])
    for k in ("bbox_AP", "bbox_AP50", "segm_AP", "segm_AP75", "segm_AP_statue", "segm_AP50_left_leg"):
        assert_allclose(m[k], 1.0, atol=1e-6, err_msg=k)


def test_wrong_class_scores_zero(photos):
    gt = read_json(photos / "val.json")
    statue = next(c["id"] for c in gt["categories"] if c["name"] == "statue")
    face = next(c["id"] for c in gt["categories"] if c["name"] == "face")
    results = [{"image_id": a["image_id"], "category_id": face, "segmentation": a["segmentation"],
                "bbox": a["bbox"], "score": 1.0} for a in gt["annotations"] if a["category_id"] == statue]
    m = coco_metrics(gt, results, [im["id"] for im in gt["images"]])
    assert m["segm_AP_statue"] == 0 and m["segm_AP_face"] == 0


def test_evaluate_main_on_tiny_model(photos, tiny_run):
    m = evaluate.main({"device": "cpu"}, tiny_run[1], photos / "images", photos / "val.json")
    assert m["images"] == 2 and 0 <= m["segm_AP50"] <= 1
    table = format_table(m, __import__("heritage3d.core.labels", fromlist=["x"]).load_schema())
    assert "segm" in table and "left_hand" in table
    _check_ranges(m, read_json(photos / "val.json"))


def _check_ranges(m: dict, gt: dict) -> None:
    """Every figure is in [0, 1], except where its ground truth is absent: -1 (COCOeval) for
    an area range without GT objects, NaN for a class without GT instances."""
    cats = {c["id"]: c["name"] for c in gt["categories"]}
    present = {cats[a["category_id"]] for a in gt["annotations"]}
    areas = [a["area"] for a in gt["annotations"]]
    have = {"APs": any(a < 32 ** 2 for a in areas), "APm": any(32 ** 2 <= a < 96 ** 2 for a in areas),
            "APl": any(a >= 96 ** 2 for a in areas)}
    checked = 0
    for kind in ("bbox", "segm"):
        for key in ("AP", "AP50", "AP75", "APs", "APm", "APl"):
            v = m[f"{kind}_{key}"]
            assert (0 <= v <= 1) if have.get(key, True) else v == -1, (kind, key, v)
            checked += 1
        for name in cats.values():
            for t in ("", "50"):
                v = m[f"{kind}_AP{t}_{name}"]
                assert (0 <= v <= 1) if name in present else math.isnan(v), (kind, t, name, v)
                checked += 1
    assert checked == 2 * (6 + 2 * len(cats))


def test_ranges_check_refuses_a_missing_or_invented_figure():
    gt = {"categories": [{"id": 1, "name": "face"}, {"id": 2, "name": "left_hand"}],
          "annotations": [{"category_id": 1, "area": 50 * 50}]}
    m = {f"{k}_{s}": 0.5 for k in ("bbox", "segm") for s in ("AP", "AP50", "AP75", "APm")}
    m.update({f"{k}_{s}": -1.0 for k in ("bbox", "segm") for s in ("APs", "APl")})
    m.update({f"{k}_AP{t}_face": 0.5 for k in ("bbox", "segm") for t in ("", "50")})
    m.update({f"{k}_AP{t}_left_hand": float("nan") for k in ("bbox", "segm") for t in ("", "50")})
    _check_ranges(m, gt)
    for key, bad in (("segm_AP", float("nan")), ("segm_AP", -1.0), ("bbox_APs", 0.0), ("segm_AP_left_hand", 0.0),
                     ("segm_AP50_face", float("nan"))):
        with pytest.raises(AssertionError):
            _check_ranges({**m, key: bad}, gt)
