"""Fusion benchmark: 3D part mIoU and F-score of `vote` and `naive` fusion on synthetic scenes.

Fusion runs on a ground-truth workspace (``heritage3d.testing.workspace.workspace_from_gt``:
exact cameras and GT depth), which isolates fusion from reconstruction; with
``--recon-ws`` it also runs on a real reconstruct workspace of the same scene.

Mask sets
- gt:         the scene's own ``gt/annotations.json``;
- corrupted:  the same, corrupted reproducibly (``--seed``): left/right swapped in
              20 % of the views, every mask dilated or eroded by 5 px, 10 % of the
              masks dropped (statue masks included);
- segmenter:  the demo segmenter's predictions (``--segments SEG``, a
              ``heritage3d segment`` output for the scene's images), when given.

Throughput (input depth pixels per second) and peak memory (VmHWM of a fresh
process) of ``vote`` fusion are measured for 36 and 100 views.

    python benchmarks/fuse.py [--work /tmp/heritage3d_fuse_bench] [--skip-100] [--markdown [FILE]]

``--markdown`` also writes the figures into this benchmark's section of docs/benchmarks.md.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import resource
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from _markdown import add_markdown_arg, md_table, write_section


def corrupt_annotations(coco: dict, seed: int = 0, swap: float = 0.2, morph_px: int = 5,
                        drop: float = 0.1) -> dict:
    """A corrupted copy of a COCO dataset: left/right categories swapped in `swap` of the
    images, each mask dilated or eroded (at random) by `morph_px`, `drop` of the masks
    removed. Reproducible for a seed."""
    from heritage3d.core.coco import decode_mask, encode_mask
    from heritage3d.core.labels import load_schema

    rng = np.random.default_rng(seed)
    mirror = load_schema().mirror_map()
    images = {im["id"]: im for im in coco["images"]}
    swapped = {i for i in images if rng.random() < swap}
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * morph_px + 1,) * 2)
    anns = []
    for a in coco["annotations"]:
        if rng.random() < drop:
            continue
        im = images[a["image_id"]]
        m = decode_mask(a["segmentation"], im["height"], im["width"]).astype(np.uint8)
        m = cv2.dilate(m, k) if rng.random() < 0.5 else cv2.erode(m, k)
        if not m.any():
            continue
        cat = mirror.get(a["category_id"], a["category_id"]) if a["image_id"] in swapped else a["category_id"]
        anns.append({**a, "category_id": cat, "segmentation": encode_mask(m.astype(bool)),
                     "area": int(m.sum())})
    return {**coco, "annotations": anns}


def ensure_scene(path: Path, views: int, seed: int = 0) -> Path:
    from heritage3d.synth import SynthConfig, main

    if (path / "gt" / "scene.json").exists():
        return path
    print(f"rendering {views} views at 800x600 into {path} ...", flush=True)
    return main(SynthConfig(views=views, width=800, height=600, seed=seed), path)


def _fuse_eval(ws: Path, scene: Path, method: str, masks: dict) -> dict:
    from heritage3d import evaluate, fuse

    t = time.perf_counter()
    fuse.main({"method": method, "meshes": False}, ws, overwrite=True, **masks)
    dt = time.perf_counter() - t
    rep = evaluate.main(None, ws, scene, out=ws / "report" / f"evaluate_{method}.json")
    m2 = rep["masks_2d"] or {}
    return {"method": method, "miou3d": rep["labels_3d"]["miou_parts"], "body3d": rep["labels_3d"]["body_iou"],
            "fscore": rep["cloud"]["fscore"], "accuracy": rep["cloud"]["accuracy"],
            "completeness": rep["cloud"]["completeness"], "miou2d": m2.get("miou_parts", float("nan")),
            "iou3d": rep["labels_3d"]["iou"], "iou2d": m2.get("iou", {}), "fuse_s": dt,
            "rotation_deg": rep["cameras"]["rotation_deg_median"]}


def peak_memory_mb() -> float:
    """Peak resident memory of this process since it started (Linux VmHWM; ru_maxrss,
    which can carry the forking parent's peak, elsewhere)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _throughput_child(ws: str, annotations: str, q) -> None:
    from heritage3d import fuse
    from heritage3d.fuse.sources import AnnotationSource
    from heritage3d.core.labels import load_schema

    schema = load_schema()
    source = AnnotationSource(Path(annotations), schema)
    t = time.perf_counter()
    res = fuse.fuse_cloud({"method": "vote"}, Path(ws), source, schema)
    dt = time.perf_counter() - t
    q.put({"seconds": dt, "depth_pixels": res.depth_pixels, "points": len(res.cloud),
           "peak_rss_mb": peak_memory_mb()})


def throughput(ws: Path, scene: Path) -> dict:
    """Vote fusion (fuse_cloud: back-projection + voting, no index/meshes) in a fresh process."""
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_throughput_child, args=(str(ws), str(scene / "gt" / "annotations.json"), q))
    p.start()
    out = q.get()
    p.join()
    out["pixels_per_s"] = out["depth_pixels"] / out["seconds"]
    return out


