"""``heritage3d view``: a self-contained static browser viewer of the indexed model.

``main(conf, WS, out=WS/viewer)`` writes::

    index.html          the page (opens from file://, no network)
    viewer.js/.css      the viewer (plain scripts, no build step)
    three/              three.js, OrbitControls, GLTFLoader (vendored, see vendor_three.py) + LICENSE
    data.js             the model: JSON header + base64 binary buffers (see data.py)
    photos/<i>.jpg      thumbnails of the registered photos (camera i in name order)

and the report page ``WS/report/index.html`` (see report.py). Expected errors
(no model, a non-empty ``out`` without overwrite, bad options) are InputErrors. A
rerun keeps a viewer made the same way (its record: ``view.json`` in the folder).
"""
from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import TYPE_CHECKING


import numpy as np
from tqdm import tqdm

from .. import logger
from ..core.config import Config, setting
from ..core.errors import InputError
from ..core.io import atomic_dir
from ..core.reruns import Rerun, file_record
from ..core.workspace import Workspace

if TYPE_CHECKING:
    from ..index import IndexedModel


ASSETS = Path(__file__).resolve().parent / "assets"
MARKER = "data.js"  # a folder holding index.html + this is a viewer we may replace


class ViewerConfig(Config, name="view"):
    """Options of ``heritage3d view``: what the page holds (points, photo thumbnails)
    and how it draws them."""

    points: int = setting(1_000_000, "Point budget: larger models are decimated for the browser.")
    photo_size: int = setting(480, "Longer side of the photo thumbnails, px (0 = no photos).")
    frustum_scale: float = setting(0.12, "Frustum depth as a share of the camera's distance to the statue.")
    moving_points: int = setting(300_000, "Points drawn while the camera moves (all of them once it stops).")
    point_size: float = setting(2.2, "Point size in fusion voxels (grown with the decimation).")

    def check(self):
        if self.points < 1:
            raise InputError(f"points must be >= 1, got {self.points}")
        if self.photo_size < 0 or not 0 < self.frustum_scale < 1:
            raise InputError(f"photo_size must be >= 0 and frustum_scale in (0, 1), got "
                             f"{self.photo_size}, {self.frustum_scale}")


RECORD = "view.json"  # in the viewer folder: the options and inputs it was made from


def _viridis() -> list[int]:
    """256 x RGB (flat list) of matplotlib's viridis, for colour by confidence."""
    from matplotlib import colormaps
    return (np.asarray(colormaps["viridis"](np.linspace(0, 1, 256))[:, :3]) * 255).round().astype(int) \
        .ravel().tolist()


def _photo(src: Path, dst: Path, size: int) -> bool:
    import cv2

    img = cv2.imread(str(src), cv2.IMREAD_COLOR) if src.is_file() else None
    if img is None:
        return False
    s = size / max(img.shape[:2])
    if s < 1:
        img = cv2.resize(img, (round(img.shape[1] * s), round(img.shape[0] * s)), interpolation=cv2.INTER_AREA)
    return bool(cv2.imwrite(str(dst), img, [cv2.IMWRITE_JPEG_QUALITY, 85]))


