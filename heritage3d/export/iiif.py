"""``heritage3d export --format iiif``: the photos as a IIIF Presentation 3 manifest, the
model's parts on every photo as W3C Web Annotations.

``WS/exports/iiif/`` (publish the folder at ``--iiif-base-url``, e.g.
``python -m http.server -d WS/exports/iiif 8000`` for the default)::

    manifest.json          the Manifest: one Canvas per registered photo
    images/<photo name>    the photos, as static images painted on their canvases
    model.glb              the part meshes and body (linked as ``rendering``)
    parts.csv              the part table (linked as ``seeAlso``)

Each canvas has the photo's size in pixels and an AnnotationPage: first the statue's
outline (``<canvas>/statue``: TextualBodies ``tagging`` "statue" and a ``describing``
sentence; the body and parts, not a plinth, of ``WS/model/views/<stem>.png``; stroked,
not filled), then the part annotations
(one per part instance seen in the photo): motivation ``tagging``; TextualBodies: the
part's instance name (``purpose: tagging``, as in the part table) and its side
(``tagging``, hands and legs), ``part_id=<id>`` (``identifying``: the row of the part
table), ``confidence=<mean vote confidence>`` (``assessing``) and a sentence
(``describing``); target: the canvas with an ``SvgSelector`` whose ``<path>`` traces the
part's outline in that photo (the instance masks of ``WS/model/annotations.json``, i.e.
the propagated label maps ``WS/model/views``), holes as opposite-turning sub-paths,
stroked and filled in the label's colour.
"""
from __future__ import annotations

import json
import re
import shutil
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
from tqdm import tqdm

from .. import __version__, logger
from ..core.errors import InputError
from ..core.io import atomic_dir, read_json
from ..core.labels import load_schema
from ..core.workspace import Workspace

if TYPE_CHECKING:
    from ..index import IndexedModel


UPSAMPLE = 4  # outlines are traced on a 4x grid: vertices within 1/8 px of the pixel edges
TOLERANCE_PX = 0.25  # polygon simplification (Douglas-Peucker), in photo pixels
MIME = {".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".png": "image/png"}


def outlines(mask: np.ndarray) -> list[np.ndarray]:
    """Closed polygons (K, 2) float, x/y in pixel-edge coordinates ((0, 0) = the top-left
    corner of the top-left pixel), of a boolean mask (H, W): outer boundaries and holes,
    holes turning the other way (so both the non-zero and even-odd rules fill the mask)."""
    ys, xs = np.nonzero(mask)
    if not len(ys):
        return []
    y0, x0 = ys.min() - 1, xs.min() - 1  # one pixel of margin: contours never touch the crop
    crop = np.pad(mask[ys.min():ys.max() + 1, xs.min():xs.max() + 1], 1).astype(np.uint8)
    big = np.kron(crop, np.ones((UPSAMPLE, UPSAMPLE), np.uint8))
    contours, _ = cv2.findContours(big, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    for c in contours:
        c = cv2.approxPolyDP(c, TOLERANCE_PX * UPSAMPLE, True)[:, 0, :].astype(np.float64)
        if len(c) >= 3:
            out.append((c + 0.5) / UPSAMPLE + [x0, y0])
    return out


def svg_path(polygons: list[np.ndarray]) -> str:
    """SVG path data ``M x,y L x,y ... Z`` of closed polygons, 0.01 px precision."""
    return " ".join("M " + " L ".join(f"{x:.2f},{y:.2f}" for x, y in p) + " Z" for p in polygons)


def parse_svg_path(d: str) -> list[np.ndarray]:
    """The polygons (K, 2) of an ``M ... L ... Z`` path (the inverse of :func:`svg_path`)."""
    return [np.array([[float(v) for v in xy.split(",")] for xy in re.findall(r"-?[\d.]+,-?[\d.]+", sub)])
            for sub in d.split("Z") if sub.strip()]


def raster(polygons: list[np.ndarray], width: int, height: int) -> np.ndarray:
    """Boolean mask (H, W) of the pixels whose centre is inside the polygons (even-odd rule)."""
    from matplotlib.path import Path as MPath

    out = np.zeros((height, width), bool)
    for p in polygons:
        x0, y0 = np.clip(np.floor(p.min(0)).astype(int), 0, None)
        x1, y1 = np.minimum(np.ceil(p.max(0)).astype(int), (width, height))
        if x1 <= x0 or y1 <= y0:
            continue
        jj, ii = np.meshgrid(np.arange(x0, x1) + 0.5, np.arange(y0, y1) + 0.5)
        inside = MPath(p).contains_points(np.stack([jj.ravel(), ii.ravel()], 1))
        out[y0:y1, x0:x1] ^= inside.reshape(y1 - y0, x1 - x0)
    return out


def svg_selector(polygons: list[np.ndarray], color, width: int, height: int, fill: float = 0.35) -> str:
    """An SVG document of one ``<path>``: the polygons, stroked in ``color`` and filled in
    it at opacity ``fill``."""
    hexc = "#%02x%02x%02x" % tuple(int(c) for c in color)
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}">'
            f'<path d="{svg_path(polygons)}" stroke="{hexc}" stroke-width="2" fill="{hexc}" '
            f'fill-opacity="{fill:g}"/></svg>')


