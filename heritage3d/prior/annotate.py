"""``heritage3d annotate``: the prior's labels of unlabelled photos as a COCO file (polygons)
that CVAT imports, a starting training set for a person to correct."""
from __future__ import annotations

import tempfile
from pathlib import Path

import cv2
import numpy as np

from ..core.coco import coco_dataset, part_masks
from ..core.io import read_json, write_json
from ..core.labels import load_probs, load_schema


def polygons(mask: np.ndarray, min_area: float = 16.0) -> list[list[float]]:
    """(H, W) bool -> COCO polygons [[x0, y0, x1, y1, ...], ...] of its outer outlines
    (pixel-edge coordinates, simplified to 1 px); regions under ``min_area`` px are dropped."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out = []
    for c in contours:
        if cv2.contourArea(c) < min_area:
            continue
        c = cv2.approxPolyDP(c, 1.0, True).reshape(-1, 2)
        if len(c) >= 3:
            out.append([round(float(v), 1) for v in (c + 0.5).ravel()])
    return out


def annotations_of(labels: np.ndarray, image_id: int, schema, first_id: int) -> list[dict]:
    """Polygon annotations of one label map (H, W): one per part present, plus the statue."""
    anns = []
    for cat, m in part_masks(labels, schema):
        poly = polygons(m)
        if not poly:
            continue
        x, y, w, h = cv2.boundingRect(m.astype(np.uint8))
        anns.append({"id": first_id + len(anns), "image_id": image_id, "category_id": cat, "segmentation": poly,
                     "area": int(m.sum()), "bbox": [float(x), float(y), float(w), float(h)], "iscrowd": 0})
    return anns


def main(cfg, images: Path, out: Path) -> int:
    """Run the prior over ``images`` and write COCO ``out``; returns the number of annotations.
    Photos where it finds nothing are listed with no annotations."""
    from . import PriorConfig
    from . import main as prior

    cfg = PriorConfig.from_dict(cfg)
    schema = load_schema(cfg.labels)
    with tempfile.TemporaryDirectory() as tmp:
        seg = prior(cfg, images, Path(tmp) / "prior")
        records = read_json(seg / "segments.json")["images"]
        anns = []
        for r in records:
            if "probs" in r:
                p, ids = load_probs(seg / r["probs"])
                anns += annotations_of(ids.astype(np.uint8)[p.argmax(0)], r["id"], schema, len(anns) + 1)
    images_out = [{"id": r["id"], "file_name": r["file_name"], "width": r["width"], "height": r["height"]}
                  for r in records]
    write_json(Path(out), coco_dataset(images_out, anns, schema))
    return len(anns)