def _points(model: IndexedModel, xyz: np.ndarray, cfg: ViewerConfig, buffers: dict) -> tuple[dict, dict]:
    """The decimated points of ``model`` (positions ``xyz`` (N, 3)) into ``buffers`` (pos,
    rgb, conf); returns (the header's ``points`` entry, part id -> label id)."""
    from . import data

    pts, parts = model.points, model.parts
    part = pts["scalar_part"].astype(np.int64)
    keep = data.decimate(part, cfg.points)
    # contiguous per part, in random order within a part: any prefix of a part's range is a
    # uniform sample of it (the page draws prefixes while the camera moves)
    order = np.lexsort((np.random.default_rng(1).random(len(keep)), part[keep]))
    keep = keep[order]
    q, lo, step = data.quantize(xyz[keep])
    buffers["pos"] = q
    buffers["rgb"] = np.stack([pts["red"], pts["green"], pts["blue"]], 1).astype(np.uint8)[keep]
    buffers["conf"] = np.clip(np.rint(pts["scalar_confidence"][keep] * 255), 0, 255).astype(np.uint8)
    kp = part[keep]
    starts = np.searchsorted(kp, np.unique(kp))
    ranges = {int(p): [int(s), int(c)] for p, s, c in
              zip(np.unique(kp), starts, np.diff(np.append(starts, len(kp))))}
    label_of = dict(zip(parts["part_id"].astype(int), parts["label_id"].astype(int)))
    for pid in ranges:  # points of a part id missing from the table: show them as body
        if pid not in label_of:
            logger.warning("view: part id %d has points but no row in parts.csv", pid)
            label_of[pid] = 0
    voxel = float(model.manifest.get("voxel_size") or 0) or float(np.linalg.norm(xyz.max(0) - xyz.min(0)) / 300)
    return {"count": int(len(keep)), "total": int(len(xyz)), "lo": lo.tolist(), "step": step.tolist(),
            "ranges": {str(k): v for k, v in ranges.items()}, "moving": cfg.moving_points,
            "size": cfg.point_size * voxel * float(np.sqrt(len(xyz) / len(keep)))}, label_of


def _meshes(ws: Workspace, rows: list[dict], buffers: dict) -> list[dict]:
    """The part meshes of ``WS/model/meshes`` (quantized) into ``buffers``; returns their headers."""
    from . import data

    meshes = []
    by_name = {r["name"]: r["part_id"] for r in rows}
    mesh_dir = ws.model / "meshes"
    for path in sorted(mesh_dir.glob("*.ply")) if mesh_dir.is_dir() else []:
        if path.stem not in by_name:
            continue
        m = data.read_mesh(path)
        if m is None:
            continue
        i = len(meshes)
        qv, mlo, mstep = data.quantize(m[0])
        wide = len(m[0]) > 65536
        buffers[f"mesh_{i}_v"], buffers[f"mesh_{i}_f"] = qv, m[1].astype(np.uint32 if wide else np.uint16)
        meshes.append({"part_id": by_name[path.stem], "vertices": len(m[0]), "faces": len(m[1]),
                       "lo": mlo.tolist(), "step": mstep.tolist(), "index": "uint32" if wide else "uint16"})
    return meshes


def _cameras(ws: Workspace, views: dict, centroid, cfg: ViewerConfig, tmp: Path, buffers: dict) -> list[dict]:
    """The camera frustums into ``buffers`` and the photo thumbnails into ``tmp/photos``."""
    from . import data

    cams = []
    if not views:
        return cams
    buffers["cameras"] = data.frustums(views, centroid, cfg.frustum_scale)
    if cfg.photo_size:
        (tmp / "photos").mkdir()
    for i, name in enumerate(tqdm(sorted(views), desc="view: photos", unit="photo", leave=False)):
        photo = None
        if cfg.photo_size and _photo(ws.images / name, tmp / "photos" / f"{i:04d}.jpg", cfg.photo_size):
            photo = f"photos/{i:04d}.jpg"
        cams.append({"name": name, "photo": photo, "width": views[name].width, "height": views[name].height})
    return cams


