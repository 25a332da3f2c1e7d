"""``heritage3d export --format deposit``: an archive deposit of the statue, as a BagIt bag
(RFC 8493) ``WS/exports/deposit/`` and the same as ``WS/exports/deposit.zip``.

``deposit/`` (the bag)::

    bagit.txt, bag-info.txt        BagIt declaration; Source-Organization, Bagging-Date, Payload-Oxum, ...
    manifest-sha256.txt            sha256 of every payload file (``sha256sum -c`` reads it from data/)
    tagmanifest-sha256.txt         sha256 of the tag files (README.txt included)
    README.txt                     for the archivist: what the files are and how to check them
    data/metadata.json             capture, processing, accuracy and the part table (docs/formats.md)
    data/exports/...               the exports of this workspace (those ``export.json`` lists, textures)
    data/model/...                 parts.csv, labels.json, manifest.json, frame.json of the indexed model
    data/report/...                sfm.json, stages.json, evaluate.json, texture.json, where present

The deposit is rebuilt on every request, from the exports then present.
"""
from __future__ import annotations

import datetime as dt
import shutil
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING

from .. import __version__, logger
from ..core.io import atomic_dir, atomic_file, image_names, read_json, write_json
from ..core.workspace import Workspace

if TYPE_CHECKING:
    from ..index import IndexedModel


MODEL_FILES = ("parts.csv", "labels.json", "manifest.json", "frame.json")
REPORT_FILES = ("sfm.json", "stages.json", "evaluate.json", "texture.json")
TEXTURE_FILES = ("textured.glb", "textured.obj", "textured.mtl", "textured.png")
EXIF_TAGS = {"DateTimeOriginal": 36867, "Make": 271, "Model": 272, "FocalLength": 37386, "DateTime": 306}


def photo_record(path: Path) -> dict:
    """Name, size and EXIF capture fields of one photo (absent EXIF fields are None)."""
    from PIL import Image

    with Image.open(path) as im:
        exif = im.getexif()
        sub = exif.get_ifd(0x8769) if exif else {}
        get = lambda k: sub.get(EXIF_TAGS[k], exif.get(EXIF_TAGS[k])) if exif else None  # noqa: E731
        focal = get("FocalLength")
        turned = exif.get(274) in (5, 6, 7, 8) if exif else False  # EXIF orientation: shown a quarter turn
        return {"name": path.name, "width": im.height if turned else im.width,
                "height": im.width if turned else im.height,
                "datetime_original": str(get("DateTimeOriginal") or get("DateTime") or "") or None,
                "camera_make": (str(get("Make")).strip("\x00 ") or None) if get("Make") else None,
                "camera_model": (str(get("Model")).strip("\x00 ") or None) if get("Model") else None,
                "focal_length_mm": float(focal) if focal else None}


def _capture(ws: Workspace, photos: Path | None, sfm: dict, folders: list | None = None) -> dict:
    """The capture section: photos (EXIF), cameras and dates; ``folders``: those of
    :func:`.iiif.photo_folders`, when already found."""
    from ..core.colmap_io import read_views
    from .iiif import photo_folders

    names = sorted(read_views(ws.sparse)) if (ws.sparse / "images.bin").exists() or \
        (ws.sparse / "images.txt").exists() else []
    # the photos as taken (their EXIF) where they are found, else the copies
    folders = [f for f in (photo_folders(ws, photos) if folders is None else folders) if f[0].is_dir()]
    folders = sorted(folders, key=lambda f: f[0] == ws.photo_copies) + [(ws.images, None)]  # originals first
    records = []
    for name in sorted(set(names) | set(image_names(Path(photos)) if photos else [])):
        src = next((f / name for f, ok in folders if (ok is None or name in ok) and (f / name).is_file()), None)
        rec = photo_record(src) if src else {"name": name}
        records.append({**rec, "registered": name in names, "source": str(src.parent) if src else None})
    dates = sorted(r["datetime_original"] for r in records if r.get("datetime_original"))
    totals = sfm.get("totals") or {}
    return {"photos": records, "photo_count": totals.get("images", len(records)), "registered": len(names),
            "dates": {"first": dates[0], "last": dates[-1]} if dates else None,
            "cameras": sfm.get("cameras"), "camera_mode": (sfm.get("sfm") or {}).get("camera_mode")}


