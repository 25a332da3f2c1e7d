"""``heritage3d export --format e57``: ``WS/exports/points.e57`` (ASTM E2807), written
with pye57's libE57Format bindings.

- ``data3D``: one point cloud per part instance of the part table, the body and the
  plinth included, named by the instance name (``left_hand``, ``left_hand_2``, ``body``);
  its ``description`` gives the part id, label and side. Fields: ``cartesianX/Y/Z``
  (float64, metres = model units x ``--scale``), ``colorRed/Green/Blue`` (0..255) and
  ``intensity`` = the vote confidence (0..1), ``cartesianInvalidState`` 0. Each pose is the identity: every cloud is
  in the file's (the model's) coordinates.
- ``images2D``: one pinhole image per registered view: the undistorted view as
  ``jpegImage`` (or ``pngImage``), ``imageWidth/Height``, ``principalPointX/Y``
  (pixels), and ``focalLength`` / ``pixelWidth`` / ``pixelHeight`` whose ratios are the
  focal lengths in pixels (a nominal 1 um pixel: the sensor size is unknown); the pose
  is the camera-to-world rotation and the camera centre, camera axes as COLMAP's
  (x right, y down, z forward along the optical axis).
- ``coordinateMetadata``: JSON text naming the frame: the units and the statue frame
  (``WS/model/frame.json``: up, front, right, origin and their sources) in these
  coordinates.
"""
from __future__ import annotations

import datetime as dt
import json
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .. import __version__
from ..core.io import atomic_file, read_json
from ..core.labels import BODY

if TYPE_CHECKING:
    from ..index import IndexedModel


GPS_EPOCH = dt.datetime(1980, 1, 6, tzinfo=dt.timezone.utc)
GPS_LEAP_S = 18  # GPS time runs ahead of UTC by the leap seconds since 1980 (18 since 2017)
PIXEL_M = 1e-6  # nominal pixel pitch: E57 wants a focal length in metres, only f/pixel is known


def _guid() -> str:
    return "{%s}" % uuid.uuid4()


def _struct(imf, values: dict):
    """A StructureNode of floats (float), integers (int) and strings (str)."""
    from pye57 import libe57

    node = libe57.StructureNode(imf)
    for k, v in values.items():
        if isinstance(v, str):
            node.set(k, libe57.StringNode(imf, v))
        elif isinstance(v, (int, np.integer)) and not isinstance(v, bool):
            node.set(k, libe57.IntegerNode(imf, int(v)))
        else:
            node.set(k, libe57.FloatNode(imf, float(v)))
    return node


def _pose(imf, quat_wxyz, translation):
    """E57 pose: rotation quaternion (w, x, y, z) and translation (3,)."""
    node = _struct(imf, {})
    node.set("rotation", _struct(imf, dict(zip("wxyz", map(float, quat_wxyz)))))
    node.set("translation", _struct(imf, dict(zip("xyz", map(float, translation)))))
    return node


def write_cloud(imf, name: str, description: str, xyz: np.ndarray, rgb: np.ndarray, conf: np.ndarray) -> None:
    """Append one Data3D: xyz (N, 3) float64 metres, rgb (N, 3) uint8, conf (N,) 0..1."""
    from pye57 import libe57

    n = len(xyz)
    node = _struct(imf, {"guid": _guid(), "name": name, "description": description})
    lo, hi = xyz.min(0), xyz.max(0)
    node.set("cartesianBounds", _struct(imf, {f"{a}{m}": float(v[i]) for i, a in enumerate("xyz")
                                              for m, v in (("Minimum", lo), ("Maximum", hi))}))
    node.set("colorLimits", _struct(imf, {f"color{c}{m}": v for c in ("Red", "Green", "Blue")
                                          for m, v in (("Minimum", 0), ("Maximum", 255))}))
    node.set("intensityLimits", _struct(imf, {"intensityMinimum": 0.0, "intensityMaximum": 1.0}))
    node.set("pose", _pose(imf, (1, 0, 0, 0), (0, 0, 0)))
    proto = libe57.StructureNode(imf)
    for a in "XYZ":  # float64: the model's coordinates exactly, whatever their offset
        proto.set(f"cartesian{a}", libe57.FloatNode(imf, 0.0, libe57.E57_DOUBLE))
    for c in ("Red", "Green", "Blue"):
        proto.set(f"color{c}", libe57.IntegerNode(imf, 0, 0, 255))
    proto.set("intensity", libe57.FloatNode(imf, 0.0, libe57.E57_SINGLE, 0.0, 1.0))
    proto.set("cartesianInvalidState", libe57.IntegerNode(imf, 0, 0, 2))  # 0: every point valid
    points = libe57.CompressedVectorNode(imf, proto, libe57.VectorNode(imf, True))
    node.set("points", points)
    imf.root()["data3D"].append(node)
    arrays = {"cartesianX": np.ascontiguousarray(xyz[:, 0], np.float64),
              "cartesianY": np.ascontiguousarray(xyz[:, 1], np.float64),
              "cartesianZ": np.ascontiguousarray(xyz[:, 2], np.float64),
              "colorRed": np.ascontiguousarray(rgb[:, 0], np.uint8),
              "colorGreen": np.ascontiguousarray(rgb[:, 1], np.uint8),
              "colorBlue": np.ascontiguousarray(rgb[:, 2], np.uint8),
              "intensity": np.ascontiguousarray(np.clip(conf, 0, 1), np.float32),
              "cartesianInvalidState": np.zeros(n, np.int8)}
    buffers = libe57.VectorSourceDestBuffer()
    for k, a in arrays.items():
        buffers.append(libe57.SourceDestBuffer(imf, k, a, n, True, True))
    writer = points.writer(buffers)
    writer.write(n)
    writer.close()


