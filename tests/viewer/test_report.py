"""WS/report/index.html links every diagnostic that exists, with relative links that resolve."""
from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

from heritage3d.viewer.report import write_report
from heritage3d.core.workspace import Workspace


def _links(page: Path) -> list[str]:
    return re.findall(r'(?:href|src)="([^"#]+)"', page.read_text())


def test_report_links_resolve(model_ws, viewer_index, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(model_ws / "model", ws / "model")
    shutil.copytree(viewer_index.parent, ws / "viewer")
    (ws / "report").mkdir()
    (ws / "report" / "sfm.json").write_text(json.dumps({"totals": {"images": 12, "registered": 12,
                                                                   "unregistered": [], "points": 850}}))
    for png in ("report/sfm_views.png", "report/depth_coverage.png", "segments/contact_sheet.png"):
        (ws / png).parent.mkdir(exist_ok=True)
        (ws / png).write_bytes(b"\x89PNG")
    for folder in ("segments/preview", "prior/preview"):  # the per-photo masks that were fused
        (ws / folder).mkdir(parents=True)
        for i in range(8):
            (ws / folder / f"view_{i:03d}.png").write_bytes(b"\x89PNG")
    (ws / "report" / "evaluate.json").write_text("{}")
    (ws / "report" / "texture.json").write_text(json.dumps({
        "faces": 1000, "patches": 7, "views": 2, "masked_views": 2, "unseen_faces": 3,
        "texels_off_background": 5, "view_gains": [[1.0, 0.98, 1.02], [0.91, 1.0, 1.12]]}))
    page = write_report(Workspace(ws))
    assert page == ws / "report" / "index.html"
    links = _links(page)
    for expected in ("../viewer/index.html", "sfm_views.png", "depth_coverage.png",
                     "../segments/contact_sheet.png", "../model/parts.csv", "sfm.json", "evaluate.json"):
        assert expected in links, expected
    assert all((page.parent / link).exists() for link in links)
    text = page.read_text()
    import pandas as pd
    for name in pd.read_csv(ws / "model" / "parts.csv")["name"]:
        assert f"<td>{name}</td>" in text        # the part table is on the page
    assert "<td>registered</td><td>12</td>" in text
    assert "<td>photos with statue masks</td><td>2</td>" in text and "<td>0.910..1.120</td>" in text
    previews = sorted((ws / "model" / "views").glob("*_preview.jpg"))
    shown = [link for link in links if link.endswith("_preview.jpg")]
    assert len(previews) >= 6 and len(set(shown)) == 6  # six photos, spread over the set
    assert f"../model/views/{previews[0].name}" in shown and f"../model/views/{previews[-1].name}" in shown
    for folder in ("segments", "prior"):
        shown = {link for link in links if link.startswith(f"../{folder}/preview/")}
        assert len(shown) == 6 and f"../{folder}/preview/view_007.png" in shown, folder
    assert text.count("<p class=missing>") == 1 and "no exports" in text  # only the exports are absent


def test_report_names_what_is_missing(model_ws, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(model_ws / "model", ws / "model")
    text = write_report(Workspace(ws)).read_text()
    for what in ("no viewer yet", "no report/sfm.json", "no report/sfm_views.png",
                 "no segments/preview", "no prior/preview", "no exports", "no report/texture.json"):
        assert what in text, what
    assert "../model/parts.csv" in _links(ws / "report" / "index.html")
