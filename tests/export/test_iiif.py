"""``export --format iiif``: a IIIF Presentation 3 manifest that iiif-prezi3 loads back, one
canvas per registered photo, one tagging annotation per part seen in the photo, whose SVG
polygon rasterises to the propagated label map (IoU >= 0.9)."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pandas as pd
import pytest

from heritage3d import export
from heritage3d.core.colmap_io import read_views
from heritage3d.core.labels import load_schema
from heritage3d.export.iiif import outlines, raster
from heritage3d.testing.svg import fill, polygons_of

BASE = "http://127.0.0.1:8123/iiif/"


@pytest.fixture
def manifest(ws):
    export.main({"iiif_base_url": BASE}, ws, formats=["iiif"])
    return json.loads((ws / "exports" / "iiif" / "manifest.json").read_text())


def test_outline_of_a_mask_with_a_hole_rasterises_back_exactly():
    mask = np.zeros((40, 50), bool)
    mask[5:30, 8:40] = True
    mask[12:20, 15:25] = False  # a hole
    mask[33, 45] = True  # a lone pixel
    polys = outlines(mask)
    assert len(polys) == 3
    np.testing.assert_array_equal(raster(polys, 50, 40), mask)
    np.testing.assert_array_equal(fill(polys, 50, 40), mask)
    # vertices lie within 1/8 px of the pixel edges: the outer square spans x 8..40, y 5..30
    outer = max(polys, key=lambda p: np.ptp(p[:, 0]))
    np.testing.assert_allclose([outer[:, 0].min(), outer[:, 0].max(), outer[:, 1].min(), outer[:, 1].max()],
                               [8, 40, 5, 30], atol=0.13)


def test_manifest_loads_back_with_one_canvas_per_registered_photo(ws, manifest):
    from iiif_prezi3 import Manifest

    loaded = Manifest(**manifest)
    assert json.loads(loaded.json()) == manifest
    views = read_views(ws / "dense" / "sparse")
    assert [c["label"]["none"][0] for c in manifest["items"]] == sorted(views)
    for canvas in manifest["items"]:
        name = canvas["label"]["none"][0]
        image = canvas["items"][0]["items"][0]
        assert image["motivation"] == "painting" and image["target"] == canvas["id"]
        assert (canvas["width"], canvas["height"]) == (views[name].width, views[name].height)
        path = ws / "exports" / "iiif" / image["body"]["id"][len(BASE):]
        assert cv2.imread(str(path)).shape[:2] == (canvas["height"], canvas["width"])
    links = {r["format"]: r["id"] for r in manifest["rendering"] + manifest["seeAlso"]}
    assert links == {"model/gltf-binary": BASE + "model.glb", "text/csv": BASE + "parts.csv"}
    assert (ws / "exports" / "iiif" / "model.glb").stat().st_size > 1000
    assert (ws / "exports" / "iiif" / "parts.csv").read_text() == (ws / "model" / "parts.csv").read_text()


def test_every_visible_part_is_annotated_and_its_polygon_matches_the_label_map(ws, manifest):
    table = pd.read_csv(ws / "model" / "parts.csv").set_index("part_id")
    ious, checked = [], 0
    for canvas in manifest["items"]:
        stem = canvas["label"]["none"][0].rsplit(".", 1)[0]
        labels = cv2.imread(str(ws / "model" / "views" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
        statue, *annos = canvas["annotations"][0]["items"]
        # first the statue's outline: body and parts, stroked only
        assert statue["id"] == canvas["id"] + "/statue" and statue["body"][0]["value"] == "statue"
        assert 'fill-opacity="0"' in statue["target"]["selector"]["value"]
        drawn, truth = fill(polygons_of(statue["target"]["selector"]["value"]), labels.shape[1], labels.shape[0]), \
            load_schema().statue_mask(labels)  # body and parts, not the plinth
        assert (drawn & truth).sum() / (drawn | truth).sum() >= 0.99, stem
        by_label: dict[int, list] = {}
        for a in annos:
            assert a["motivation"] == "tagging"
            bodies = {b["purpose"]: b["value"] for b in a["body"] if b["purpose"] != "tagging"}
            tags = [b["value"] for b in a["body"] if b["purpose"] == "tagging"]
            pid = int(bodies["identifying"].split("=")[1])
            row = table.loc[pid]
            assert tags[0] == row["name"]
            side = row["label"].split("_")[0]
            assert tags[1:] == ([side] if side in ("left", "right") else [])
            assert float(bodies["assessing"].split("=")[1]) == pytest.approx(row["mean_confidence"], abs=1e-4)
            sel = a["target"]["selector"]
            assert a["target"]["source"]["id"] == canvas["id"] and sel["type"] == "SvgSelector"
            by_label.setdefault(int(row["label_id"]), []).extend(polygons_of(sel["value"]))
        visible = {int(v) for v in np.unique(labels) if v not in (0, 255)}
        assert set(by_label) == visible, (stem, sorted(by_label), sorted(visible))
        for lab, polys in by_label.items():
            drawn, truth = fill(polys, labels.shape[1], labels.shape[0]), labels == lab
            ious.append((drawn & truth).sum() / (drawn | truth).sum())
            checked += 1
    assert checked >= 3 * len(manifest["items"])
    assert min(ious) >= 0.9 and np.median(ious) >= 0.99, sorted(ious)[:5]
