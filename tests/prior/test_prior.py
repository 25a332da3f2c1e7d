"""The pose prior on real photos with known answers (tests/prior/data: crops of two Sakharov
photos, front and back) and on photos without a figure."""
from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
from PIL import Image

from heritage3d.core.errors import InputError
from heritage3d.core.labels import load_schema, load_probs
from heritage3d.prior import PriorConfig, label_photo, main
from heritage3d.prior.blaze import Roi, ssd_anchors
from heritage3d.prior.models import installed, model_path

from .conftest import DATA

pytestmark = pytest.mark.skipif(not installed(), reason="pose-prior models not installed (heritage3d install-models)")

SCHEMA = load_schema(None)
IDS = np.array([255, 0, *SCHEMA.part_ids])


def _photo(name: str) -> np.ndarray:
    return np.asarray(Image.open(DATA / name).convert("RGB"))


def _labels(rgb: np.ndarray, **conf) -> tuple[np.ndarray, dict]:
    probs, _, rec, _ = label_photo(rgb, PriorConfig.from_dict(conf), SCHEMA)
    assert probs is not None, rec
    return IDS.astype(np.uint8)[probs.argmax(0)], rec


def _centroid(labels: np.ndarray, name: str) -> np.ndarray:
    ys, xs = np.nonzero(labels == SCHEMA[name].id)
    assert len(xs) > 30, f"no {name}"
    return np.array([xs.mean(), ys.mean()])


@pytest.fixture(scope="module")
def front():
    rgb = _photo("img_3031_crop.jpg")
    return rgb, *_labels(rgb)


def test_front_view_has_face_on_the_head_and_legs_on_their_anatomical_sides(front):
    rgb, labels, rec = front
    statue = labels != 255
    ys, xs = np.nonzero(statue)
    # the figure: x 35..115 %, y 25..330 of the 368 x 700 crop's upper part (drawn by eye)
    assert 0.10 < statue.mean() < 0.35
    face = _centroid(labels, "face")
    assert face[1] < ys.min() + 0.12 * np.ptp(ys), "the face is at the top of the figure"
    assert abs(face[0] - xs.mean()) < 0.25 * np.ptp(xs)
    left, right = _centroid(labels, "left_leg"), _centroid(labels, "right_leg")
    assert left[0] > right[0], "seen from the front, the statue's left leg is on the photo's right"
    assert min(left[1], right[1]) > ys.min() + 0.45 * np.ptp(ys), "legs are in the lower half"
    assert (rec["face"] or 0) >= 0.5 or rec["facing"]


def test_back_view_gets_no_face_and_mirrored_legs():
    labels, rec = _labels(_photo("img_3043_crop.jpg"))
    assert not (labels == SCHEMA["face"].id).any(), "no face on the back of a head"
    assert rec["face"] is None and not rec["facing"]
    assert _centroid(labels, "left_leg")[0] < _centroid(labels, "right_leg")[0]


@pytest.mark.parametrize("turn", [cv2.ROTATE_90_CLOCKWISE, cv2.ROTATE_180])
def test_a_turned_photo_is_found_upright(front, turn):
    rgb, upright, _ = front
    labels, rec = _labels(cv2.rotate(rgb, turn))
    back = cv2.rotate(labels, {cv2.ROTATE_90_CLOCKWISE: cv2.ROTATE_90_COUNTERCLOCKWISE,
                               cv2.ROTATE_180: cv2.ROTATE_180}[turn])
    expect = {cv2.ROTATE_90_CLOCKWISE: 90, cv2.ROTATE_180: 180}[turn]
    assert abs((rec["rotation_deg"] - expect + 180) % 360 - 180) < 30
    a, b = upright != 255, back != 255
    assert (a & b).sum() / (a | b).sum() > 0.8, "the same statue, turned back"
    np.testing.assert_allclose(_centroid(back, "face"), _centroid(upright, "face"), atol=15)


@pytest.mark.parametrize("kind", ["wall", "noise", "tiny"])
def test_no_person_gives_no_parts(kind, tmp_path):
    rng = np.random.default_rng(0)
    rgb = {"wall": np.full((480, 640, 3), (180, 120, 90), np.uint8),
           "noise": rng.integers(0, 256, (480, 640, 3), dtype=np.uint8),
           "tiny": np.zeros((1, 1, 3), np.uint8)}[kind]
    probs, weight, rec, pose = label_photo(rgb, PriorConfig(), SCHEMA)
    assert probs is None and weight is None and pose is None and rec["found"] is None


