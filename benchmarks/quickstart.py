"""The pictures and figures of docs/quickstart.md: a real photo set from folder to GLB.

Runs what the workspace lacks (``heritage3d run``, ``texture``, ``view``; each stage
resumes or is skipped when its output is there), then writes under ``--out``:

  quickstart_viewer.png    the viewer in headless Chromium: the statue in part colours
                           and the photos' cameras
  quickstart_report.png    the report page (WS/report/index.html), at half size
  quickstart_textured.jpg  the textured model (WS/exports/textured.glb, ray cast with its
                           atlas) beside the photo, in the cameras of three photos
  quickstart_labels.jpg    the model's part labels over two photos (WS/model/views)

and prints the part table, the texture report and the Khronos glTF validator's counts.

    python benchmarks/quickstart.py IMAGES -w WS [--out docs] [--markdown [FILE]]

``--markdown [FILE]`` also writes the figures into the generated section of FILE
(default docs/quickstart.md).
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import tempfile
from pathlib import Path

import cv2
import numpy as np
from _markdown import DEFAULT_PATH, add_markdown_arg, md_table, write_section

ROOT = Path(__file__).resolve().parents[1]
VALIDATOR = Path.home() / ".cache" / "heritage3d" / "gltf-validator" / "node_modules" / "gltf-validator"
_JS = """const v = require(process.argv[2]);
const data = new Uint8Array(require('fs').readFileSync(process.argv[3]));
v.validateBytes(data, {maxIssues: 1000}).then(r => console.log(JSON.stringify(r.issues)))
 .catch(e => { console.error(String(e)); process.exit(1); });"""


def build(images: Path, ws: Path) -> None:
    """heritage3d run (unless ``ws`` has a model), texture (unless it has a textured
    GLB) and view on ``images`` into ``ws``."""
    from heritage3d.pipeline import run
    from heritage3d.texture import main as texture
    from heritage3d.viewer import main as view

    if not (ws / "model" / "manifest.json").exists():
        run(images, ws)
    if not (ws / "exports" / "textured.glb").exists():
        texture({}, ws)
    view({}, ws, overwrite=True)


def validate(glb: Path) -> dict | None:
    """Khronos glTF validator issue counts of ``glb`` (None when node or the validator,
    installed by tests/texture/test_cli.py, is not there)."""
    if not shutil.which("node") or not (VALIDATOR / "package.json").exists():
        return None
    with tempfile.TemporaryDirectory() as tmp:
        js = Path(tmp) / "validate.js"
        js.write_text(_JS)
        r = subprocess.run(["node", str(js), str(VALIDATOR), str(glb)], capture_output=True, text=True, timeout=300)
    if r.returncode:
        raise SystemExit(f"gltf-validator failed: {r.stderr[-300:]}")
    issues = json.loads(r.stdout)
    return {k: issues[k] for k in ("numErrors", "numWarnings", "numInfos", "numHints")}


def browser_shots(ws: Path, out: Path) -> None:
    """The viewer (part colours, cameras) and the report page in headless Chromium."""
    from heritage3d.viewer.browser import console_errors, open_browser, wait_ready

    with tempfile.TemporaryDirectory() as tmp:
        driver = open_browser(Path(tmp) / "profile", 1280, 800)
        try:
            driver.get((ws / "viewer" / "index.html").as_uri())
            wait_ready(driver, timeout=600)
            driver.execute_script("h3d.setColorMode('part'); h3d.renderNow()")
            driver.save_screenshot(str(out / "quickstart_viewer.png"))
            errors = console_errors(driver)
            driver.get((ws / "report" / "index.html").as_uri())
            # the whole page (at most 4000 px tall), then halved for the docs
            height = min(int(driver.execute_script("return document.body.scrollHeight")) + 40, 4000)
            driver.set_window_size(1280, height)
            png = out / "quickstart_report.png"
            driver.save_screenshot(str(png))
            img = cv2.imread(str(png), cv2.IMREAD_COLOR)
            cv2.imwrite(str(png), cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_AREA))
        finally:
            driver.quit()
    if errors:
        print("viewer console errors:", errors)


def textured_mesh(glb: Path):
    """(V (N, 3), F (M, 3), UV (N, 2), atlas (H, W, 3) RGB) of a textured.glb, all parts."""
    import trimesh

    scene = trimesh.load(glb, force="scene")
    V, F, UV, off, image = [], [], [], 0, None
    for node in scene.graph.nodes_geometry:
        tf, name = scene.graph[node]
        g = scene.geometry[name]
        V.append(trimesh.transform_points(g.vertices, tf))
        F.append(g.faces + off)
        UV.append(g.visual.uv)
        off += len(g.vertices)
        image = np.asarray(g.visual.material.baseColorTexture.convert("RGB"))
    return np.concatenate(V), np.concatenate(F), np.concatenate(UV), image


def crop_box(mask: np.ndarray, margin: float = 0.08) -> tuple[slice, slice]:
    """Rows and columns around the True pixels of mask (H, W), grown by ``margin`` of its size."""
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        return slice(None), slice(None)
    h, w = mask.shape
    my, mx = int(margin * h), int(margin * w)
    return slice(max(ys.min() - my, 0), min(ys.max() + my, h)), slice(max(xs.min() - mx, 0), min(xs.max() + mx, w))


def fit_height(img: np.ndarray, height: int) -> np.ndarray:
    return cv2.resize(img, (max(1, round(img.shape[1] * height / img.shape[0])), height),
                      interpolation=cv2.INTER_AREA)


def textured_sheet(ws: Path, out: Path, count: int = 3, height: int = 420) -> list[str]:
    """Photo | textured render pairs in ``count`` photos' cameras (spread over the set)."""
    from heritage3d.core.colmap_io import read_views
    from heritage3d.texture.atlas import sample
    from heritage3d.texture.select import cast_view, raycaster, read_rgb

    V, F, UV, atlas = textured_mesh(ws / "exports" / "textured.glb")
    scene = raycaster(V, F)
    views = read_views(ws / "dense" / "sparse")
    names = sorted(views)
    picked = [names[i] for i in np.linspace(0, len(names), count, endpoint=False).astype(int)]
    tiles = []
    for name in picked:
        v = views[name]
        fid, _, bary = cast_view(scene, v)
        hit = fid >= 0
        f = F[fid[hit]]
        w = np.stack([1 - bary[hit, 0] - bary[hit, 1], bary[hit, 0], bary[hit, 1]], 1)
        uv = (UV[f] * w[..., None]).sum(1)
        render = np.full((v.height, v.width, 3), 255, np.uint8)
        # trimesh gives glTF's UVs with v up (it flips them on loading)
        xy = np.stack([uv[:, 0] * atlas.shape[1], (1 - uv[:, 1]) * atlas.shape[0]], 1)
        render[hit] = np.clip(sample(atlas.astype(np.float32), xy), 0, 255).astype(np.uint8)
        photo = read_rgb(ws / "dense" / "images" / name)
        rows, cols = crop_box(hit)
        tiles.append(np.concatenate([fit_height(photo[rows, cols], height), fit_height(render[rows, cols], height)],
                                    1))
    sheet = np.concatenate([np.pad(t, ((0, 0), (0, 8), (0, 0)), constant_values=255) for t in tiles], 1)
    cv2.imwrite(str(out / "quickstart_textured.jpg"), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, 88])
    return picked


