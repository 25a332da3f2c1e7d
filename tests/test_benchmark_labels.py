"""The hand-drawn part labels of real photos (benchmarks/data/*_parts/): every label map
fits its photo as labelled, holds only schema ids, and every Sakharov photo has a statue
with at least one part. Rasterization rules are checked on a small scene with known answers."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageOps

from heritage3d.core.labels import BACKGROUND, BODY, load_schema

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "benchmarks" / "data"
SETS = {"saharov_parts": "photogrammetrycourse_saharov32", "buddha_parts": "alicevision_buddha_subset/buddha"}


def _module():
    spec = importlib.util.spec_from_file_location("parts_labels", DATA / "parts_labels.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


parts_labels = _module()


def test_polygon_mask_takes_pixels_whose_centre_is_inside():
    # the square [2, 5) x [1, 4) in pixel-edge coordinates covers columns 2..4, rows 1..3
    m = parts_labels.polygon_mask([[2, 1], [5, 1], [5, 4], [2, 4]], 6, 7)
    want = np.zeros((6, 7), bool)
    want[1:4, 2:5] = True
    assert (m == want).all()
    # a triangle over half a 10x10 block: about 50 of its 100 pixel centres (edge pixels +-10)
    t = parts_labels.polygon_mask([[0, 0], [10, 0], [0, 10]], 10, 10)
    assert abs(int(t.sum()) - 50) <= 10 and t[0, 0] and not t[9, 9]


def test_rasterize_rules_parts_over_body_clipped_ignore_apart():
    schema = load_schema()
    ids = {p.name: p.id for p in schema.parts}
    entry = {"width": 20, "height": 10, "orientation": "as-stored", "polygons": [
        {"label": "plinth", "points": [[0, 6], [20, 6], [20, 10], [0, 10]]},
        {"label": "statue", "points": [[5, 0], [15, 0], [15, 8], [5, 8]]},
        {"label": "face", "points": [[0, 0], [10, 0], [10, 3], [0, 3]]},  # overshoots the statue
        {"label": "ignore", "points": [[12, 2], [14, 2], [14, 4], [12, 4]]},
        {"label": "left_hand", "points": [[6, 5], [8, 5], [8, 7], [6, 7]]},  # hangs in front of the leg
        {"label": "left_leg", "points": [[5, 4], [9, 4], [9, 8], [5, 8]]}]}
    lab, ign = parts_labels.rasterize(entry, schema)
    assert lab.dtype == np.uint8 and lab.shape == (10, 20)
    assert (lab[0:3, 5:10] == ids["face"]).all()       # part inside the statue
    assert (lab[0:3, 0:5] == BACKGROUND).all()         # clipped outside it
    assert (lab[5:7, 6:8] == ids["left_hand"]).all()   # hand over leg, whatever the drawing order
    assert (lab[4:8, 5:9] != BODY).all() and (lab[4, 5:9] == ids["left_leg"]).all()
    assert (lab[4:8, 9:15] == BODY).all()               # statue without a part: body
    assert (lab[8:10, :] == ids["plinth"]).all() and (lab[6:8, 0:5] == ids["plinth"]).all()
    assert (lab[6:8, 9:15] == BODY).all()               # statue over plinth
    assert ign.sum() == 4 and ign[2:4, 12:14].all()  # inside the statue: kept
    with pytest.raises(ValueError, match="unknown label"):
        parts_labels.rasterize({**entry, "polygons": [{"label": "hat", "points": [[0, 0], [1, 0], [1, 1]]}]}, schema)


@pytest.mark.parametrize("folder", sorted(SETS))
def test_committed_maps_are_what_the_polygons_give(folder):
    """labels/ and ignore/ are rebuilt from polygons.json (no stale or hand-edited PNG)."""
    schema = load_schema()
    loaded = parts_labels.load_labels(DATA / folder)
    import json
    entries = json.loads((DATA / folder / "polygons.json").read_text())
    assert loaded and set(loaded) == set(entries)
    for name, (lab, ign, orientation) in loaded.items():
        e = entries[name]
        assert lab.shape == ign.shape == (e["height"], e["width"]) and lab.dtype == np.uint8
        assert orientation == e["orientation"]
        valid = {BODY, BACKGROUND} | {p.id for p in schema.parts}
        assert set(np.unique(lab).tolist()) <= valid, name
        if any(p["label"] == "statue" for p in e["polygons"]):
            want, want_ign = parts_labels.rasterize(e, schema)
            assert (lab == want).all() and (ign == want_ign).all(), name


@pytest.mark.parametrize("folder", sorted(SETS))
def test_label_maps_fit_the_upright_photos(folder, shared_data):
    src = shared_data / SETS[folder]
    for name, (lab, ign, orientation) in parts_labels.load_labels(DATA / folder).items():
        im = Image.open(src / name)
        if orientation == "exif-upright":
            im = ImageOps.exif_transpose(im)
        assert lab.shape == (im.height, im.width), name


def test_every_saharov_photo_has_a_statue_with_a_part():
    schema = load_schema()
    inside = [p.id for p in schema.parts if p.in_statue]
    loaded = parts_labels.load_labels(DATA / "saharov_parts")
    assert len(loaded) >= 10
    for name, (lab, ign, orientation) in loaded.items():
        assert orientation == "exif-upright"
        statue = schema.statue_mask(lab)
        assert 0.02 < statue.mean() < 0.3, name        # the figure is a fifth of the photo height
        assert np.isin(lab, inside).sum() > 100, name   # at least one part, of some size


def test_buddha_labels_keep_the_statue_masks():
    masks = DATA / "buddha_statue_masks"
    for name, (lab, ign, orientation) in parts_labels.load_labels(DATA / "buddha_parts").items():
        statue = np.asarray(Image.open(masks / name)) > 127
        assert orientation == "as-stored"
        assert ((lab != BACKGROUND) == statue).all(), name