def accuracy(args, work: Path, scene: Path, ws: Path) -> dict:
    """The mask-set x method tables and the acceptance lines; returns the figures."""
    from heritage3d.core.io import read_json, write_json

    coco = read_json(scene / "gt" / "annotations.json")
    corrupted = work / f"corrupted_seed{args.seed}.json"
    write_json(corrupted, corrupt_annotations(coco, args.seed))

    mask_sets = [("gt", {"annotations": scene / "gt" / "annotations.json"}),
                 ("corrupted", {"annotations": corrupted})]
    if args.segments:
        mask_sets.append(("segmenter", {"segments": args.segments}))
    rows = []
    for name, masks in mask_sets:
        for method in ("vote", "naive"):
            rows.append({"masks": name, **_fuse_eval(ws, scene, method, masks)})
    from heritage3d.core.colmap_io import read_views

    views = list(read_views(ws / "dense" / "sparse").values())
    print(table(rows, f"GT workspace (exact cameras + GT depth; isolates fusion), {scene}, "
                      f"{len(views)} views {views[0].width}x{views[0].height}"))
    results = {"gt_workspace": rows}

    if args.recon_ws:
        rrows = []
        for name, masks in mask_sets:
            for method in ("vote", "naive"):
                rrows.append({"masks": name, **_fuse_eval(args.recon_ws, scene, method, masks)})
        print(table(rrows, f"reconstruct workspace {args.recon_ws}"))
        results["recon_workspace"] = rrows

    def pick(masks, method):
        return next(r for r in rows if r["masks"] == masks and r["method"] == method)

    g, cv, cn = pick("gt", "vote"), pick("corrupted", "vote"), pick("corrupted", "naive")
    print(f"\nacceptance (GT workspace): GT masks vote 3D mIoU {g['miou3d']:.3f} (>= 0.90: "
          f"{g['miou3d'] >= 0.90}), F@1% {g['fscore']:.3f} (>= 0.90: {g['fscore'] >= 0.90})")
    print(f"corrupted masks: vote {cv['miou3d']:.3f} vs naive {cn['miou3d']:.3f}, gain "
          f"{cv['miou3d'] - cn['miou3d']:+.3f} (>= +0.10: {cv['miou3d'] - cn['miou3d'] >= 0.10})")
    if args.segments:
        s = pick("segmenter", "vote")
        print(f"segmenter masks: 2D mIoU {s['miou2d']:.3f}, 3D mIoU (vote) {s['miou3d']:.3f}")
    else:
        print("segmenter masks: not measured (pass --segments SEG with the demo segmenter's predictions)")
    return results


