import cv2
import numpy as np
import pytest

from heritage3d.capture.masks import (MaskSource, border_contact, dilate, keypoint_mask, mask_box,
                                      statue_masks)
from heritage3d.core.errors import InputError


def _square(h=60, w=80):
    m = np.zeros((h, w), bool)
    m[20:30, 30:40] = True
    return m


def test_mask_box_and_border_contact():
    m = _square()
    assert mask_box(m) == (30, 20, 40, 30)
    assert border_contact(m) == 0.0
    m2 = np.zeros((60, 80), bool)
    m2[10:50, 70:80] = True  # cut by the right border over its full height
    assert border_contact(m2) == pytest.approx(1.0)
    assert mask_box(np.zeros((5, 5), bool)) is None


def test_dilate_grows_by_the_margin():
    grown = dilate(_square(), 3)
    assert mask_box(grown) == (27, 17, 43, 33)
    assert dilate(_square(), 0).sum() == 100


def _write_images(folder, names, shape=(60, 80)):
    folder.mkdir()
    for n in names:
        cv2.imwrite(str(folder / n), np.full(shape + (3,), 100, np.uint8))


@pytest.mark.parametrize("kind", ["labels", "binary", "seg"])
def test_statue_masks_from_each_source_kind(tmp_path, kind):
    names = ["a.jpg", "b.jpg"]
    _write_images(tmp_path / "images", names)
    src = tmp_path / "src"
    src.mkdir()
    m = _square()
    for n in names:
        stem = n[:-4]
        if kind == "labels":  # synth convention: part ids, 255 not statue
            lab = np.full(m.shape, 255, np.uint8)
            lab[m] = 0
            lab[20:22, 30:32] = 1
            cv2.imwrite(str(src / f"{stem}.png"), lab)
        elif kind == "binary":
            cv2.imwrite(str(src / f"{stem}.png"), m.astype(np.uint8) * 255)
        else:
            (src / "probs").mkdir(exist_ok=True)
            bg = np.where(m, 10, 240).astype(np.uint8)  # background probability x 255
            np.savez(src / "probs" / f"{stem}.npz", probs=np.stack([bg, 255 - bg]), label_ids=[255, 0])
    assert MaskSource(src).kind == kind
    out = statue_masks(src, tmp_path / "masks", dilate_px=2, images=tmp_path / "images")
    files = sorted(p.name for p in out.iterdir())
    assert files == ["a.jpg.png", "b.jpg.png"]  # COLMAP: <image name>.png
    colmap_mask = cv2.imread(str(out / "a.jpg.png"), cv2.IMREAD_GRAYSCALE)
    assert set(np.unique(colmap_mask)) == {0, 255}
    assert mask_box(colmap_mask > 0) == (28, 18, 42, 32)


def test_mask_resized_to_the_image(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    cv2.imwrite(str(src / "a.png"), _square().astype(np.uint8) * 255)
    m = MaskSource(src).get("a.jpg", (120, 160))
    assert m.shape == (120, 160) and mask_box(m) == (60, 40, 80, 60)


def test_missing_mask_folder_is_a_one_line_error(tmp_path):
    with pytest.raises(InputError, match="mask folder not found"):
        MaskSource(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no .png masks"):
        MaskSource(tmp_path / "empty")


def test_box_keypoint_mask_is_the_grown_bounding_box():
    m = np.zeros((60, 80), bool)
    m[20:30, 30:32] = True
    m[28:30, 30:40] = True  # an L shape: its box is 10 x 10
    keep = keypoint_mask(m, 2, "box")
    assert keep.dtype == np.uint8 and set(np.unique(keep)) == {0, 255}
    assert mask_box(keep > 0) == (28, 18, 42, 32) and (keep > 0).sum() == 14 * 14
    assert (keypoint_mask(m, 2, "mask") > 0).sum() < (keep > 0).sum()
    with pytest.raises(InputError, match="mask or box"):
        keypoint_mask(m, 2, "circle")


def test_default_margin_is_relative_to_the_image(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    m = np.zeros((100, 200), bool)
    m[40:60, 90:110] = True
    cv2.imwrite(str(src / "a.png"), m.astype(np.uint8) * 255)
    out = statue_masks(src, tmp_path / "masks")
    keep = cv2.imread(str(out / "a.jpg.png"), cv2.IMREAD_GRAYSCALE) > 0
    assert mask_box(keep) == (50, 0, 150, 100)  # grown by 0.2 x 200 = 40 px, clipped to the image


def test_seg_masks_find_the_background_channel_by_label_ids(tmp_path):
    """probs/*.npz channels are named by label_ids, in no promised order: the statue is
    where the channel labelled 255 is below one half, wherever that channel is."""
    from heritage3d.capture.masks import MaskSource as StatueMasks
    from heritage3d.core.errors import InputError

    (tmp_path / "probs").mkdir()
    bg = np.zeros((1, 4, 6), np.uint8)
    bg[0, :, :3] = 255  # left half background
    body = 255 - bg
    np.savez(tmp_path / "probs" / "a.npz", probs=np.concatenate([body, bg, np.zeros_like(bg)]),
             label_ids=np.array([0, 255, 1], np.int32))
    mask = StatueMasks(tmp_path).get("a.jpg")
    assert mask[:, 3:].all() and not mask[:, :3].any()
    np.savez(tmp_path / "probs" / "b.npz", probs=np.concatenate([body, bg]), label_ids=np.array([0, 1], np.int32))
    with pytest.raises(InputError, match="b.npz: label_ids \\[0, 1\\] must hold the background 255 once"):
        StatueMasks(tmp_path).get("b.jpg")
