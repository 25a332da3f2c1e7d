"""Phone photos: EXIF orientation and 35 mm focal length reach the COLMAP cameras, HEIC
without a decoder and an orientation that disagrees with the pixels are one-line errors.
The photos are made here, their EXIF written with PIL."""
from __future__ import annotations

import sys

import numpy as np
import pycolmap
import pytest
from PIL import Image

from heritage3d.core.errors import InputError
from heritage3d.reconstruct.config import ReconstructConfig
from heritage3d.reconstruct import images as photos
from heritage3d.reconstruct.sfm.mapper import _import, list_images


def _photo(path, size, orientation=1, make="Acme", model="P1", focal35=26, exif_size=None):
    """A noise photo with a white 40x30 block at its stored top-left corner and EXIF tags."""
    w, h = size
    rng = np.random.default_rng(list(str(path).encode()))  # photos of other names differ
    a = rng.integers(0, 120, (h, w, 3), np.uint8)
    a[:30, :40] = 255
    im = Image.fromarray(a)
    exif = Image.Exif()
    exif[photos.EXIF_ORIENTATION] = orientation
    exif[photos.EXIF_MAKE] = make
    exif[photos.EXIF_MODEL] = model
    sub = exif.get_ifd(photos.EXIF_IFD)
    if focal35:
        sub[photos.EXIF_FOCAL35] = focal35
    if exif_size:
        sub[photos.EXIF_PIXEL_X], sub[photos.EXIF_PIXEL_Y] = exif_size
    im.save(path, "JPEG", quality=95, exif=exif)
    return path


def test_exif_orientation_and_focal_reach_the_camera_model(tmp_path):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    _photo(imgs / "a_rot.jpg", (400, 300), orientation=6)    # portrait once upright
    _photo(imgs / "b_land.jpg", (400, 300))                  # same phone, landscape
    _photo(imgs / "c_land.jpg", (400, 300))
    _photo(imgs / "d_other.jpg", (400, 300), model="P2", focal35=52)
    _photo(imgs / "e_nofocal.jpg", (400, 300), make="X", model="Y", focal35=None)
    names, infos = list_images(imgs)
    assert infos["a_rot.jpg"].size == (300, 400) and infos["a_rot.jpg"].orientation == 6
    folder, names, infos = photos.prepare(imgs, names, infos, tmp_path / "prepared", 4000)
    assert folder == tmp_path / "prepared"
    # orientation 6 = "rotate 90 deg clockwise to display": the stored top-left block
    # ends up at the top-right of the upright copy
    up = np.asarray(Image.open(folder / "a_rot.jpg").convert("L"))
    assert up.shape == (400, 300)
    assert up[:40, -30:].mean() > 240 and up[:40, :30].mean() < 130
    # the copy keeps the photo's EXIF (for the archive's record), less the orientation
    copy = photos.photo_info(folder / "a_rot.jpg")
    assert (copy.orientation, copy.make, copy.model, copy.focal35_mm, copy.size) == (1, "Acme", "P1", 26, (300, 400))
    db = tmp_path / "d.db"
    _import(ReconstructConfig(), db, folder, infos, "exif")
    d = pycolmap.Database.open(db)
    cams = {c.camera_id: c for c in d.read_all_cameras()}
    by_name = {i.name: cams[i.camera_id] for i in d.read_all_images()}
    d.close()
    # one camera per (make, model, focal, upright size): b and c share one
    assert len(cams) == 4 and by_name["b_land.jpg"].camera_id == by_name["c_land.jpg"].camera_id
    a, b, o = by_name["a_rot.jpg"], by_name["b_land.jpg"], by_name["d_other.jpg"]
    assert (a.width, a.height) == (300, 400) and (b.width, b.height) == (400, 300)
    # 26 mm equivalent by the diagonal: 26 * 500 px / 43.27 mm = 300.4 px
    for cam, f35 in ((a, 26), (b, 26), (o, 52)):
        assert cam.has_prior_focal_length
        assert cam.focal_length == pytest.approx(f35 * 500 / np.hypot(36, 24), abs=0.1)
    assert not by_name["e_nofocal.jpg"].has_prior_focal_length


def test_big_photos_get_a_bounded_copy(tmp_path):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for i in range(3):
        _photo(imgs / f"p{i}.jpg", (1200, 900))
    names, infos = list_images(imgs)
    folder, names, infos = photos.prepare(imgs, names, infos, tmp_path / "prepared", 600)
    assert Image.open(folder / "p0.jpg").size == (600, 450) and infos["p0.jpg"].size == (600, 450)
    assert infos["p0.jpg"].focal_px == pytest.approx(26 * 750 / np.hypot(36, 24), abs=0.1)


def test_orientation_that_disagrees_with_the_pixels_is_refused(tmp_path):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for i in range(3):
        _photo(imgs / f"ok{i}.jpg", (400, 300))
    # pixels already turned upright by an editor that kept orientation 6 and the camera's size
    _photo(imgs / "turned.jpg", (300, 400), orientation=6, exif_size=(400, 300))
    with pytest.raises(InputError, match=r"turned\.jpg: EXIF orientation 6") as e:
        list_images(imgs)
    assert "\n" not in str(e.value)


def test_heic_without_decoder_names_the_package(tmp_path, monkeypatch):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for i in range(3):
        _photo(imgs / f"ok{i}.jpg", (400, 300))
    (imgs / "phone.heic").write_bytes(b"\x00\x00\x00\x18ftypheic")
    monkeypatch.setitem(sys.modules, "pillow_heif", None)  # import fails as if not installed
    with pytest.raises(InputError, match="pillow-heif") as e:
        list_images(imgs)
    assert "\n" not in str(e.value)


def test_heic_photo_is_decoded_upright(tmp_path):
    pillow_heif = pytest.importorskip("pillow_heif")
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for i in range(2):
        _photo(imgs / f"ok{i}.jpg", (400, 300))
    pillow_heif.register_heif_opener()
    a = np.zeros((300, 400, 3), np.uint8)
    a[:30, :40] = 255
    Image.fromarray(a).save(imgs / "phone.heic", quality=90)
    names, infos = list_images(imgs)
    assert "phone.heic" in names and infos["phone.heic"].size == (400, 300)
    folder, names, infos = photos.prepare(imgs, names, infos, tmp_path / "prepared", 4000)
    assert "phone.heic.jpg" in names
    up = np.asarray(Image.open(folder / "phone.heic.jpg").convert("L"))
    assert up.shape == (300, 400) and up[:30, :40].mean() > 200
