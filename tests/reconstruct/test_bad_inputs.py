"""Bad photo sets of ``heritage3d reconstruct``, one row each: the one-line error and no
workspace left; and the documented fallbacks of the photo listing (unreadable, tiny and
identical photos skipped with a warning, mixed sizes and orientations, a 100 MP photo)."""
from __future__ import annotations

import logging
import shutil

import cv2
import numpy as np
import pytest
from PIL import Image

from heritage3d.reconstruct import images as photos
from heritage3d.reconstruct.sfm.mapper import list_images


def _noise(path, w=160, h=120, seed=0):
    rng = np.random.default_rng(seed)
    cv2.imwrite(str(path), rng.integers(0, 255, (h, w, 3), np.uint8))
    return path


def _folder(t, n=0, copies=0, junk=0, tiny=0):
    """``n`` different photos, ``copies`` byte-identical copies of the first, ``junk``
    undecodable files and ``tiny`` 1x1 PNGs."""
    d = t / "photos"
    d.mkdir()
    for i in range(n):
        _noise(d / f"p{i}.jpg", seed=i)
    for i in range(copies):
        shutil.copy(d / "p0.jpg", d / f"p0_copy{i}.jpg")
    for i in range(junk):
        (d / f"junk{i}.jpg").write_bytes(b"not an image")
    for i in range(tiny):
        cv2.imwrite(str(d / f"tiny{i}.png"), np.zeros((1, 1, 3), np.uint8))
    return d


CASES = {
    "five_copies_of_one_photo": (lambda t: _folder(t, 1, copies=4),
                                 "only 1 different photo(s) among 5 (the others are identical copies, e.g. "
                                 "p0_copy0.jpg = p0.jpg); identical photos have no baseline"),
    "three_copies_and_junk": (lambda t: _folder(t, 1, copies=2, junk=2), "only 1 different photo(s) among 3"),
    "two_readable_photos_and_junk": (lambda t: _folder(t, 2, junk=3), "2 readable image(s), need at least 3"),
    "only_1x1_photos": (lambda t: _folder(t, 0, tiny=4), "0 readable image(s), need at least 3"),
    "no_image_files": (lambda t: _folder(t, 0) and (t / "photos" / "notes.txt").write_text("x") and t / "photos",
                       "no image files"),
    "not_a_folder": (lambda t: t / "nowhere", "not a folder of images"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_photo_set_gives_one_line_and_no_workspace(case, tmp_path, one_line_error):
    setup, message = CASES[case]
    one_line_error(["reconstruct", setup(tmp_path), "-w", tmp_path / "ws"], message, absent=[tmp_path / "ws"])


def test_unreadable_and_tiny_photos_are_skipped_copies_warned_about(tmp_path, caplog):
    d = _folder(tmp_path, 4, copies=2, junk=1, tiny=1)
    with caplog.at_level(logging.WARNING, logger="heritage3d"):
        names, infos = list_images(d)
    assert names == ["p0.jpg", "p0_copy0.jpg", "p0_copy1.jpg", "p1.jpg", "p2.jpg", "p3.jpg"]
    assert sorted(infos) == names
    assert "skipping 2 unreadable image(s) or smaller than 32 px" in caplog.text
    assert "junk0.jpg, tiny0.png" in caplog.text
    assert "2 photo(s) are identical copies of others and add no baseline: p0_copy0.jpg = p0.jpg, " \
           "p0_copy1.jpg = p0.jpg" in caplog.text


def test_mixed_orientations_and_sizes_get_upright_sizes_and_own_cameras(tmp_path):
    d = _folder(tmp_path, 3)
    _noise(d / "big.jpg", 320, 240, seed=7)
    im = Image.fromarray(np.random.default_rng(8).integers(0, 255, (120, 160, 3), np.uint8))
    exif = Image.Exif()
    exif[photos.EXIF_ORIENTATION] = 6  # stored landscape, shown portrait
    im.save(d / "turned.jpg", exif=exif)
    names, infos = list_images(d)
    assert infos["turned.jpg"].size == (120, 160) and infos["big.jpg"].size == (320, 240)
    groups = {tuple(ns) for ns, _ in photos.camera_groups(infos)}
    assert groups == {("p0.jpg", "p1.jpg", "p2.jpg"), ("big.jpg",), ("turned.jpg",)}


def test_a_100_megapixel_photo_is_read_reduced_and_copied_at_max_photo_size(tmp_path):
    d = _folder(tmp_path, 3)
    big = np.zeros((8660, 11547, 3), np.uint8)  # 100.0 MP
    big[::97] = 255
    cv2.imwrite(str(d / "huge.jpg"), big, [cv2.IMWRITE_JPEG_QUALITY, 70])
    del big
    names, infos = list_images(d)
    assert infos["huge.jpg"].size == (11547, 8660)
    folder, names, infos = photos.prepare(d, names, infos, tmp_path / "prepared", 3200)
    assert folder == tmp_path / "prepared" and infos["huge.jpg"].size == (3200, 2400)
    with Image.open(folder / "huge.jpg") as im:
        assert im.size == (3200, 2400)
    assert (folder / "p0.jpg").stat().st_ino == (d / "p0.jpg").stat().st_ino  # the others linked as they are
