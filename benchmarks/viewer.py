"""Viewer data size and time to first frame: a demo-sized workspace and a 1 M-point model.

For each workspace: ``heritage3d.viewer.main`` (build time, data.js and folder size),
then headless Chromium (Debian's, software WebGL: SwiftShader on the CPU, so a real
GPU is faster) opens the viewer from file:// and the script reads the time to the first
frame (ms after navigation start, i.e. parsing the data, decoding the buffers, building
the scene and drawing it), the median time of a redraw (all points, and the sample drawn
while the camera moves), of a colour-mode switch and of a click (raycast pick) in the
middle of the canvas.

The 1 M-point model is the demo model's points replicated with jitter inside one voxel
(labels, confidences, colours and the part table kept), written into a copy of its
workspace, so it looks like a fused model at a finer voxel.

    python benchmarks/viewer.py --ws demo/workspace [--points 1000000] [--budget 1000000] [--json out.json]
        [--screenshot docs/viewer_demo.png] [--markdown [FILE]]

``--markdown`` also writes the table into this benchmark's section of docs/benchmarks.md.
"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from _markdown import add_markdown_arg, md_table, write_section

from heritage3d.core.io import read_ply, write_ply
from heritage3d.viewer import main as view
from heritage3d.viewer.browser import console_errors, open_browser, wait_ready


def upsampled_ws(ws: Path, n: int, out: Path) -> Path:
    """A copy of workspace ``ws`` whose model has ``n`` points (jittered copies of its own)."""
    (out / "dense").mkdir(parents=True)
    shutil.copytree(ws / "dense" / "sparse", out / "dense" / "sparse")
    (out / "dense" / "images").symlink_to((ws / "dense" / "images").resolve())
    shutil.copytree(ws / "model", out / "model", ignore=shutil.ignore_patterns("clouds"))
    pts = read_ply(ws / "model" / "points.ply")
    voxel = json.loads((ws / "model" / "manifest.json").read_text()).get("voxel_size") or 0.005
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(pts["x"]), n)
    fields = {k: v[idx] for k, v in pts.items()}
    for k in ("x", "y", "z"):
        fields[k] = (fields[k] + rng.uniform(-voxel / 2, voxel / 2, n)).astype(np.float32)
    write_ply(out / "model" / "points.ply", fields)
    return out


def in_browser(index: Path, profile: Path, screenshot: Path | None = None) -> dict:
    driver = open_browser(profile, 1280, 800)
    try:
        t0 = time.perf_counter()
        driver.get(index.as_uri())
        first = wait_ready(driver, timeout=600)
        wall = time.perf_counter() - t0
        if screenshot:  # the whole page as first drawn (the README's picture)
            driver.execute_script("h3d.renderNow()")
            driver.save_screenshot(str(screenshot))
        # a 1-pixel readPixels after each draw waits for the GPU process to finish it
        redraw = driver.execute_script(
            "const gl = document.querySelector('#view canvas').getContext('webgl2'), px = new Uint8Array(4);"
            "const t = []; for (let i = 0; i < 5; i++) { const a = performance.now(); h3d.renderNow(); "
            "gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px); t.push(performance.now() - a); }"
            "return t;")
        driver.execute_script("h3d.setMoving(true)")
        moving = driver.execute_script(
            "const gl = document.querySelector('#view canvas').getContext('webgl2'), px = new Uint8Array(4);"
            "const t = []; for (let i = 0; i < 5; i++) { const a = performance.now(); h3d.renderNow(); "
            "gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px); t.push(performance.now() - a); }"
            "return t;")
        driver.execute_script("h3d.setMoving(false)")
        switch = driver.execute_script(
            "const t = []; for (const m of ['confidence', 'photo', 'part']) { const a = performance.now(); "
            "h3d.setColorMode(m); h3d.renderNow(); t.push(performance.now() - a); } return t;")
        from selenium.webdriver.common.action_chains import ActionChains
        canvas = driver.find_element("css selector", "#view canvas")
        picks = []
        for _ in range(3):
            ActionChains(driver).move_to_element(canvas).click().perform()
            picks.append(driver.execute_script("return h3d.lastPickMs"))
        errors = console_errors(driver)
        heap = driver.execute_script("return performance.memory ? performance.memory.usedJSHeapSize : null")
    finally:
        driver.quit()
    return {"first_frame_ms": first, "wall_to_first_frame_s": wall, "redraw_ms": statistics.median(redraw),
            "moving_redraw_ms": statistics.median(moving),
            "colour_switch_ms": statistics.median(switch), "pick_ms": statistics.median(picks),
            "js_heap_mb": heap / 1e6 if heap else None, "console_errors": errors}


def measure(ws: Path, out: Path, budget: int, profile: Path, screenshot: Path | None = None) -> dict:
    t0 = time.perf_counter()
    index = view({"points": budget}, ws, out=out, overwrite=True, report=False)
    build = time.perf_counter() - t0
    meta_text = (out / "data.js").read_text()[:2_000_000]
    row = {"workspace": str(ws), "build_s": build, "data_js_mb": (out / "data.js").stat().st_size / 1e6,
           "folder_mb": sum(p.stat().st_size for p in out.rglob("*") if p.is_file()) / 1e6}
    head = json.loads(meta_text[len("window.H3D = {\"meta\": "):meta_text.index(", \"buffers\": {")])
    row.update(points=head["points"]["count"], total_points=head["points"]["total"], meshes=len(head["meshes"]),
               cameras=len(head["cameras"]))
    row.update(in_browser(index, profile, screenshot))
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ws", type=Path, default=Path("demo/workspace"), help="a workspace with a model")
    ap.add_argument("--points", type=int, default=1_000_000, help="points of the large model")
    ap.add_argument("--budget", type=int, default=1_000_000, help="viewer point budget (--points of view)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--screenshot", type=Path, default=None, help="PNG of the page for the first workspace")
    add_markdown_arg(ap)
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rows.append(measure(args.ws, tmp / "viewer_demo", args.budget, tmp / "p1", args.screenshot))
        big = upsampled_ws(args.ws, args.points, tmp / "big")
        rows.append(measure(big, tmp / "viewer_big", args.budget, tmp / "p2"))
    cols = ["points", "total_points", "meshes", "cameras", "build_s", "data_js_mb", "folder_mb", "first_frame_ms",
            "wall_to_first_frame_s", "redraw_ms", "moving_redraw_ms", "colour_switch_ms", "pick_ms", "js_heap_mb"]
    print("| model | " + " | ".join(cols) + " |")
    print("|---" * (len(cols) + 1) + "|")
    for name, r in zip(("demo workspace", f"{args.points:,}-point model"), rows):
        print(f"| {name} | " + " | ".join(f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")
        if r["console_errors"]:
            print("  console errors:", r["console_errors"])
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    if args.markdown:
        names = ("demo workspace", f"{args.points:,}-point model")
        write_section("viewer", [
            f"Headless Chromium with software WebGL (SwiftShader, on the CPU), viewer point budget {args.budget:,}; "
            "times in ms after navigation start, medians for redraws, colour switch and pick:",
            md_table(["model", *cols], [[n, *(float(f"{r[c]:.3g}") if isinstance(r[c], float) else r[c] for c in cols)]
                                        for n, r in zip(names, rows)], floatfmt="{:g}")],
            title="Browser viewer", path=args.markdown,
                  notes=args.markdown_note)


if __name__ == "__main__":
    main()
