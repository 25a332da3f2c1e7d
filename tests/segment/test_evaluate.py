import math

from numpy.testing import assert_allclose

from heritage3d.io import read_json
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
    table = format_table(m, __import__("heritage3d.labels", fromlist=["x"]).load_schema())
    assert "segm" in table and "left_hand" in table
    assert all(not isinstance(v, float) or math.isnan(v) or 0 <= v <= 1 or v == -1 for v in m.values())