def side_of(label: str) -> str | None:
    """The anatomical side a label names (``left_hand`` -> ``left``), or None."""
    head = label.split("_", 1)[0]
    return head if head in ("left", "right") else None


def photo_folders(ws: Workspace, images: Path | None) -> list[tuple[Path, set[str] | None]]:
    """Where the photos may be, in order, each with the names it may serve (None: all):
    ``images``, the upright copies in WS/images, the folder reconstruct read (those of its
    photos that are unchanged since), then WS/dense/images for the views that are the
    photos themselves (pinhole, same size: propagation drew their label maps there)."""
    from ..core.colmap_io import read_views
    from ..core.reruns import unchanged_files
    from ..core.views import photo_cameras

    out = [(Path(p), None) for p in (images, ws.photo_copies) if p is not None]
    saved = read_json(ws.reconstruct_record) if ws.reconstruct_record.is_file() else None
    if (recorded := unchanged_files(saved, "photos")) is not None:
        out.append(recorded)
    if ws.images.is_dir():
        cams = photo_cameras(ws)
        views = read_views(ws.sparse)
        same = {n for n, v in views.items() if n not in cams or (
            "PINHOLE" in str(cams[n].model) and (cams[n].width, cams[n].height) == (v.width, v.height))}
        out.append((ws.images, same))
    return out


def find_photo(folders: list[tuple[Path, set[str] | None]], name: str, size: tuple[int, int], what: Path) -> Path:
    """The photo ``name`` of ``size`` (w, h) from the first of ``folders`` (see
    :func:`photo_folders`) that has it; an InputError naming ``what`` if none does."""
    from PIL import Image

    for folder, names in folders:
        path = folder / name
        if (names is None or name in names) and path.is_file():
            with Image.open(path) as im:
                if im.size == tuple(size):
                    return path
    raise InputError(f"{what}: no photo {name} of {size[0]}x{size[1]} px in "
                     f"{', '.join(str(f) for f, _ in folders)} (give the original photos with --images)")


def _instances(ws: Workspace) -> tuple[dict, dict]:
    """(image name -> image record, image id -> [part annotations]) of WS/model/annotations.json."""
    path = ws.model / "annotations.json"
    if not path.exists() or not (ws.model / "views").is_dir():
        raise InputError(f"{path}: the model's labels were not propagated to the photos "
                         "(fuse without --no-views first)")
    coco = read_json(path)
    images = {im["file_name"]: im for im in coco.get("images", [])}
    by_image: dict[int, list] = {}
    for a in coco.get("annotations", []):
        if (a.get("attributes") or {}).get("part"):
            by_image.setdefault(a["image_id"], []).append(a)
    return images, by_image


