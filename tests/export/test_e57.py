"""``export --format e57``: pye57 and the independent ``e57`` reader read the file back; one
Data3D per part instance with the part table's point counts; coordinates (float64, metres)
equal to 1e-6 of the model size, colours and confidences exact; the views as Images2D
with their poses; the statue frame in the coordinate metadata."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from heritage3d import export
from heritage3d.core.colmap_io import read_views
from heritage3d.core.io import read_ply

pye57 = pytest.importorskip("pye57")


def test_e57_round_trip_per_part(ws):
    scale = 2.5  # metres per model unit: E57 is always in metres
    (path,) = export.main(None, ws, formats=["e57"], scale=scale, units="cm")
    pts = read_ply(ws / "model" / "points.ply")
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64) * scale
    size = np.linalg.norm(xyz.max(0) - xyz.min(0))
    table = pd.read_csv(ws / "model" / "parts.csv").set_index("name")
    f = pye57.E57(str(path))
    names = [f.get_header(i).node["name"].value() for i in range(f.scan_count)]
    assert sorted(names) == sorted(table.index) and {"body", "plinth"} <= set(names)
    for i, name in enumerate(names):
        data = f.read_scan(i, colors=True, intensity=True)
        sel = pts["scalar_part"] == table.loc[name, "part_id"]
        assert len(data["cartesianX"]) == table.loc[name, "points"] == sel.sum()
        got = np.stack([data["cartesianX"], data["cartesianY"], data["cartesianZ"]], 1)
        np.testing.assert_allclose(got, xyz[sel], rtol=0, atol=1e-6 * size)
        rgb = np.stack([data["colorRed"], data["colorGreen"], data["colorBlue"]], 1)
        np.testing.assert_array_equal(rgb, np.stack([pts["red"], pts["green"], pts["blue"]], 1)[sel])
        np.testing.assert_allclose(data["intensity"], pts["scalar_confidence"][sel], atol=1e-6)
        assert f"part {table.loc[name, 'part_id']}" in f.get_header(i).node["description"].value()
    # the registered views, with their camera centres (metres) and pinhole focal length in pixels
    views = read_views(ws / "dense" / "sparse")
    images = f.root["images2D"]
    assert len(images) == len(views)
    for k in range(len(images)):
        im = images[k]
        v = views[im["name"].value()]
        t = [im["pose"]["translation"][a].value() for a in "xyz"]
        np.testing.assert_allclose(t, v.center * scale, atol=1e-9 * size)
        pin = im["pinholeRepresentation"]
        assert pin["focalLength"].value() / pin["pixelWidth"].value() == pytest.approx(v.K[0, 0], rel=1e-9)
        assert (pin["imageWidth"].value(), pin["imageHeight"].value()) == (v.width, v.height)
        assert pin["jpegImage"].byteCount() == (ws / "dense" / "images" / v.name).stat().st_size
    meta = json.loads(f.root["coordinateMetadata"].value())
    frame = json.loads((ws / "model" / "frame.json").read_text())
    np.testing.assert_allclose(meta["statue_frame"]["up"], frame["up"])
    np.testing.assert_allclose(meta["statue_frame"]["origin"], np.asarray(frame["origin"]) * scale)
    f.close()


def test_the_independent_e57_reader_reads_the_same_points(ws):
    e57 = pytest.importorskip("e57", reason="e57 (an independent reader) is a dev dependency")
    (path,) = export.main(None, ws, formats=["e57"])
    pts = read_ply(ws / "model" / "points.ply")
    order = np.argsort(pts["scalar_part"], kind="stable")  # the file holds the parts in part-id order
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64)[order]
    got = e57.read_points(str(path))
    assert got.points.shape == xyz.shape
    np.testing.assert_allclose(got.points, xyz, rtol=0, atol=1e-6 * np.linalg.norm(np.ptp(xyz, 0)))
    rgb = np.stack([pts["red"], pts["green"], pts["blue"]], 1)[order]
    np.testing.assert_allclose(got.color * 255, rgb, atol=1e-3)
    assert e57.raw_xml(str(path)).count("<pinholeRepresentation") == len(read_views(ws / "dense" / "sparse"))
