"""Which photos the IIIF canvases show: the label maps are drawn in the photos as taken, so
undistorted views serve only where they are the photos; with lens distortion the original
photos are needed (``--images``), and asking for them fails before anything is written."""
from __future__ import annotations

import json
import shutil

import pytest

from heritage3d import export
from heritage3d.core.errors import InputError


def distort(ws):
    """Give WS/sparse (the photos' own cameras) a radial distortion term, as SfM estimates."""
    import pycolmap

    rec = pycolmap.Reconstruction(str(ws / "dense" / "sparse"))
    for cam in rec.cameras.values():
        f, cx, cy = cam.params[0], cam.params[2], cam.params[3]
        cam.model = pycolmap.CameraModelId.SIMPLE_RADIAL
        cam.params = [f, cx, cy, 0.01]
    (ws / "sparse").mkdir()
    rec.write(str(ws / "sparse"))


def test_views_are_the_photos_of_a_pinhole_workspace(ws):
    export.main(None, ws, formats=["iiif"])
    first = json.loads((ws / "exports" / "iiif" / "manifest.json").read_text())["items"][0]
    name = first["label"]["none"][0]
    assert (ws / "exports" / "iiif" / "images" / name).read_bytes() == (ws / "dense" / "images" / name).read_bytes()


def test_distorted_cameras_need_the_original_photos(ws, tmp_path):
    distort(ws)
    with pytest.raises(InputError, match=r"views/view_000\.png: no photo view_000\.jpg .*--images"):
        export.main(None, ws, formats=["las", "iiif"])
    assert not (ws / "exports").exists()  # refused before the first file
    photos = tmp_path / "photos"
    shutil.copytree(ws / "dense" / "images", photos)  # stand-ins for the originals, same size
    (photos / "view_000.jpg").write_bytes((photos / "view_001.jpg").read_bytes())  # tell them apart
    export.main({"images": str(photos)}, ws, formats=["las", "iiif"])
    shown = ws / "exports" / "iiif" / "images" / "view_000.jpg"
    assert shown.read_bytes() == (photos / "view_000.jpg").read_bytes()


def test_the_photos_reconstruct_read_serve_while_they_are_unchanged(ws, tmp_path):
    """Without --images the canvases show the photos of the folder reconstruct recorded
    (report/stages.json), but only those whose bytes still match the record."""
    from heritage3d.core.io import write_json
    from heritage3d.core.reruns import files_record

    distort(ws)
    photos = tmp_path / "photos"
    shutil.copytree(ws / "dense" / "images", photos)
    names = sorted(p.name for p in photos.iterdir())
    (ws / "report").mkdir()
    write_json(ws / "report" / "stages.json", {"stage": "reconstruct", "inputs": {
        "photos": files_record(photos, [photos / n for n in names])}})
    export.main(None, ws, formats=["iiif"])
    shown = ws / "exports" / "iiif" / "images"
    assert all((shown / n).read_bytes() == (photos / n).read_bytes() for n in names)
    (photos / "view_000.jpg").write_bytes((photos / "view_001.jpg").read_bytes())  # changed since
    with pytest.raises(InputError, match=r"no photo view_000\.jpg"):
        export.main(None, ws, formats=["iiif"], overwrite=True)