def photos(ws: Workspace, images: Path | None, folders: list | None = None) -> dict[str, Path]:
    """Image name -> the photo to show for it on its canvas, for every photo the labels were
    propagated to (from ``folders``, default :func:`photo_folders`); InputErrors (no
    labels, no photo of the label map's size) before anything is written."""
    records, _ = _instances(ws)
    folders = photo_folders(ws, images) if folders is None else folders
    return {name: find_photo(folders, name, (int(im["width"]), int(im["height"])),
                             ws.model / "views" / f"{Path(name).stem}.png") for name, im in records.items()}


def _tagging(aid: str, label: str, bodies: list[tuple[str, str]], canvas_id: str, svg: str) -> dict:
    """A tagging Web Annotation (dict): TextualBodies ``bodies`` (purpose, value), the
    canvas region of the SVG selector ``svg`` as target."""
    return {
        "id": aid, "type": "Annotation", "motivation": "tagging", "label": {"en": [label]},
        "body": [{"type": "TextualBody", "purpose": p, "value": v, "format": "text/plain", "language": "en"}
                 for p, v in bodies],
        "target": {"type": "SpecificResource", "source": {"id": canvas_id, "type": "Canvas"},
                   "selector": {"type": "SvgSelector", "value": svg}},
    }


def _annotation(canvas_id: str, row, polygons, color, size) -> dict:
    """The Web Annotation (dict) of one part instance on one canvas."""
    name, label = str(row["name"]), str(row["label"])
    side = side_of(label)
    pid, confidence = int(row["part_id"]), float(row["mean_confidence"])
    text = (f"{label.replace('_', ' ')}: part {pid} of the 3D model's part table (parts.csv), "
            f"mean vote confidence {confidence:.3f}")
    bodies = [("tagging", name)] + ([("tagging", side)] if side else []) + \
        [("identifying", f"part_id={pid}"), ("assessing", f"confidence={confidence:.4f}"), ("describing", text)]
    return _tagging(f"{canvas_id}/parts/{pid}", label.replace("_", " "), bodies, canvas_id,
                    svg_selector(polygons, color, *size))


def _statue_annotation(canvas_id: str, polygons, color, size) -> dict:
    """The Web Annotation (dict) of the whole statue on one canvas: its outline, not filled
    (the parts' annotations lie inside it)."""
    text = "statue: the whole object as the 3D model sees it in this photo (its body and parts, not a plinth)"
    return _tagging(f"{canvas_id}/statue", "statue", [("tagging", "statue"), ("describing", text)], canvas_id,
                    svg_selector(polygons, color, *size, fill=0))


def _canvas(manifest, base: str, i: int, name: str, image_url: str, mime: str, size, annotations: list):
    """Add the canvas of photo ``name`` (its image, its part annotations) to ``manifest``."""
    from iiif_prezi3 import Annotation, AnnotationPage

    cid = f"{base}/canvas/{i}"
    canvas = manifest.make_canvas(id=cid, width=int(size[0]), height=int(size[1]), label={"none": [name]})
    canvas.add_image(image_url, anno_id=f"{cid}/image", anno_page_id=f"{cid}/page", format=mime,
                     width=int(size[0]), height=int(size[1]))
    canvas.annotations = [AnnotationPage(id=f"{cid}/parts", items=[Annotation(**a) for a in annotations])]
    return canvas


def _links(manifest, base: str, ws_name: str) -> None:
    manifest.rendering = [{"id": f"{base}/model.glb", "type": "Model", "format": "model/gltf-binary",
                           "label": {"en": [f"{ws_name}: 3D model, part meshes in their label colours (GLB)"]}}]
    manifest.seeAlso = [{"id": f"{base}/parts.csv", "type": "Dataset", "format": "text/csv",
                         "label": {"en": ["Part table of the 3D model (one row per part instance)"]}}]


