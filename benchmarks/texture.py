"""Texture benchmark: MRF view selection + seam levelling vs the best view per face.

Data:
  demo    the 36-view 800x600 synth scene (seed 0), as a ground-truth workspace (exact
          cameras and depth) fused with its GT annotations;
  real    a scanned statue from ../shared/data (Stanford Lucy, 100 k faces) scaled to
          1.6 m, with a solid stone albedo at its vertices (interpolated), rendered by ray casting into 36 ring views at
          800x600 with a per-photo exposure / white-balance gain (0.85-1.15 per channel,
          as auto-exposure gives), and an indexed model of 80 k surface samples.
Per method: seam cost (summed mean |RGB| jump across seam edges), patches, time of
selection + atlas, and leave-one-view-out PSNR / SSIM on statue pixels (texture without
view k, rendered into view k) over --holdout views. The ``ar`` stage time is the
whole ``heritage3d texture WS --budget ar`` (surface, visibility, MRF, atlas, files).

  photos  real photo workspaces given with --ws NAME=WS (after heritage3d run: SfM
          cameras, MVS depth, the segmenter's statue masks in WS/segments); LOO PSNR
          counts the held-out photo's statue-mask pixels only.

    python benchmarks/texture.py [--work DIR] [--scene DIR] [--holdout 4] [--only demo|real|photos]
        [--ws NAME=WS ...] [--markdown [FILE]]

``--markdown`` also writes the tables into this benchmark's section of docs/benchmarks.md.
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from _markdown import add_markdown_arg, md_table, write_section

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"

METHODS = [("best view", "best", False, False), ("MRF", "mrf", False, False),
           ("MRF + levelling + blending", "mrf", True, True)]


def demo_workspace(work: Path, scene: Path | None) -> tuple[Path, Path]:
    from heritage3d.fuse import main as fuse
    from heritage3d.synth import SynthConfig, main as synth
    from heritage3d.testing.workspace import workspace_from_gt

    scene = scene or work / "scene"
    if not (scene / "gt" / "annotations.json").exists():
        synth(SynthConfig(views=36, width=800, height=600, seed=0), scene, overwrite=True)
    ws = work / "demo_ws"
    if not (ws / "model" / "manifest.json").exists():
        workspace_from_gt(scene, ws, overwrite=True)
        fuse({}, ws, annotations=scene / "gt" / "annotations.json", overwrite=True)
    return ws, scene


def real_workspace(work: Path, mesh_path: Path) -> Path:
    import trimesh

    from heritage3d.synth.texture import SolidNoise, statue_albedo
    from heritage3d.testing import texture as S

    ws = work / "real_ws"
    if (ws / "model" / "manifest.json").exists():
        return ws
    m = trimesh.load(mesh_path, force="mesh", process=True)
    V = np.asarray(m.vertices, float)
    ext = V.max(0) - V.min(0)
    up = int(np.argmax(ext))  # the statue's longest axis is its height
    if up != 2:
        V = V[:, [i for i in range(3) if i != up] + [up]]
    V = (V - [*(V.max(0)[:2] + V.min(0)[:2]) / 2, V.min(0)[2]]) * (1.6 / ext[up])
    F = np.asarray(m.faces)
    noise = SolidNoise(7)

    # albedo at the vertices (0.3-1 M surface samples per view would take minutes under load)
    colour = statue_albedo("stone", noise, V, np.full(len(V), 0.003)) * 255

    views = S.ring_views([0, 0, 0.8], 3.2, 36, 800, 600, fov_deg=40, elevations=(8.0, 24.0, 40.0))
    gains = [tuple(g) for g in np.random.default_rng(0).uniform(0.85, 1.15, (36, 3))]
    S.build_workspace(ws, V, F, colour, views, lambda p: (p[:, 2] > 1.35).astype(int),
                      {0: "body", 1: "face"}, gains=gains, points=80000)
    return ws


def evaluate(name: str, ws: Path, holdout: int, masks=None) -> list[str]:
    """Print the figures of one workspace; returns them as markdown blocks."""
    from heritage3d.texture import TextureConfig, run, texture_surface
    from heritage3d.texture.atlas import patches, seam_cost
    from heritage3d.texture.metrics import leave_one_out

    import resource

    def cpu():
        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_utime + r.ru_stime

    t0, c0 = time.perf_counter(), cpu()
    glb, ctx, rgb, rep = run({"budget": "ar"}, ws)
    t_ar, c_ar = time.perf_counter() - t0, cpu() - c0
    print(f"\n== {name}: {rep['views']} views, {rep['faces']} faces (ar budget), atlas "
          f"{rep['atlas'][0]}^2")
    # CPU seconds: what the run costs whatever else loads the machine (2 cores: wall >= CPU / 2)
    print(f"heritage3d texture --budget ar: {t_ar:.1f} s wall, {c_ar:.1f} s CPU (stage times {rep['seconds']}), "
          f"GLB {os.path.getsize(glb) / 1e6:.2f} MB, {rep['patches']} patches, seam cost {rep['seam_cost']:.0f}")

    conf = TextureConfig.from_dict({"budget": "ar"})
    V, F, photos = ctx.V, ctx.F, ctx.photos
    held = np.linspace(0, len(photos), holdout, endpoint=False).astype(int)
    rows = []
    for label, method, lev, ble in METHODS:
        t = time.perf_counter()
        tex, _ = texture_surface(ctx, conf, rgb, method, levelling=lev, blending=ble)
        sec = time.perf_counter() - t
        sc = seam_cost(tex, V, F, ctx.adj, ctx.edges)
        loo = [leave_one_out(ctx, conf, rgb, int(k), method, lev, ble,
                             photos[k].mask if masks == "photo" else None if masks is None else masks(photos[k].name))
               for k in held]
        rows.append((label, np.mean([r["psnr"] for r in loo]), np.mean([r["ssim"] for r in loo]),
                     sc["seam_cost"], sc["seam_edges"], sc["seam_mean"], patches(F, ctx.adj, tex.labels), sec,
                     [round(r["psnr"], 2) for r in loo], np.mean([r["psnr_gain"] for r in loo])))
    print(f"leave-one-view-out over views {held.tolist()}:")
    print("| method | LOO PSNR dB | LOO SSIM | seam cost | seam edges | mean jump | patches | time s |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]:.2f} | {r[2]:.4f} | {r[3]:.0f} | {r[4]} | {r[5]:.1f} | {r[6]} | {r[7]:.1f} |")
    for r in rows:
        print(f"  {r[0]}: per held-out view PSNR {r[8]}; exposure-matched LOO PSNR {r[9]:.2f} dB")
    b, m = rows[0], rows[-1]
    print(f"MRF + levelling vs best view: PSNR {m[1] - b[1]:+.2f} dB (target >= +1), "
          f"seam cost x{m[3] / max(b[3], 1e-9):.2f} (target <= 0.5)")
    return [f"**{name}**: {rep['views']} views, {rep['faces']} faces (`--budget ar`), atlas "
            f"{rep['atlas'][0]}²; `heritage3d texture --budget ar` {t_ar:.1f} s wall, "
            f"{c_ar:.1f} s CPU, GLB {os.path.getsize(glb) / 1e6:.2f} MB. Leave-one-view-out over views "
            f"{held.tolist()}:",
            md_table(["method", "LOO PSNR", "exposure-matched", "LOO SSIM", "seam cost", "seam edges", "mean jump",
                      "patches", "time"],
                     [[r[0], f"{r[1]:.2f} dB", f"{r[9]:.2f} dB", f"{r[2]:.4f}", f"{r[3]:.0f}", r[4], f"{r[5]:.1f}",
                       r[6], f"{r[7]:.1f} s"] for r in rows]),
            "Exposure-matched: the render times the per-channel gain that best fits the held-out photo (its "
            "exposure, unknown to a texture made without it). "
            f"MRF + levelling + blending against best view: PSNR {m[1] - b[1]:+.2f} dB "
            f"({m[9] - b[9]:+.2f} dB exposure-matched), seam cost "
            f"×{m[3] / max(b[3], 1e-9):.2f}."]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/h3d_texture_bench"))
    ap.add_argument("--scene", type=Path, default=None, help="an existing synth scene (36 views, 800x600, seed 0)")
    ap.add_argument("--mesh", type=Path, default=SHARED / "mesh_stanford_lucy_decimated" / "lucy.obj")
    ap.add_argument("--holdout", type=int, default=4)
    ap.add_argument("--only", choices=["demo", "real", "photos"], default=None)
    ap.add_argument("--ws", action="append", default=[], metavar="NAME=WS",
                    help="a real photo workspace with its indexed model (repeatable)")
    add_markdown_arg(ap)
    args = ap.parse_args()
    md = []
    import cv2
    cv2.setNumThreads(2)
    args.work.mkdir(parents=True, exist_ok=True)
    if args.only in (None, "demo"):
        from heritage3d.synth import gt_labels_path
        ws, scene = demo_workspace(args.work, args.scene)
        md += evaluate("demo scene (synth seed 0, GT workspace, GT-annotation fusion)", ws, args.holdout,
                       lambda name: cv2.imread(str(gt_labels_path(scene / "gt", name)), cv2.IMREAD_UNCHANGED) != 255)
    if args.only in (None, "real"):
        if not args.mesh.exists():
            print(f"\n{args.mesh}: not found, real statue skipped")
            md.append(f"Real scanned statue: skipped (`{args.mesh.name}` not found).")
        else:
            md += evaluate(f"real scanned statue ({args.mesh.parent.name}, rendered)",
                           real_workspace(args.work, args.mesh), args.holdout)
    if args.only in (None, "photos"):
        for item in args.ws:
            name, _, path = item.partition("=")
            md += evaluate(f"real photos ({name})", Path(path), args.holdout, "photo")
    if args.markdown:
        write_section("texture", md, title="Real photo sets" if args.only == "photos" else "Textured meshes",
                      path=args.markdown,
                  notes=args.markdown_note)


if __name__ == "__main__":
    main()