def table(rows: list[dict], title: str) -> str:
    lines = [title, f"{'masks':<11}{'method':<7}{'3D mIoU':>8}{'2D mIoU':>8}{'body3D':>8}{'F@1%':>7}"
                    f"{'acc':>7}{'compl':>7}{'fuse s':>8}"]
    for r in rows:
        lines.append(f"{r['masks']:<11}{r['method']:<7}{r['miou3d']:>8.3f}{r['miou2d']:>8.3f}{r['body3d']:>8.3f}"
                     f"{r['fscore']:>7.3f}{r['accuracy']:>7.3f}{r['completeness']:>7.3f}{r['fuse_s']:>8.1f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("/tmp/heritage3d_fuse_bench"))
    ap.add_argument("--scene", type=Path, default=None, help="36-view synth scene (rendered if absent)")
    ap.add_argument("--scene100", type=Path, default=None, help="100-view synth scene (rendered if absent)")
    ap.add_argument("--skip-100", action="store_true", help="skip the 100-view throughput run")
    ap.add_argument("--segments", type=Path, default=None, help="segmenter predictions for the 36-view scene")
    ap.add_argument("--recon-ws", type=Path, default=None,
                    help="a reconstruct workspace of the 36-view scene's images (fused with GT masks too)")
    ap.add_argument("--seed", type=int, default=0, help="corruption seed")
    ap.add_argument("--throughput-only", action="store_true", help="only the throughput/memory runs")
    ap.add_argument("--json", type=Path, default=None, help="write all figures here")
    add_markdown_arg(ap)
    args = ap.parse_args(argv)
    os.environ.setdefault("TQDM_DISABLE", "1")  # keep the printed figures readable

    from heritage3d.testing.workspace import workspace_from_gt

    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    scene = ensure_scene(args.scene or work / "scene36", 36)
    ws = workspace_from_gt(scene, work / "ws36", overwrite=True)
    results = {} if args.throughput_only else accuracy(args, work, scene, ws)
    print("\nthroughput of vote fusion (back-projection + voting; fresh process; this machine's CPUs)")
    tp = {"36": throughput(ws, scene)}
    if not args.skip_100:
        scene100 = ensure_scene(args.scene100 or work / "scene100", 100)
        ws100 = workspace_from_gt(scene100, work / "ws100", overwrite=True)
        tp["100"] = throughput(ws100, scene100)
    for n, r in tp.items():
        print(f"{n:>4} views: {r['depth_pixels'] / 1e6:.1f} M depth px in {r['seconds']:.1f} s = "
              f"{r['pixels_per_s'] / 1e6:.2f} M px/s, {r['points']} points, peak memory {r['peak_rss_mb']:.0f} MB")
    results["throughput"] = tp
    if args.json:
        args.json.write_text(json.dumps(results, indent=1, default=float))
    if args.markdown:
        write_markdown(args, results)
    return 0


def write_markdown(args, results: dict) -> None:
    cols = ["masks", "method", "3D part mIoU", "2D part mIoU", "body 3D IoU", "F@1 %", "accuracy", "completeness"]
    keys = ["masks", "method", "miou3d", "miou2d", "body3d", "fscore", "accuracy", "completeness"]
    md = []
    for key, what in (("gt_workspace", "**GT workspace** (exact cameras and GT depth: isolates fusion)"),
                      ("recon_workspace", f"**Reconstruct workspace** `{args.recon_ws}`")):
        if key in results:
            md += [f"{what}, 36 views; masks: GT, corrupted (seed {args.seed}: left/right swapped in 20 % of "
                   "the views, every mask dilated or eroded by 5 px, 10 % dropped)"
                   + (", the segmenter's predictions" if args.segments else "") + ":",
                   md_table(cols, [[r[k] for k in keys] for r in results[key]])]
    md += ["**Throughput** of `vote` fusion (reading, back-projection, voxel merge, voting; no outlier removal "
           "or meshes), fresh process, peak memory = its VmHWM:",
           md_table(["views", "depth pixels", "time", "throughput", "points", "peak memory"],
                    [[n, f"{r['depth_pixels'] / 1e6:.1f} M", f"{r['seconds']:.1f} s",
                      f"{r['pixels_per_s'] / 1e6:.2f} M px/s", r["points"], f"{r['peak_rss_mb']:.0f} MB"]
                     for n, r in results["throughput"].items()])]
    write_section("fuse", md, title="Multi-view fusion", path=args.markdown,
                  notes=args.markdown_note)


if __name__ == "__main__":
    sys.exit(main())