def build(ws: Workspace, model: IndexedModel, parts: set[int] | None, base: str, shown: dict[str, Path],
          tmp: Path) -> dict:
    """Write the photos ``shown`` (see :func:`photos`) into ``tmp/images`` and return the
    manifest (JSON dict); ``parts``: the part ids to annotate (None = all)."""
    from iiif_prezi3 import Manifest
    from pycocotools import mask as mask_utils

    base = base.rstrip("/")
    records, by_image = _instances(ws)
    schema = load_schema((model.manifest.get("config") or {}).get("labels"))
    table = model.parts.set_index("part_id", drop=False)
    colors = {int(k): v["color"] for k, v in model.labels.items()}
    name = ws.root.resolve().name
    manifest = Manifest(id=f"{base}/manifest.json", label={"en": [f"{name}: photos with the 3D model's parts"]},
                        summary={"en": [f"{len(records)} registered photos; every part of the indexed 3D model "
                                        f"outlined where it is visible (heritage3d {__version__})"]})
    _links(manifest, base, name)
    (tmp / "images").mkdir()
    for i, (fname, im) in enumerate(tqdm(sorted(records.items()), desc="iiif", unit="photo", leave=False)):
        size, photo = (int(im["width"]), int(im["height"])), shown[fname]
        if photo.suffix.lower() in MIME:
            dest = tmp / "images" / fname
            shutil.copy2(photo, dest)
        else:  # TIFF, HEIC, ...: browsers show JPEG and PNG
            dest = tmp / "images" / f"{Path(fname).stem}.jpg"
            cv2.imwrite(str(dest), cv2.imread(str(photo), cv2.IMREAD_COLOR))
        cid = f"{base}/canvas/{i}"
        labels = cv2.imread(str(ws.model / "views" / f"{Path(fname).stem}.png"), cv2.IMREAD_UNCHANGED)
        statue = outlines(schema.statue_mask(labels)) if labels is not None else []
        annos = [_statue_annotation(cid, statue, schema.statue.color, size)] if statue else []
        for a in sorted(by_image.get(im["id"], []), key=lambda a: a["id"]):
            row = table[table["name"] == a["attributes"]["part"]]
            if row.empty or (parts is not None and int(row.iloc[0]["part_id"]) not in parts):
                continue
            polygons = outlines(mask_utils.decode(a["segmentation"]).astype(bool))
            if polygons:
                r = row.iloc[0]
                annos.append(_annotation(cid, r, polygons, colors[int(r["label_id"])], size))
        _canvas(manifest, base, i, fname, f"{base}/images/{dest.name}", MIME[dest.suffix.lower()], size, annos)
    return json.loads(manifest.json())


def write_iiif(ws: Workspace, model: IndexedModel, parts: set[int] | None, base: str, shown: dict[str, Path],
               glb: Path) -> list[Path]:
    """WS/exports/iiif/ (see the module doc) of the photos ``shown`` (:func:`photos`),
    validated by loading it back with iiif-prezi3; ``glb``: the model.glb to link. Returns
    its files."""
    from iiif_prezi3 import Manifest

    out = ws.exports / "iiif"
    with atomic_dir(out, overwrite=True) as tmp:
        data = build(ws, model, parts, base, shown, tmp)
        Manifest(**data)  # validation: the manifest loads back into iiif-prezi3's models
        (tmp / "manifest.json").write_text(json.dumps(data, indent=1))
        shutil.copy2(glb, tmp / "model.glb")
        shutil.copy2(ws.model / "parts.csv", tmp / "parts.csv")
    n = sum(len(c.get("annotations", [{}])[0].get("items", [])) for c in data["items"])
    logger.info("iiif: %d canvases, %d part annotations -> %s", len(data["items"]), n, out / "manifest.json")
    return sorted(p for p in out.rglob("*") if p.is_file())