def write_image(imf, view, photo: Path, factor: float) -> None:
    """Append one Image2D: the pinhole view (colmap_io.View) with its photo as a blob."""
    from pye57 import libe57
    from scipy.spatial.transform import Rotation

    data = np.frombuffer(photo.read_bytes(), np.uint8)
    x, y, z, w = Rotation.from_matrix(view.R.T).as_quat()  # camera-to-world
    node = _struct(imf, {"guid": _guid(), "name": view.name,
                         "description": "undistorted view of the registered photo (heritage3d)"})
    node.set("pose", _pose(imf, (w, x, y, z), view.center * factor))
    pin = _struct(imf, {"imageWidth": int(view.width), "imageHeight": int(view.height),
                        "focalLength": float(view.K[0, 0]) * PIXEL_M, "pixelWidth": PIXEL_M,
                        "pixelHeight": PIXEL_M * float(view.K[0, 0]) / float(view.K[1, 1]),
                        "principalPointX": float(view.K[0, 2]), "principalPointY": float(view.K[1, 2])})
    blob = libe57.BlobNode(imf, len(data))
    pin.set("pngImage" if photo.suffix.lower() == ".png" else "jpegImage", blob)
    node.set("pinholeRepresentation", pin)
    imf.root()["images2D"].append(node)
    blob.write(np.ascontiguousarray(data), 0, len(data))


def _header(imf, coordinates: str) -> None:
    """The E57 root: format, version, guid, creation time (GPS seconds), coordinate metadata,
    empty data3D and images2D."""
    from pye57 import libe57

    root = imf.root()
    gps = (dt.datetime.now(dt.timezone.utc) - GPS_EPOCH).total_seconds() + GPS_LEAP_S
    for k, v in {"formatName": "ASTM E57 3D Imaging Data File", "guid": _guid(),
                 "versionMajor": libe57.E57_FORMAT_MAJOR, "versionMinor": libe57.E57_FORMAT_MINOR,
                 "e57LibraryVersion": libe57.E57_LIBRARY_ID, "coordinateMetadata": coordinates}.items():
        root.set(k, libe57.StringNode(imf, v) if isinstance(v, str) else libe57.IntegerNode(imf, int(v)))
    root.set("creationDateTime", _struct(imf, {"dateTimeValue": gps, "isAtomicClockReferenced": 0}))
    root.set("data3D", libe57.VectorNode(imf, True))
    root.set("images2D", libe57.VectorNode(imf, True))


def coordinate_metadata(model_dir: Path, factor: float) -> str:
    """The text of E57's ``coordinateMetadata``: units and the statue frame (JSON)."""
    meta = {"crs": "local: the heritage3d model frame (not georeferenced)",
            "units": "metres" if factor == 1 else f"metres (model units x scale {factor:g})",
            "software": f"heritage3d {__version__}"}
    path = model_dir / "frame.json"
    if path.exists():
        f = read_json(path)
        scaled = {"origin": factor, "height": factor, "body_width": factor}  # lengths; the axes are unit vectors
        meta["statue_frame"] = {k: (np.asarray(f[k], float) * scaled.get(k, 1.0)).tolist()
                                if isinstance(f.get(k), (list, float, int)) and not isinstance(f.get(k), bool)
                                else f.get(k)
                                for k in ("up", "front", "right", "origin", "height", "body_width", "up_source",
                                          "front_source")}
    return json.dumps(meta, sort_keys=True)


def write_e57(path: Path, ws, model: IndexedModel, sel: np.ndarray, factor: float) -> Path:
    """``path``: the selected points (``sel`` (N,) bool of the model's) as one Data3D per part
    instance, the registered views as Images2D, the statue frame as coordinate metadata."""
    from pye57 import libe57

    from ..core.colmap_io import read_views

    pts, table = model.points, model.parts
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64) * factor
    rgb = np.stack([pts["red"], pts["green"], pts["blue"]], 1)
    views = read_views(ws.sparse) if (ws.sparse / "images.bin").exists() or \
        (ws.sparse / "images.txt").exists() else {}
    with atomic_file(path) as tmp:
        imf = libe57.ImageFile(str(tmp), "w")
        try:
            _header(imf, coordinate_metadata(ws.model, factor))
            for row in table.sort_values("part_id").itertuples():
                keep = sel & (pts["scalar_part"] == row.part_id)
                if not keep.any():
                    continue
                side = row.label.split("_", 1)[0] if row.label.split("_", 1)[0] in ("left", "right") else "none"
                what = "body: statue surface of no named part" if row.label_id == BODY else f"label {row.label}"
                write_cloud(imf, str(row.name),
                            f"part {row.part_id} of the heritage3d part table ({what}; side {side}); "
                            "intensity = vote confidence", xyz[keep], rgb[keep], pts["scalar_confidence"][keep])
            for name, view in sorted(views.items()):
                if (ws.images / name).is_file():
                    write_image(imf, view, ws.images / name, factor)
        finally:
            imf.close()
    return path
