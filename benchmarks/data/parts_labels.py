"""Hand-drawn part labels of real photos (benchmarks/data/*_parts/): rasterize the
polygons of a folder's ``polygons.json`` into label maps, draw previews, and load them.

    .venv/bin/python benchmarks/data/saharov_parts/make_labels.py   # rebuild one folder

``polygons.json``: ``{"<image file>": {"width": W, "height": H, "orientation":
"exif-upright" | "as-stored", "polygons": [{"label": NAME, "points": [[x, y], ...]}]}}``,
pixel coordinates with pixel (row i, column j) covering [j, j+1) x [i, i+1), its centre
at (j + 0.5, i + 0.5). A pixel belongs to a polygon when its centre lies inside it.

Label maps (H, W) uint8 hold schema ids (heritage3d/core/labels.yaml): 255 background, 0 body
(statue pixels of no part), part ids. Rules: ``plinth`` first, then ``statue`` (body)
over it, then the parts, each clipped to the statue (a part polygon may overshoot the
outline): other parts in schema order, then the legs, the hands and the face (``FRONT``); ``ignore`` polygons, clipped to the statue too, go to a separate
mask and win over every label when scoring. Folders without ``statue`` polygons take the statue from binary
masks (``statue_masks``: ``<stem>.png``, 255 = statue).
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, ImageOps

from heritage3d.core.labels import BACKGROUND, BODY, load_schema

# parts drawn last win where polygons overlap: a hand hangs in front of a leg
FRONT = ("left_leg", "right_leg", "left_hand", "right_hand", "face")

def polygon_mask(points, height: int, width: int) -> np.ndarray:
    """(H, W) bool: pixels whose centre (j + 0.5, i + 0.5) lies inside the polygon ``points``
    [[x, y], ...] (even-odd rule; a centre exactly on a left or top edge counts as inside).
    Exact scanline fill: each pixel row's crossings with the edges, filled pairwise."""
    p = np.asarray(points, np.float64)
    q = np.roll(p, -1, axis=0)
    rows, xs = [], []
    for (x1, y1), (x2, y2) in zip(p, q):
        if y1 == y2:
            continue
        lo, hi = min(y1, y2), max(y1, y2)
        # rows whose centre yc satisfies lo <= yc < hi (half-open: a vertex is crossed once)
        i = np.arange(max(0, int(np.ceil(lo - 0.5))), min(height, int(np.ceil(hi - 0.5))))
        rows.append(i)
        xs.append(x1 + (i + 0.5 - y1) * (x2 - x1) / (y2 - y1))
    m = np.zeros((height, width), bool)
    if not rows:
        return m
    rows, xs = np.concatenate(rows), np.concatenate(xs)
    order = np.lexsort((xs, rows))
    rows, xs = rows[order], xs[order]
    # crossings come in pairs per row (a closed polygon crosses each scanline an even number of times)
    for i, a, b in zip(rows[0::2], xs[0::2], xs[1::2]):
        j0, j1 = max(0, int(np.ceil(a - 0.5))), min(width, int(np.ceil(b - 0.5)))
        m[i, j0:j1] = True
    return m