def labels_sheet(ws: Path, images: Path, out: Path, height: int = 520) -> list[str]:
    """The model's part labels (WS/model/views/<stem>.png, the photo's grid) in their
    schema colours over two photos, the rest of the photo dimmed, cropped to the statue."""
    from heritage3d.index import read_model

    colours = {k: v["color"] for k, v in read_model(ws / "model").labels.items()}
    maps = sorted((ws / "model" / "views").glob("*.png"))
    maps = [p for p in maps if not p.stem.endswith("_preview")]
    picked = [maps[0], maps[len(maps) // 2]] if len(maps) > 1 else maps
    tiles = []
    for path in picked:
        lab = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        photo = next((images / f"{path.stem}{ext}" for ext in (".JPG", ".jpg", ".png", ".PNG", ".jpeg")
                      if (images / f"{path.stem}{ext}").exists()), None)
        img = cv2.imread(str(photo), cv2.IMREAD_COLOR)[..., ::-1].astype(np.float32)
        lab = cv2.resize(lab, img.shape[1::-1], interpolation=cv2.INTER_NEAREST)
        paint = np.zeros_like(img)
        for k, c in colours.items():
            paint[lab == k] = c
        fg = lab != 255
        blend = np.where(fg[..., None], 0.45 * img + 0.55 * paint, 0.5 * img)
        rows, cols = crop_box(fg)
        tile = fit_height(np.clip(blend, 0, 255).astype(np.uint8)[rows, cols], height)
        tiles.append(np.pad(tile, ((0, 0), (0, 8), (0, 0)), constant_values=255))
    cv2.imwrite(str(out / "quickstart_labels.jpg"), cv2.cvtColor(np.concatenate(tiles, 1), cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, 88])
    return [p.stem for p in picked]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("images", type=Path, help="the photo folder")
    ap.add_argument("-w", "--workspace", type=Path, required=True)
    ap.add_argument("--out", type=Path, default=ROOT / "docs", help="folder of the pictures")
    add_markdown_arg(ap)
    args = ap.parse_args()
    ws = args.workspace
    build(args.images, ws)
    args.out.mkdir(parents=True, exist_ok=True)
    browser_shots(ws, args.out)
    shown = textured_sheet(ws, args.out)
    labelled = labels_sheet(ws, args.images, args.out)
    import pandas as pd

    parts = pd.read_csv(ws / "model" / "parts.csv")
    total = int(parts["points"].sum())
    parts["share"] = parts["points"] / total
    print(parts[["part_id", "name", "label", "points", "share", "views", "mean_confidence"]].to_string(index=False))
    tex = json.loads((ws / "report" / "texture.json").read_text())
    glb = ws / "exports" / "textured.glb"
    val = validate(glb)
    print(f"texture: {tex['faces']} faces, {tex['patches']} patches, {tex['masked_views']} of {tex['views']} "
          f"photos with statue masks, GLB {glb.stat().st_size / 1e6:.2f} MB; validator {val}")
    print("pictures:", ", ".join(sorted(p.name for p in args.out.glob("quickstart_*"))))
    if args.markdown:
        write_section("quickstart", [
            f"Photo set `{args.images.name}` ({tex['views']} registered photos), default options. "
            f"Part table ({len(parts)} rows, {total:,} points):",
            md_table(["part", "label", "points", "share", "views", "mean confidence"],
                     [[r.name, r.label, r.points, f"{r.share:.1%}", r.views, f"{r.mean_confidence:.2f}"]
                      for r in parts.itertuples()]),
            f"Textured GLB: {tex['faces']:,} faces, {tex['patches']:,} patches, {tex['masked_views']} of "
            f"{tex['views']} photos with statue masks, {glb.stat().st_size / 1e6:.2f} MB; Khronos glTF validator: "
            + ("not run (node or gltf-validator missing)" if val is None else
               f"{val['numErrors']} errors, {val['numWarnings']} warnings, {val['numInfos']} infos") + ". "
            f"Textured renders in the cameras of {', '.join(shown)}; labels over {', '.join(labelled)}."],
            title="What came out", notes=args.markdown_note,
            path=ROOT / "docs" / "quickstart.md" if args.markdown == DEFAULT_PATH else args.markdown)


if __name__ == "__main__":
    main()