def test_stage_writes_segment_format_and_skips_photos_without_figure(tmp_path):
    imgs = tmp_path / "images"
    imgs.mkdir()
    Image.open(DATA / "img_3031_crop.jpg").save(imgs / "front.jpg")
    Image.fromarray(np.full((200, 300, 3), 128, np.uint8)).save(imgs / "wall.png")
    out = main(None, imgs, tmp_path / "prior")
    seg = json.loads((out / "segments.json").read_text())
    assert seg["found"] == 1
    assert [r["found"] for r in seg["images"]] == ["figure", None]
    assert not (out / "probs" / "wall.npz").exists()
    p, ids = load_probs(out / "probs" / "front.npz")
    assert p.shape[1:] == (700, 368) and list(ids) == IDS.tolist()
    np.testing.assert_allclose(p.sum(0), 1, atol=0.02)
    with np.load(out / "probs" / "front.npz") as z:
        assert z["weight"].shape == (700, 368) and z["weight"].min() == 255


def test_roi_maps_crop_and_photo_points_both_ways():
    roi = Roi(120.0, 80.0, 64.0, 0.7)
    q = np.array([[0.0, 0.0], [128.0, 64.0], [37.5, 200.0]])
    np.testing.assert_allclose(roi.to_crop(roi.to_image(q, 256), 256), q, atol=1e-9)
    img = np.zeros((200, 300, 3), np.uint8)
    img[78:83, 118:123] = 255  # a dot at the crop's centre
    crop = roi.crop(img, 64)
    assert crop[30:34, 30:34].mean() > 0.5 and crop[:10, :10].max() == 0


def test_anchor_counts_match_the_networks():
    assert len(ssd_anchors(224, [8, 16, 32], [2, 2, 6])) == 2254  # pose_detection
    assert len(ssd_anchors(192, [4], [1])) == 2304  # face_detection_full_range


def test_missing_model_names_the_package(monkeypatch, tmp_path):
    monkeypatch.setenv("HERITAGE3D_MODELS", str(tmp_path))
    monkeypatch.setattr("heritage3d.prior.models._mediapipe_root", lambda: None)
    with pytest.raises(InputError, match=r"install-models.*mediapipe==0\.10\.21"):
        model_path("pose_detection.tflite")


def test_a_pose_with_short_or_unseen_legs_is_no_figure():
    from heritage3d.prior.blaze import Pose
    from heritage3d.prior.figure import has_legs

    lm = np.zeros((39, 2))
    lm[[11, 12]] = [[40, 20], [60, 20]]  # shoulders
    lm[[23, 24]] = [[42, 60], [58, 60]]  # hips: torso 40 px
    lm[[25, 26]] = [[42, 90], [58, 90]]
    lm[[27, 28]] = [[42, 120], [58, 120]]  # ankles: legs 60 px
    mask = np.zeros((200, 100), np.float32)
    mask[10:130, 30:70] = 1
    pose = Pose(lm, np.zeros(39), np.full(39, 0.8), np.ones(39), 1.0, mask, Roi(50, 70, 150))
    assert has_legs(pose)
    assert not has_legs(Pose(lm, pose.depth, np.full(39, 0.05), pose.presence, 1.0, mask, pose.roi))  # unseen
    short = lm.copy()
    short[[25, 26, 27, 28], 1] = [70, 70, 80, 80]  # legs 20 px: a head read as a body
    assert not has_legs(Pose(short, pose.depth, pose.visibility, pose.presence, 1.0, mask, pose.roi))
    off = mask.copy()
    off[85:] = 0  # knees and ankles off the statue
    assert not has_legs(Pose(lm, pose.depth, pose.visibility, pose.presence, 1.0, off, pose.roi))


def test_annotate_writes_coco_polygons_that_match_the_labels(tmp_path):
    from pycocotools.coco import COCO

    from heritage3d.core.coco import decode_mask
    from heritage3d.prior.annotate import main as annotate

    imgs = tmp_path / "images"
    imgs.mkdir()
    shutil.copy(DATA / "img_3031_crop.jpg", imgs / "front.jpg")
    out = tmp_path / "start.json"
    assert annotate(None, imgs, out) >= 3
    coco = COCO(str(out))  # loads as COCO 1.0
    labels, _ = _labels(_photo("img_3031_crop.jpg"))
    for ann in coco.loadAnns(coco.getAnnIds()):
        assert ann["iscrowd"] == 0 and isinstance(ann["segmentation"], list)
        m = decode_mask(ann["segmentation"], 700, 368)
        want = (labels != 255) if ann["category_id"] == SCHEMA.statue.id else labels == ann["category_id"]
        assert (m & want).sum() / (m | want).sum() > 0.8, ann["category_id"]