def metadata(ws: Workspace, model: IndexedModel, export_conf: dict, photos: Path | None,
             folders: list | None = None) -> dict:
    """metadata.json of the deposit (capture, processing, accuracy, parts); see docs/formats.md."""
    rep = lambda n: read_json(ws.report / n) if (ws.report / n).exists() else None  # noqa: E731
    sfm, manifest = rep("sfm.json") or {}, model.manifest
    totals = sfm.get("totals") or {}
    frame = manifest.get("frame") or {}
    table = model.parts.astype(object).where(model.parts.notna(), None)
    return {
        "format": "heritage3d deposit 1",
        "title": f"{ws.root.resolve().name}: semantically indexed 3D model of a statue",
        "created": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "capture": _capture(ws, photos, sfm, folders),
        "processing": {"software": {"heritage3d": __version__, **(manifest.get("software") or {})},
                       "options": {"fusion": manifest.get("parameters"), "export": export_conf,
                                   "reconstruct": (sfm.get("sfm") or {}).get("chosen")},
                       "stages": rep("stages.json"), "fusion_timings_s": manifest.get("timings_s")},
        "accuracy": {"sfm_mean_reprojection_error_px": totals.get("mean_reprojection_error_px"),
                     "sfm_points": totals.get("points"), "sfm_mean_track_length": totals.get("mean_track_length"),
                     "images": totals.get("images"), "registered_views": totals.get("registered"),
                     "unregistered": totals.get("unregistered"), "views_fused": manifest.get("views"),
                     "mean_depth_coverage": totals.get("mean_depth_coverage"),
                     "anatomy_frame": {"up_source": frame.get("up_source"), "front_source": frame.get("front_source")},
                     "evaluate": rep("evaluate.json")},
        "parts": table.to_dict(orient="records"),
        "units": f"model units x scale {export_conf.get('scale', 1.0):g} = metres, written in "
                 f"{export_conf.get('units', 'm')}",
    }


README = """Archive deposit of a heritage3d model ({title})

Made by heritage3d {version} on {created}. This folder is a BagIt bag (RFC 8493):
the files under data/ are the deposit, manifest-sha256.txt lists their SHA-256
checksums (check them in this folder with `bagit.py --validate .` or
`sha256sum -c manifest-sha256.txt`), bag-info.txt summarises it.

data/metadata.json   what was photographed and how (photos, EXIF dates, cameras), the
                     processing (software versions, options, stage records), the
                     accuracy figures (SfM reprojection error, registered views, the
                     sources of the statue frame) and the part table.
data/exports/        the exports: point clouds (PLY, LAS/LAZ, E57), part meshes (STL/3MF),
                     GLB models, IIIF manifest with the parts on every photo.
data/model/          the indexed model's part table, labels, provenance and statue frame.
data/report/         the reconstruction and evaluation reports.

File formats: docs/formats.md of heritage3d ({files} payload files).
"""


def _payload(ws: Workspace, files: list[Path], meta: dict, tmp: Path) -> list[Path]:
    """Copy the deposit's files into tmp (the future data/); returns them."""
    out = []
    for src, rel in [(p, Path("exports") / p.relative_to(ws.exports)) for p in files] + \
            [(ws.model / n, Path("model") / n) for n in MODEL_FILES] + \
            [(ws.report / n, Path("report") / n) for n in REPORT_FILES]:
        if src.is_file():
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, tmp / rel)
            out.append(tmp / rel)
    out.append(write_json(tmp / "metadata.json", meta))
    return out


def write_deposit(ws: Workspace, model: IndexedModel, export_files: list[Path], export_conf: dict,
                  photos: Path | None, folders: list | None = None) -> list[Path]:
    """Write WS/exports/deposit/ (a BagIt bag of ``export_files`` and the metadata) and
    WS/exports/deposit.zip (the bag, its folder at the top); returns their files."""
    import bagit

    files = sorted({p for p in export_files if p.is_file()} |
                   {ws.exports / n for n in TEXTURE_FILES if (ws.exports / n).is_file()})
    meta = metadata(ws, model, export_conf, photos, folders)
    out = ws.exports / "deposit"
    with atomic_dir(out, overwrite=True) as tmp:
        payload = _payload(ws, files, meta, tmp)
        bag = bagit.make_bag(str(tmp), {"Source-Organization": "heritage3d",
                                        "External-Description": meta["title"],
                                        "External-Identifier": ws.root.resolve().name,
                                        "Bag-Software-Agent": f"heritage3d {__version__}"},
                             checksums=["sha256"])
        (tmp / "README.txt").write_text(README.format(title=meta["title"], version=__version__,
                                                      created=meta["created"], files=len(payload)))
        bag.save(manifests=False)  # the tag manifest now covers README.txt too
    zpath = ws.exports / "deposit.zip"
    with atomic_file(zpath) as tmp:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            for p in sorted(out.rglob("*")):
                if p.is_file():
                    z.write(p, Path("deposit") / p.relative_to(out))
    logger.info("deposit: %d payload files -> %s, %s", len(payload), out, zpath)
    return sorted(p for p in out.rglob("*") if p.is_file()) + [zpath]
