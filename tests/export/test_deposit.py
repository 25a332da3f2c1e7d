"""``export --format deposit``: a BagIt bag that ``bagit`` validates, whose every checksum is
right, a zip that ``zipfile`` opens with the same files, and metadata.json with the
capture, processing, accuracy and part table of the workspace."""
from __future__ import annotations

import hashlib
import json
import zipfile

import pandas as pd
import pytest
from PIL import Image

from heritage3d import export
from heritage3d.core.colmap_io import read_views


@pytest.fixture
def deposit(ws):
    (ws / "report").mkdir()
    (ws / "report" / "sfm.json").write_text(json.dumps({"totals": {
        "images": 12, "registered": 12, "unregistered": [], "points": 1234, "mean_reprojection_error_px": 0.61,
        "mean_track_length": 4.2}, "cameras": {"1": {"model": "PINHOLE"}}}))
    photos = ws / "photos"  # the photos with EXIF dates, as a camera writes them
    photos.mkdir()
    for i, name in enumerate(sorted(read_views(ws / "dense" / "sparse"))):
        exif = Image.Exif()
        exif[306] = f"2026:05:{i + 1:02d} 10:00:00"  # DateTime
        exif[271], exif[272] = "Canon", "EOS 5D"
        Image.open(ws / "dense" / "images" / name).save(photos / name, exif=exif)
    written = export.main({"images": str(photos)}, ws, formats=["las", "e57", "iiif", "deposit"])
    return ws, written


def test_bag_validates_and_every_checksum_is_right(deposit):
    bagit = pytest.importorskip("bagit")
    ws, written = deposit
    bag_dir = ws / "exports" / "deposit"
    assert ws / "exports" / "deposit.zip" in written and bag_dir / "bagit.txt" in written
    bag = bagit.Bag(str(bag_dir))
    bag.validate()  # raises BagValidationError on a wrong checksum or a missing file
    lines = (bag_dir / "manifest-sha256.txt").read_text().splitlines()
    payload = {p.relative_to(bag_dir).as_posix() for p in (bag_dir / "data").rglob("*") if p.is_file()}
    assert {ln.split(maxsplit=1)[1] for ln in lines} == payload
    for ln in lines:
        digest, rel = ln.split(maxsplit=1)
        assert hashlib.sha256((bag_dir / rel).read_bytes()).hexdigest() == digest, rel
    for name in ("exports/points.las", "exports/points.e57", "exports/iiif/manifest.json", "exports/model.glb",
                 "model/parts.csv", "model/manifest.json", "report/sfm.json", "metadata.json"):
        assert f"data/{name}" in payload, name
    assert (bag_dir / "README.txt").read_text().startswith("Archive deposit")
    assert "README.txt" in (bag_dir / "tagmanifest-sha256.txt").read_text()


def test_zip_opens_with_the_bag_inside(deposit):
    ws, _ = deposit
    bag_dir = ws / "exports" / "deposit"
    with zipfile.ZipFile(ws / "exports" / "deposit.zip") as z:
        assert z.testzip() is None
        names = set(z.namelist())
        on_disk = {f"deposit/{p.relative_to(bag_dir).as_posix()}" for p in bag_dir.rglob("*") if p.is_file()}
        assert names == on_disk
        assert z.read("deposit/data/exports/points.las") == (ws / "exports" / "points.las").read_bytes()


def test_metadata_has_capture_processing_accuracy_and_parts(deposit):
    ws, _ = deposit
    meta = json.loads((ws / "exports" / "deposit" / "data" / "metadata.json").read_text())
    views = sorted(read_views(ws / "dense" / "sparse"))
    photos = meta["capture"]["photos"]
    assert [p["name"] for p in photos] == views and all(p["registered"] for p in photos)
    assert photos[0]["datetime_original"] == "2026:05:01 10:00:00" and photos[0]["camera_make"] == "Canon"
    assert meta["capture"]["dates"] == {"first": "2026:05:01 10:00:00", "last": f"2026:05:{len(views):02d} 10:00:00"}
    assert meta["processing"]["software"]["heritage3d"]
    assert meta["processing"]["options"]["export"]["images"] == str(ws / "photos")
    assert meta["processing"]["options"]["fusion"]["method"] == "vote"
    acc = meta["accuracy"]
    assert acc["sfm_mean_reprojection_error_px"] == 0.61 and acc["registered_views"] == 12
    assert acc["anatomy_frame"]["up_source"] and acc["anatomy_frame"]["front_source"]
    table = pd.read_csv(ws / "model" / "parts.csv")
    assert [r["name"] for r in meta["parts"]] == list(table["name"])
    assert [r["points"] for r in meta["parts"]] == list(table["points"])


def test_deposit_is_rebuilt_with_what_was_exported_since_and_iiif_is_reused(ws):
    def payload():
        lines = (ws / "exports" / "deposit" / "manifest-sha256.txt").read_text().splitlines()
        return {ln.split(maxsplit=1)[1] for ln in lines}

    export.main(None, ws, formats=["laz", "iiif", "deposit"])
    first = payload()
    assert "data/exports/points.laz" in first and "data/exports/points.e57" not in first
    stamp = (ws / "exports" / "iiif" / "manifest.json").stat().st_mtime_ns
    written = export.main(None, ws, formats=["iiif", "e57", "deposit"])
    assert (ws / "exports" / "iiif" / "manifest.json").stat().st_mtime_ns == stamp  # same options: kept
    assert ws / "exports" / "iiif" / "manifest.json" in written
    assert payload() >= first | {"data/exports/points.e57"}


def test_without_images_the_dates_come_from_the_photos_reconstruct_read(ws, tmp_path):
    """No --images: the EXIF is read from the folder reconstruct recorded (while unchanged),
    before upright copies in WS/images that carry none."""
    from heritage3d.core.io import write_json
    from heritage3d.core.reruns import files_record

    names = sorted(read_views(ws / "dense" / "sparse"))
    photos, copies = tmp_path / "photos", ws / "images"
    photos.mkdir()
    copies.mkdir()
    for i, name in enumerate(names):
        exif = Image.Exif()
        exif[306] = f"2026:06:{i + 1:02d} 09:00:00"
        Image.open(ws / "dense" / "images" / name).save(photos / name, exif=exif)
        Image.open(ws / "dense" / "images" / name).save(copies / name)  # no EXIF
    (ws / "report").mkdir()
    write_json(ws / "report" / "stages.json", {"stage": "reconstruct", "inputs": {
        "photos": files_record(photos, [photos / n for n in names])}})
    export.main(None, ws, formats=["deposit"])
    meta = json.loads((ws / "exports" / "deposit" / "data" / "metadata.json").read_text())
    assert [p["source"] for p in meta["capture"]["photos"]] == [str(photos)] * len(names)
    assert meta["capture"]["dates"] == {"first": "2026:06:01 09:00:00", "last": f"2026:06:{len(names):02d} 09:00:00"}
