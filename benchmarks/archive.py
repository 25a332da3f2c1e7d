"""The archive exports of a real workspace, checked by the readers museums use.

Runs ``heritage3d export -w WS --format las,iiif,e57,laz,deposit`` (the CLI, as a user
does) and reads every file back with a reader other than the one that wrote it:

  iiif     iiif-prezi3 loads the manifest; canvases against the registered photos; the
           parts annotated on each canvas against those visible in WS/model/views/<stem>.png;
           each polygon rasterised here (matplotlib's point test) against that label map (IoU)
  e57      pye57 and the independent ``e57`` package read it; points per part against
           the part table; coordinates against the model (fraction of the model size), colours
  laz      laspy + lazrs: points and classes against the LAS file, and the size ratio
  deposit  bagit validates the bag; zipfile tests the zip

    python benchmarks/archive.py -w WS [-w WS ...] [--markdown [FILE]]

The photos for the IIIF canvases are found as ``export`` finds them (docs/formats.md).
``--markdown [FILE]`` writes the figures into the ``archive`` section of FILE (default
docs/benchmarks.md). The export's files are kept in WS/exports.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from _markdown import add_markdown_arg, md_table, write_section

FORMATS = "las,iiif,e57,laz,deposit"


def export(ws: Path) -> float:
    """Run the export CLI into ``ws`` (other options refused, so --overwrite); seconds taken."""
    import time

    cmd = [sys.executable, "-m", "heritage3d", "export", "-w", str(ws), "--format", FORMATS, "--overwrite"]
    t = time.perf_counter()
    subprocess.run(cmd, check=True)
    return time.perf_counter() - t


def check_iiif(ws: Path) -> dict:
    """Canvases, annotated vs visible parts and polygon IoUs of WS/exports/iiif/manifest.json."""
    from iiif_prezi3 import Manifest

    from heritage3d.core.colmap_io import read_views
    from heritage3d.testing.svg import fill, polygons_of

    manifest = json.loads((ws / "exports" / "iiif" / "manifest.json").read_text())
    Manifest(**manifest)  # raises when it is not a valid Presentation 3 manifest
    table = pd.read_csv(ws / "model" / "parts.csv").set_index("part_id")
    ious, visible_n, missing, extra, statue_n, statue_ious = [], 0, 0, 0, 0, []
    plinth = [int(k) for k, v in json.loads((ws / "model" / "labels.json").read_text()).items() if v["name"] == "plinth"]
    for canvas in manifest["items"]:
        stem = canvas["label"]["none"][0].rsplit(".", 1)[0]
        labels = cv2.imread(str(ws / "model" / "views" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
        by_label: dict[int, list] = {}
        for a in canvas["annotations"][0]["items"]:
            ids = [b["value"] for b in a["body"] if b["purpose"] == "identifying"]
            if not ids:  # the statue's outline
                statue_n += 1
                drawn = fill(polygons_of(a["target"]["selector"]["value"]), labels.shape[1], labels.shape[0])
                truth = (labels != 255) & ~np.isin(labels, plinth)
                statue_ious.append((drawn & truth).sum() / max((drawn | truth).sum(), 1))
                continue
            pid = int(ids[0].split("=")[1])
            by_label.setdefault(int(table.loc[pid, "label_id"]), []).extend(polygons_of(a["target"]["selector"]["value"]))
        visible = {int(v) for v in np.unique(labels) if v not in (0, 255)}
        visible_n += len(visible)
        missing += len(visible - set(by_label))
        extra += len(set(by_label) - visible)
        for lab, polys in by_label.items():
            drawn, truth = fill(polys, labels.shape[1], labels.shape[0]), labels == lab
            ious.append((drawn & truth).sum() / max((drawn | truth).sum(), 1))
    return {"canvases": len(manifest["items"]), "registered": len(read_views(ws / "dense" / "sparse")),
            "visible": visible_n, "missing": missing, "extra": extra,
            "iou_min": min(ious) if ious else float("nan"), "iou_median": float(np.median(ious)) if ious else float("nan"),
            "statues": statue_n, "statue_iou_min": min(statue_ious) if statue_ious else float("nan")}


def check_e57(ws: Path) -> dict:
    """Both readers on WS/exports/points.e57, against WS/model/points.ply and the part table."""
    import e57
    import pye57

    from heritage3d.core.io import read_ply

    path = ws / "exports" / "points.e57"
    pts = read_ply(ws / "model" / "points.ply")
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64)
    rgb = np.stack([pts["red"], pts["green"], pts["blue"]], 1)
    size = float(np.linalg.norm(xyz.max(0) - xyz.min(0)))
    table = pd.read_csv(ws / "model" / "parts.csv").set_index("name")
    f = pye57.E57(str(path))
    counts_ok, err, colours_ok = 0, 0.0, True
    for i in range(f.scan_count):
        name = f.get_header(i).node["name"].value()
        data = f.read_scan(i, colors=True, intensity=True)
        sel = pts["scalar_part"] == table.loc[name, "part_id"]
        counts_ok += len(data["cartesianX"]) == table.loc[name, "points"] == sel.sum()
        got = np.stack([data["cartesianX"], data["cartesianY"], data["cartesianZ"]], 1)
        err = max(err, float(np.abs(got - xyz[sel]).max()))  # the run's export is at scale 1
        colours_ok &= bool(np.array_equal(np.stack([data["colorRed"], data["colorGreen"], data["colorBlue"]], 1), rgb[sel]))
    other = e57.read_points(str(path))
    return {"scans": f.scan_count, "parts": len(table), "counts_ok": counts_ok, "points": len(xyz),
            "e57_points": len(other.points), "max_err_of_size": err / size, "colours": colours_ok,
            "bytes": path.stat().st_size}


def check_laz(ws: Path) -> dict:
    import laspy

    las_path, laz_path = ws / "exports" / "points.las", ws / "exports" / "points.laz"
    las, laz = laspy.read(las_path), laspy.read(laz_path, laz_backend=laspy.LazBackend.Lazrs)
    same = all(np.array_equal(np.asarray(laz[d]), np.asarray(las[d])) for d in ("X", "Y", "Z", "classification"))
    return {"points": len(laz.points), "las_points": len(las.points), "same": same,
            "ratio": las_path.stat().st_size / laz_path.stat().st_size, "bytes": laz_path.stat().st_size}


def check_deposit(ws: Path) -> dict:
    import bagit

    folder = next(p for p in (ws / "exports").iterdir() if p.is_dir() and (p / "bagit.txt").exists())
    bag = bagit.Bag(str(folder))
    valid = bag.is_valid()
    zips = sorted((ws / "exports").glob("*.zip"))
    with zipfile.ZipFile(zips[0]) as z:
        zip_ok, zip_files = z.testzip() is None, len(z.namelist())
    photos = json.loads((folder / "data" / "metadata.json").read_text())["capture"]["photos"]
    return {"bag": folder.name, "valid": valid, "payload": len(bag.payload_entries()), "zip": zips[0].name,
            "zip_ok": zip_ok, "zip_files": zip_files, "zip_bytes": zips[0].stat().st_size,
            "photos": len(photos), "dated": sum(bool(p.get("datetime_original")) for p in photos)}


def report(ws: Path, seconds: float) -> list[str]:
    i, e, l, d = check_iiif(ws), check_e57(ws), check_laz(ws), check_deposit(ws)
    mb = 1 / 1e6
    rows = [
        ["IIIF manifest (iiif-prezi3 loads it)",
         f"{i['canvases']} canvases for {i['registered']} registered photos; {i['visible'] - i['missing']} of "
         f"{i['visible']} visible parts annotated, {i['extra']} not visible annotated; "
         + (f"polygon IoU against the label maps min {i['iou_min']:.3f}, median {i['iou_median']:.3f}"
            if i["visible"] else "no named part in the model")
         + f"; the statue outlined on {i['statues']} canvases, IoU min {i['statue_iou_min']:.3f}"],
        ["E57 (pye57; `e57` reads it too)",
         f"{e['scans']} Data3D for {e['parts']} part rows, {e['counts_ok']} with the table's point count; "
         f"`e57` reads {e['e57_points']:,} of {e['points']:,} points; coordinates within "
         f"{e['max_err_of_size']:.1e} of the model size; colours {'equal' if e['colours'] else 'DIFFER'}; "
         f"{e['bytes'] * mb:.1f} MB"],
        ["LAZ (laspy + lazrs)",
         f"{l['points']:,} points ({l['las_points']:,} in the LAS), coordinates and classes "
         f"{'equal' if l['same'] else 'DIFFER'}; {l['ratio']:.1f}x smaller than the LAS ({l['bytes'] * mb:.1f} MB)"],
        ["deposit (bagit validates it)",
         f"bag `{d['bag']}` {'valid' if d['valid'] else 'INVALID'}, {d['payload']} payload files; "
         f"`{d['zip']}` {'tests clean' if d['zip_ok'] else 'CORRUPT'} in zipfile, {d['zip_files']} files, "
         f"{d['zip_bytes'] * mb:.1f} MB; metadata.json: {d['dated']} of {d['photos']} photos with an EXIF date"],
    ]
    return [f"`{ws}`: `heritage3d export --format {FORMATS}` {seconds:.1f} s wall.",
            md_table(["format", "read back"], rows)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-w", "--workspace", type=Path, action="append", required=True,
                    help="a fused workspace (heritage3d run); repeat for more")
    add_markdown_arg(ap)
    args = ap.parse_args()
    body = [part for ws in args.workspace for part in report(ws, export(ws))]
    print("\n\n".join(body))
    if args.markdown:
        write_section("archive", body, title="Archive exports read back", path=args.markdown,
                      notes=args.markdown_note)


if __name__ == "__main__":
    main()