def rasterize(entry: dict, schema, statue_mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One image's polygons -> (labels (H, W) uint8 schema ids, ignore (H, W) bool)."""
    h, w = int(entry["height"]), int(entry["width"])
    ids = {lab.name: lab.id for lab in schema.parts}
    known = set(ids) | {"statue", "ignore"}
    by = {}
    for p in entry["polygons"]:
        if p["label"] not in known:
            raise ValueError(f"unknown label {p['label']!r} (known: {sorted(known)})")
        by.setdefault(p["label"], np.zeros((h, w), bool))
        by[p["label"]] |= polygon_mask(p["points"], h, w)
    empty = np.zeros((h, w), bool)
    statue = by.get("statue", empty) if statue_mask is None else statue_mask
    labels = np.full((h, w), BACKGROUND, np.uint8)
    if "plinth" in ids:
        labels[by.get("plinth", empty)] = ids["plinth"]
    labels[statue] = BODY
    for lab in sorted(schema.parts, key=lambda lab: FRONT.index(lab.name) if lab.name in FRONT else -1):
        if lab.in_statue:
            labels[by.get(lab.name, empty) & statue] = lab.id
    # ignore marks part-against-part indecision: statue pixels only
    return labels, by.get("ignore", empty) & statue


def load_photo(src: Path, name: str, orientation: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB photo as labelled: EXIF-transposed for "exif-upright"."""
    im = Image.open(src / name)
    if orientation == "exif-upright":
        im = ImageOps.exif_transpose(im)
    elif orientation != "as-stored":
        raise ValueError(f"{name}: unknown orientation {orientation!r}")
    return np.asarray(im.convert("RGB"))


def preview(photo: np.ndarray, labels: np.ndarray, ignore: np.ndarray, schema,
            scale: float, margin: int = 30) -> np.ndarray:
    """(h, w, 3) uint8 RGB: the crop around the labelled pixels, label colours blended at
    45 %, region outlines in the label colour, ignore hatched white; ``scale`` resizes it."""
    pal = np.zeros((256, 3), np.uint8)
    for lab in (schema.body, *schema.parts):
        pal[lab.id] = lab.color
    ys, xs = np.nonzero((labels != BACKGROUND) | ignore)
    y0, y1 = max(0, ys.min() - margin), min(labels.shape[0], ys.max() + margin + 1)
    x0, x1 = max(0, xs.min() - margin), min(labels.shape[1], xs.max() + margin + 1)
    img, lab, ign = photo[y0:y1, x0:x1], labels[y0:y1, x0:x1], ignore[y0:y1, x0:x1]
    size = (round((x1 - x0) * scale), round((y1 - y0) * scale))
    img = cv2.resize(img, size, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_CUBIC)
    lab = cv2.resize(lab, size, interpolation=cv2.INTER_NEAREST)
    ign = cv2.resize(ign.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
    fg = lab != BACKGROUND
    out = img.copy()
    out[fg] = (0.55 * img[fg] + 0.45 * pal[lab[fg]]).astype(np.uint8)
    for v in np.unique(lab):
        cs, _ = cv2.findContours((lab == v).astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
        colour = (255, 255, 255) if v == BACKGROUND else tuple(int(c) for c in pal[v])
        if v != BACKGROUND:
            cv2.drawContours(out, cs, -1, colour, 1)
    yy, xx = np.mgrid[:size[1], :size[0]]
    hatch = ign & ((xx + yy) % 6 < 2)
    out[hatch] = 255
    cs, _ = cv2.findContours(ign.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, cs, -1, (255, 255, 255), 1)
    return out


def contact_sheet(tiles: dict[str, np.ndarray], height: int = 420, cols: int = 6) -> np.ndarray:
    """(H, W, 3) uint8: the previews resized to one height, in rows of ``cols``, named."""
    row = []
    for name, t in tiles.items():
        t = cv2.resize(t, (max(1, round(t.shape[1] * height / t.shape[0])), height), interpolation=cv2.INTER_AREA)
        cv2.putText(t, Path(name).stem, (3, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 0), 1, cv2.LINE_AA)
        row.append(t)
    rows = [row[i:i + cols] for i in range(0, len(row), cols)]
    width = max(sum(t.shape[1] for t in r) for r in rows)
    sheet = np.zeros((height * len(rows), width, 3), np.uint8)
    for k, r in enumerate(rows):
        x = 0
        for t in r:
            sheet[k * height:(k + 1) * height, x:x + t.shape[1]] = t
            x += t.shape[1]
    return sheet


def _write_png(path: Path, array: np.ndarray, colours: int = 0) -> None:
    """Write under a temporary name, then rename (no half-written file under the final name);
    ``colours`` > 0 quantizes an RGB image to that many colours (small previews)."""
    tmp = path.with_name(path.stem + ".tmp.png")
    im = Image.fromarray(array)
    if colours:
        im = im.quantize(colours, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    im.save(tmp, optimize=True)
    tmp.replace(path)


def build(folder: Path, src: Path, statue_masks: Path | None = None, scale: float = 1.0) -> list[str]:
    """Rasterize ``folder/polygons.json`` into ``labels/``, ``ignore/``, ``preview/`` and
    ``preview/overview.png``; ``src`` holds the photos. Returns the image names done."""
    folder, src = Path(folder), Path(src)
    schema = load_schema()
    entries = json.loads((folder / "polygons.json").read_text())
    tiles = {}
    for sub in ("labels", "ignore", "preview"):
        (folder / sub).mkdir(exist_ok=True)
    for name, entry in sorted(entries.items()):
        stem = Path(name).stem
        photo = load_photo(src, name, entry["orientation"])
        if photo.shape[:2] != (entry["height"], entry["width"]):
            raise ValueError(f"{src / name}: photo is {photo.shape[1]}x{photo.shape[0]}, polygons.json says "
                             f"{entry['width']}x{entry['height']}")
        mask = None
        if statue_masks is not None:
            mask = np.asarray(Image.open(statue_masks / f"{stem}.png").convert("L")) > 127
        labels, ignore = rasterize(entry, schema, mask)
        _write_png(folder / "labels" / f"{stem}.png", labels)
        _write_png(folder / "ignore" / f"{stem}.png", ignore.astype(np.uint8) * 255)
        tiles[name] = preview(photo, labels, ignore, schema, scale)
        _write_png(folder / "preview" / f"{stem}.png", tiles[name], colours=128)
    _write_png(folder / "preview" / "overview.png", contact_sheet(tiles), colours=128)
    return sorted(entries)


def load_labels(folder: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray, str]]:
    """A labels folder -> {image file name: (labels (H, W) uint8 schema ids, ignore (H, W)
    bool, orientation "exif-upright" | "as-stored")}. The maps are in the pixel grid of the
    photo as oriented (an "exif-upright" photo must be EXIF-transposed before comparing)."""
    folder = Path(folder)
    entries = json.loads((folder / "polygons.json").read_text())
    out = {}
    for name, entry in sorted(entries.items()):
        stem = Path(name).stem
        labels = np.asarray(Image.open(folder / "labels" / f"{stem}.png"))
        ignore = np.asarray(Image.open(folder / "ignore" / f"{stem}.png")) > 127
        out[name] = (labels, ignore, entry["orientation"])
    return out
