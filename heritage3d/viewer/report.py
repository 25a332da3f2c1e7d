"""``WS/report/index.html``: one page linking the viewer, the SfM diagnostics plots, the
depth coverage, the segmentation contact sheet, the part labels rendered into six of the
photos, the texture summary and the part table (whatever exists)."""
from __future__ import annotations

import html
import os
from pathlib import Path

from ..core.io import atomic_file, read_json
from ..core.workspace import Workspace

_STYLE = ("body{font:14px/1.4 system-ui,sans-serif;margin:20px;max-width:1100px}"
          "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}"
          "th{background:#eee}td:first-child,th:first-child{text-align:left}img{max-width:100%}"
          ".missing{color:#999}")


def _rel(path: Path, start: Path) -> str:
    return html.escape(Path(os.path.relpath(path, start)).as_posix(), quote=True)


def _fmt(v) -> str:
    if isinstance(v, float):
        return "" if v != v else f"{v:.4g}"
    return html.escape(str(v))


def _table(rows: list[dict], cols: list[str]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
    body = "".join("<tr>" + "".join(f"<td>{_fmt(r.get(c, ''))}</td>" for c in cols) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _gallery(folder: Path, pattern: str, here: Path, count: int = 6) -> str | None:
    """``count`` of the images ``folder/pattern``, spread over the photos, as linked
    thumbnails (None when there are none)."""
    files = sorted(folder.glob(pattern)) if folder.is_dir() else []
    if not files:
        return None
    pick = [files[i] for i in sorted({round(k * (len(files) - 1) / (count - 1)) for k in range(count)})]
    return "".join(f"<a href=\"{_rel(p, here)}\"><img src=\"{_rel(p, here)}\" alt=\"{html.escape(p.name)}\" "
                   "style=\"height:260px;margin:2px\"></a>" for p in pick) + \
        f"<p>{len(pick)} of {len(files)} photos; all in {html.escape(_rel(folder, here))}/</p>"


def _texture(ws: Workspace) -> str | None:
    """The texture summary of ``report/texture.json``, or None."""
    tex = ws.report / "texture.json"
    if not tex.exists():
        return None
    t = read_json(tex)
    gains = t.get("view_gains") or []
    rows = {"faces": t.get("faces"), "patches": t.get("patches"), "photos": t.get("views"),
            "photos with statue masks": t.get("masked_views"), "faces no photo sees": t.get("unseen_faces"),
            "texels moved off the background": t.get("texels_off_background"),
            "photo gains (min..max over channels)":
                f"{min(map(min, gains)):.3f}..{max(map(max, gains)):.3f}" if gains else "-"}
    glb = ws.exports / "textured.glb"
    return _table([{"": k, "value": v} for k, v in rows.items()], ["", "value"]) + \
        (f"<p><a href=\"{_rel(glb, ws.report)}\">textured.glb</a></p>" if glb.exists() else "")


def _parts(ws: Workspace) -> str | None:
    """The part table of ``model/parts.csv``, or None."""
    parts = ws.model / "parts.csv"
    if not parts.exists():
        return None
    import pandas as pd
    table = pd.read_csv(parts)
    return _table(table.to_dict("records"), list(table.columns)) + \
        f"<p><a href=\"{_rel(parts, ws.report)}\">parts.csv</a></p>"


def write_report(ws: Workspace, viewer: Path | None = None) -> Path:
    """Write ``WS/report/index.html`` (links are relative, so the workspace can move); returns it."""
    ws = Workspace(ws) if not isinstance(ws, Workspace) else ws
    here = ws.report
    out = [f"<!DOCTYPE html><html lang=en><head><meta charset=utf-8><title>heritage3d report: "
           f"{html.escape(ws.root.name)}</title><style>{_STYLE}</style></head><body>",
           f"<h1>heritage3d report: {html.escape(ws.root.name)}</h1>"]

    def section(title: str, body: str | None, missing: str) -> None:
        out.append(f"<h2>{title}</h2>" + (body if body else f"<p class=missing>{missing}</p>"))

    viewer = Path(viewer) if viewer else ws.root / "viewer" / "index.html"
    section("3D viewer", f"<p><a href=\"{_rel(viewer, here)}\">open the viewer</a> "
                         f"({html.escape(str(viewer))})</p>" if viewer.exists() else None,
            "no viewer yet (heritage3d view -w WS)")

    sfm = here / "sfm.json"
    body = None
    if sfm.exists():
        t = read_json(sfm).get("totals", {})
        body = _table([{"": k, "value": v if not isinstance(v, list) else ", ".join(map(str, v)) or "-"}
                       for k, v in t.items()], ["", "value"]) + "<p><a href=\"sfm.json\">sfm.json</a></p>"
    section("Structure from motion", body, "no report/sfm.json (run reconstruct)")
    for png, title in (("sfm_views.png", "SfM diagnostics per view"), ("depth_coverage.png", "Depth coverage")):
        p = here / png
        section(title, f"<img src=\"{png}\" alt=\"{title}\">" if p.exists() else None, f"no report/{png}")

    sheet = ws.segments / "contact_sheet.png"
    if sheet.exists():
        section("Segmentation contact sheet", f"<a href=\"{_rel(sheet, here)}\"><img src=\"{_rel(sheet, here)}\" "
                                              "alt=\"contact sheet\"></a>", "")
    for folder, pattern, title, missing in (
            (ws.segments / "preview", "*.png", "The segmenter's masks", "no segments/preview (run segment)"),
            (ws.prior / "preview", "*.png", "The pose prior's labels", "no prior/preview (segment with the prior)"),
            (ws.model / "views", "*_preview.jpg", "Part labels in the photos", "no model/views (fuse with views on)")):
        section(title, _gallery(folder, pattern, here), missing)

    section("Texture", _texture(ws), "no report/texture.json (heritage3d texture -w WS)")
    section("Part table", _parts(ws), "no model/parts.csv (run fuse)")

    others = sorted(p.name for p in here.glob("*.json") if p.name != "sfm.json") if here.is_dir() else []
    if others:  # evaluate.json, texture.json, stages.json, ... written by other stages
        out.append("<h2>Other reports</h2><ul>" + "".join(f"<li><a href=\"{html.escape(n)}\">{html.escape(n)}</a></li>"
                                                       for n in others) + "</ul>")
    exports = sorted(p for p in ws.exports.rglob("*") if p.is_file()) if ws.exports.is_dir() else []
    section("Exports", "<ul>" + "".join(f"<li><a href=\"{_rel(p, here)}\">{html.escape(p.name)}</a></li>"
                                        for p in exports) + "</ul>" if exports else None, "no exports")
    out.append("</body></html>\n")
    path = here / "index.html"
    with atomic_file(path) as tmp:
        tmp.write_text("\n".join(out))
    return path