def build(cfg: ViewerConfig, ws: Workspace, tmp: Path) -> dict:
    """Write data.js and photos/ of workspace ``ws`` into ``tmp``; returns the stats."""
    from ..core.colmap_io import read_views
    from ..index import read_model
    from . import data

    t0 = time.perf_counter()
    model = read_model(ws.model)
    pts = model.points
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64)
    if len(xyz) == 0:
        raise InputError(f"{ws.model / 'points.ply'}: the model has no points")
    buffers: dict[str, object] = {}
    points, label_of = _points(model, xyz, cfg, buffers)
    rows = [{k: data.clean(v) for k, v in r.items()} for r in model.parts.to_dict("records")]
    meshes = _meshes(ws, rows, buffers)
    views = read_views(ws.sparse) if (ws.sparse / "images.bin").exists() \
        or (ws.sparse / "images.txt").exists() else {}
    centroid = xyz.mean(0)
    frame = data.statue_frame(ws.model / "frame.json", views, centroid)
    cams = _cameras(ws, views, centroid, cfg, tmp, buffers)
    glb = ws.exports / "textured.glb"
    if glb.exists():
        buffers["glb"] = glb.read_bytes()
    meta = {
        "version": 1,
        "workspace": ws.root.name,
        "units": "model units (metres for a metric or scaled model)",
        "labels": {str(k): v for k, v in model.labels.items()},
        "parts": rows,
        "part_label": {str(k): int(v) for k, v in label_of.items()},
        "points": points,
        "meshes": meshes,
        "cameras": cams,
        "frame": frame,
        "textured": glb.exists(),
        "viridis": _viridis(),
    }
    size = data.write_data_js(tmp / "data.js", meta, buffers)
    stats = {"points": points["count"], "total_points": points["total"], "meshes": len(meshes),
             "cameras": len(cams), "textured": glb.exists(), "data_bytes": size,
             "seconds": time.perf_counter() - t0}
    logger.info("view: %d of %d points, %d meshes, %d cameras, data.js %.1f MB", stats["points"],
                stats["total_points"], stats["meshes"], stats["cameras"], size / 1e6)
    return stats


def _inputs(ws: Workspace) -> dict:
    """What a viewer shows: the model, and the textured mesh when there is one."""
    out = {"model": file_record(ws.model / "manifest.json")}
    if (ws.exports / "textured.glb").exists():
        out["textured"] = file_record(ws.exports / "textured.glb")
    return out


def _check_out(ws: Workspace, out: Path, overwrite: bool) -> None:
    """One-line errors for a viewer folder that must not be replaced."""
    r_out, r_ws = out.resolve(), ws.root.resolve()
    stages = {p.resolve() for p in (ws.dense, ws.segments, ws.keypoint_masks, ws.model, ws.exports, ws.report)}
    if r_out == r_ws or r_out in r_ws.parents or r_out in stages:
        raise InputError(f"{out}: is the workspace, a folder above it or one of its stage folders; "
                         "choose another --out")
    if out.exists() and overwrite and any(out.iterdir()) and not (out / MARKER).exists():
        raise InputError(f"{out}: not a heritage3d viewer folder; refusing to replace it with --overwrite")


def main(cfg: ViewerConfig | dict | None, workspace: Path, out: Path | None = None, overwrite: bool = False,
         report: bool = True) -> Path:
    """Write the viewer of ``workspace``'s indexed model into ``out`` (default
    ``WS/viewer``) and, with ``report``, the page ``WS/report/index.html``; returns
    ``out/index.html``. A viewer made with the same options from the same model (and
    textured mesh) is kept; other options are refused unless ``overwrite``."""
    cfg = ViewerConfig.from_dict(cfg)
    ws = Workspace(workspace)
    if not (ws.model / "manifest.json").exists():
        raise InputError(f"{ws.model}: no indexed model in the workspace (run fuse first)")
    out = Path(out) if out else ws.root / "viewer"
    _check_out(ws, out, overwrite)
    rerun = Rerun.of("view", out / RECORD, out, cfg, _inputs(ws))
    if rerun.plan(overwrite, output_exists=(out / MARKER).exists()) == "same":
        logger.info("view: %s is up to date (same options and model)", out)
    else:
        with atomic_dir(out, overwrite) as tmp:
            stats = build(cfg, ws, tmp)
            for name in ("index.html", "viewer.js", "viewer.css"):
                shutil.copyfile(ASSETS / name, tmp / name)
            shutil.copytree(ASSETS / "vendor" / "three", tmp / "three")
            # the record inside the folder: it appears with the viewer, all at once
            rerun.save(tmp / RECORD, stats=stats)
        logger.info("view: wrote %s (%.1f s)", out / "index.html", stats["seconds"])
    if report:  # rewritten each time: it shows the other stages' reports as they are now
        from .report import write_report
        write_report(ws, out / "index.html")
    return out / "index.html"
