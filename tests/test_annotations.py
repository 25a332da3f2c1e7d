"""The shipped sample COCO file validates against the label schema."""
from pathlib import Path

import cv2
from pycocotools.coco import COCO

from heritage3d.core.labels import load_schema

SAMPLE = Path(__file__).resolve().parents[1] / "annotations" / "sample"


def test_sample_coco_validates():
    schema = load_schema()
    coco = COCO(str(SAMPLE / "annotations.json"))
    names = {c["name"] for c in coco.loadCats(coco.getCatIds())}
    assert names <= set(schema.by_name) and "statue" in names
    for img in coco.loadImgs(coco.getImgIds()):
        im = cv2.imread(str(SAMPLE / "images" / img["file_name"]))
        assert im is not None and im.shape[:2] == (img["height"], img["width"])
        anns = coco.loadAnns(coco.getAnnIds(imgIds=img["id"]))
        statue = [coco.annToMask(a) for a in anns if coco.cats[a["category_id"]]["name"] == "statue"]
        assert len(statue) == 1
        for a in anns:
            m = coco.annToMask(a).astype(bool)
            assert m.any()
            # every part lies inside the statue outline (up to polygon rasterisation)
            assert (m & ~statue[0].astype(bool)).sum() <= 0.05 * m.sum() + 10
