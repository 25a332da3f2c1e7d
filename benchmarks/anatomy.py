"""Anatomy benchmark: the statue frame, 3D sides, propagated labels and part-only masks.

Per seed, a synthetic scene (``heritage3d synth``; each seed draws its own statue, with
a random yaw in [-180, 180) deg, pose, proportions and plinth) is fused on its GT
workspace (exact cameras and depth: isolates fusion) from three mask sets:

- gt:       the scene's ``gt/annotations.json``;
- free:     side-free masks (each pair's right member relabelled as the left one:
            all hands ``left_hand``, all legs ``left_leg``);
- swapped:  left/right swapped in a random half of the views (seeded).

and reports, per seed and in total: the frame's up / front errors against the scene's
truth (z up, facing R_z(yaw) +y); hand/leg instances on their GT side (evaluate's
``sides_3d``) for free and swapped; 3D part mIoU of swapped / gt; propagated 2D part
mIoU of the gt fusion's ``WS/model/views`` against the GT label maps. With
``--part-only``, one more scene (``--part-only-views``, default 36 views 800x600, seed
0) is fused from its COCO without the ``statue`` class: cloud F-score at 1 % and the
largest distance of a model point outside the GT statue's bounding box, / its height;
the same scene is fused from its GT masks too (``--sides 3d`` and ``2d``: fusion's
accuracy kept). With ``--adapt-model M`` (a segmenter checkpoint, e.g. the default
segmenter), on that scene (the demo scene: seed 0, 36 views, 800x600; GT workspace):
segment with M, fuse, ``adapt`` on the propagated labels, segment with the adapted
model, fuse again; 2D part mIoU of the masks (evaluate's ``masks_2d``, the photos
against their GT label maps) and 3D part mIoU before / after.

    python benchmarks/anatomy.py [--work /tmp/heritage3d_anatomy] [--seeds 10] [--views 24]
        [--size 400x300] [--sides 3d|2d] [--part-only] [--adapt-model M [--adapt-epochs N] [--adapt-min-score S] [--adapt-seed K]]
        [--json out.json]
        [--markdown [FILE]]    (also write this benchmark's section of docs/benchmarks.md)
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
from _markdown import add_markdown_arg, md_table, write_section


def scene(work: Path, seed: int, views: int, size: tuple[int, int]) -> Path:
    from heritage3d.synth import SynthConfig, main

    out = work / f"scene_s{seed}_v{views}_{size[0]}x{size[1]}"
    if not (out / "gt" / "points.ply").exists():
        shutil.rmtree(out, ignore_errors=True)
        main(SynthConfig(views=views, width=size[0], height=size[1], seed=seed, surface_points=100_000), out)
    return out


def fused(work: Path, sc: Path, name: str, coco: dict, conf: dict) -> dict:
    """Fuse `coco` on the GT workspace of scene `sc`; evaluate's report + the manifest."""
    from heritage3d import evaluate, fuse
    from heritage3d.core.io import read_json, write_json
    from heritage3d.testing.workspace import workspace_from_gt

    gt_ws = work / f"{sc.name}_gtws"
    if not (gt_ws / "dense").exists():
        workspace_from_gt(sc, gt_ws)
    ws = work / f"{sc.name}_{name}"
    shutil.rmtree(ws, ignore_errors=True)
    shutil.copytree(gt_ws / "dense", ws / "dense")
    ann = write_json(work / f"{sc.name}_{name}.json", coco)
    t = time.perf_counter()
    fuse.main({"meshes": False, **conf}, ws, annotations=ann)
    rep = evaluate.main(None, ws, sc)
    rep["seconds"] = time.perf_counter() - t
    rep["manifest"] = read_json(ws / "model" / "manifest.json")
    rep["ws"] = str(ws)
    return rep


def frame_errors(rep: dict, sc: Path) -> tuple[float, float]:
    from heritage3d.anatomy.frame import angle_deg
    from heritage3d.core.io import read_json

    yaw = np.radians(read_json(sc / "gt" / "scene.json")["scenes"][0]["statue"]["yaw_deg"])
    f = rep["manifest"]["frame"]
    front = np.array([-np.sin(yaw), np.cos(yaw), 0])
    return (angle_deg(np.array(f["up"]), np.array([0, 0, 1.0])),
            angle_deg(np.array(f["front"]), front) if f["front"] else float("nan"))


def outside_bbox(ws: Path, sc: Path) -> float:
    from heritage3d.core.io import read_ply

    p, g = read_ply(ws / "model" / "points.ply"), read_ply(sc / "gt" / "points.ply")
    x = np.stack([p["x"], p["y"], p["z"]], 1)
    gx = np.stack([g["x"], g["y"], g["z"]], 1)
    lo, hi = gx.min(0), gx.max(0)
    d = np.linalg.norm(np.maximum(lo - x, 0) + np.maximum(x - hi, 0), axis=1)
    return float(d.max() / (hi[2] - lo[2]))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/heritage3d_anatomy"))
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--views", type=int, default=24)
    ap.add_argument("--size", default="400x300")
    ap.add_argument("--part-only", action="store_true")
    ap.add_argument("--part-only-views", type=int, default=36)
    ap.add_argument("--part-only-size", default="800x600")
    ap.add_argument("--sides", choices=["3d", "2d"], default="3d",
                    help="2d: the per-seed runs with the sides as the 2D masks vote (the baseline)")
    ap.add_argument("--gt-masks", action="store_true", help="only the GT-mask fusions of the 36-view scene")
    ap.add_argument("--adapt-model", type=Path, default=None)
    ap.add_argument("--adapt-epochs", type=int, default=None, help="adapt's epochs (default: adapt's)")
    ap.add_argument("--adapt-seed", type=int, default=0)
    ap.add_argument("--adapt-min-score", type=float, default=None, help="adapt's min_score (default: adapt's)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    add_markdown_arg(ap)
    args = ap.parse_args(argv)
    from heritage3d.testing.masks import side_free, swap_sides
    from heritage3d.core.io import read_json
    from heritage3d.core.labels import load_schema

    schema = load_schema()
    size = tuple(int(v) for v in args.size.lower().split("x"))
    args.work.mkdir(parents=True, exist_ok=True)
    rows, out = [], {"config": vars(args) | {"work": str(args.work), "json": str(args.json)}}
    print(f"{'seed':>4} {'yaw':>7} {'up err':>7} {'front err':>9} {'free sides':>10} {'swap sides':>10} "
          f"{'mIoU gt':>8} {'mIoU swap':>9} {'ratio':>6} {'2D views':>8} {'s':>5}", flush=True)
    for seed in range(args.first_seed, args.first_seed + args.seeds) if args.seeds else []:
        t = time.perf_counter()
        sc = scene(args.work, seed, args.views, size)
        coco = read_json(sc / "gt" / "annotations.json")
        sides = {"sides": args.sides}
        gt = fused(args.work, sc, "gt", coco, sides)
        free = fused(args.work, sc, "free", side_free(coco, schema), {"views": False, **sides})
        swapped = fused(args.work, sc, "swapped", swap_sides(coco, schema, 0.5, seed)[0], {"views": False, **sides})
        up_err, front_err = frame_errors(gt, sc)
        yaw = read_json(sc / "gt" / "scene.json")["scenes"][0]["statue"]["yaw_deg"]
        r = {"seed": seed, "yaw_deg": yaw, "up_err_deg": up_err, "front_err_deg": front_err,
             "front_source": gt["manifest"]["frame"]["front_source"],
             "free_sides": [free["sides_3d"]["correct"], free["sides_3d"]["total"]],
             "swapped_sides": [swapped["sides_3d"]["correct"], swapped["sides_3d"]["total"]],
             "gt_sides": [gt["sides_3d"]["correct"], gt["sides_3d"]["total"]],
             "miou_gt": gt["labels_3d"]["miou_parts"], "miou_free": free["labels_3d"]["miou_parts"],
             "miou_swapped": swapped["labels_3d"]["miou_parts"],
             "views_2d_miou": gt["views_2d"]["miou_parts"], "views_2d_body": gt["views_2d"]["iou"]["body"],
             "low_confidence": gt["manifest"]["sides"].get("low_confidence"),
             "seconds": time.perf_counter() - t}
        r["ratio"] = r["miou_swapped"] / r["miou_gt"]
        rows.append(r)
        print(f"{seed:>4} {yaw:>7.1f} {up_err:>7.2f} {front_err:>9.2f} "
              f"{'%d/%d' % tuple(r['free_sides']):>10} {'%d/%d' % tuple(r['swapped_sides']):>10} "
              f"{r['miou_gt']:>8.3f} {r['miou_swapped']:>9.3f} {r['ratio']:>6.3f} {r['views_2d_miou']:>8.3f} "
              f"{r['seconds']:>5.0f}", flush=True)
    tot = lambda k: np.sum([r[k] for r in rows], 0)  # noqa: E731
    summary = {} if not rows else _summary(rows, tot)
    print("summary:", json.dumps(summary, indent=1), flush=True)
    out.update({"seeds": rows, "summary": summary})
    if args.part_only or args.gt_masks:
        part_only_run(args, schema, out, gt_only=not args.part_only)
    if args.adapt_model:
        out["adapt"] = adapt_run(args, schema)
    if args.json:
        args.json.write_text(json.dumps(out, indent=1, default=lambda o: str(o) if isinstance(o, Path) else float(o)))
    if args.markdown:
        write_markdown(args, out)
    return out


def write_markdown(args, out: dict) -> None:
    md = []
    if out["seeds"]:
        frac = lambda v: "%d/%d" % tuple(v)  # noqa: E731
        md += [f"Per seed: a synthetic statue ({args.views} views {args.size}, random yaw), fused on its GT "
               f"workspace with `--sides {args.sides}` from GT masks, side-free masks (every pair labelled as its "
               "left member) and masks with left/right swapped in half the views. Up / front: the statue "
               "frame's axis errors; sides: hand/leg instances put on their true side; mIoU: 3D part mIoU; "
               "2D views: part mIoU of the labels rendered back into the photos.",
               md_table(["seed", "yaw", "up error", "front error", "sides (free)", "sides (swapped)", "mIoU GT",
                         "mIoU swapped", "swapped / GT", "2D views", "time"],
                        [[r["seed"], f"{r['yaw_deg']:.1f}°", f"{r['up_err_deg']:.2f}°", f"{r['front_err_deg']:.2f}°",
                          frac(r["free_sides"]), frac(r["swapped_sides"]), r["miou_gt"], r["miou_swapped"],
                          r["ratio"], r["views_2d_miou"], f"{r['seconds']:.0f} s"] for r in out["seeds"]]),
               md_table(["summary", "value"], [[k, v] for k, v in out["summary"].items()])]
    gm = [(k[len("gt_masks_"):], v) for k, v in out.items() if k.startswith("gt_masks_")]
    if gm:
        md += [f"GT masks on the {args.part_only_views}-view {args.part_only_size} scene, seed 0:",
               md_table(["sides", "3D part mIoU", "F-score", "2D views part mIoU", "sides correct"],
                        [[k, v["miou_parts"], v["fscore"], v["views_2d_miou"] if v["views_2d_miou"] is not None
                          else float("nan"), "%d/%d" % tuple(v["sides"])] for k, v in gm])]
    if "part_only" in out:
        po = out["part_only"]
        md += ["Part-only masks (no `statue` class; fusion finds the statue itself):",
               md_table(["F-score", "accuracy", "completeness", "3D part mIoU", "farthest point outside the GT box / height"],
                        [[po["fscore"], po["accuracy"], po["completeness"], po["miou_parts"],
                          po["max_outside_bbox_over_height"]]])]
    if "adapt" in out:
        a = out["adapt"]
        md += [f"`adapt` ({args.adapt_epochs or 'default'} epochs, {a['adapt_seconds']:.0f} s) from `{a['start_model']}` on the "
               "demo scene's propagated labels:",
               md_table(["", "2D part mIoU of the masks", "3D part mIoU", "body 3D IoU"],
                        [[k, a[k]["masks_2d_miou"], a[k]["miou_3d"], a[k]["body_3d"]]
                         for k in ("before", "after", "after_kept_frame")])]
    write_section("anatomy", md or ["No runs selected."], title="Anatomical frame", path=args.markdown,
                  notes=args.markdown_note)


def _summary(rows, tot) -> dict:
    fs, ss = tot("free_sides"), tot("swapped_sides")
    return {"free_sides_correct": f"{fs[0]}/{fs[1]} ({100 * fs[0] / fs[1]:.1f} %)",
               "swapped_sides_correct": f"{ss[0]}/{ss[1]} ({100 * ss[0] / ss[1]:.1f} %)",
               "ratio_mean": float(np.mean([r["ratio"] for r in rows])),
               "ratio_min": float(np.min([r["ratio"] for r in rows])),
               "views_2d_miou_mean": float(np.mean([r["views_2d_miou"] for r in rows])),
               "views_2d_miou_min": float(np.min([r["views_2d_miou"] for r in rows])),
               "up_err_max": float(np.max([r["up_err_deg"] for r in rows])),
               "front_err_max": float(np.nanmax([r["front_err_deg"] for r in rows])),
               "miou_gt_mean": float(np.mean([r["miou_gt"] for r in rows])),
               "miou_free_mean": float(np.mean([r["miou_free"] for r in rows]))}


def part_only_run(args, schema, out: dict, gt_only: bool = False) -> None:
    from heritage3d.testing.masks import part_only
    from heritage3d.core.io import read_json

    psize = tuple(int(v) for v in args.part_only_size.lower().split("x"))
    sc = scene(args.work, 0, args.part_only_views, psize)
    coco = read_json(sc / "gt" / "annotations.json")
    for sides in ("3d", "2d"):
        g = fused(args.work, sc, f"gtmasks_{sides}", coco, {"views": sides == "3d", "sides": sides})
        out[f"gt_masks_{sides}"] = {"miou_parts": g["labels_3d"]["miou_parts"], "fscore": g["cloud"]["fscore"],
                                    "views_2d_miou": (g["views_2d"] or {}).get("miou_parts"),
                                    "sides": [g["sides_3d"]["correct"], g["sides_3d"]["total"]]}
        print(f"GT masks, sides {sides}:", json.dumps(out[f"gt_masks_{sides}"]), flush=True)
    if gt_only:
        return
    po = fused(args.work, sc, "partonly", part_only(coco, schema), {"views": False})
    res = {"fscore": po["cloud"]["fscore"], "accuracy": po["cloud"]["accuracy"],
           "completeness": po["cloud"]["completeness"], "miou_parts": po["labels_3d"]["miou_parts"],
           "max_outside_bbox_over_height": outside_bbox(Path(po["ws"]), sc),
           "statue": po["manifest"]["statue"], "seconds": po["seconds"]}
    print("part-only:", json.dumps(res, indent=1), flush=True)
    out["part_only"] = res


def adapt_run(args, schema) -> dict:
    """Segment -> fuse -> adapt -> segment -> fuse on the demo scene; 2D/3D mIoU before/after."""
    from heritage3d import evaluate, fuse
    from heritage3d.anatomy.adapt import main as adapt
    from heritage3d.segment.predict import main as predict
    from heritage3d.testing.workspace import workspace_from_gt

    psize = tuple(int(v) for v in args.part_only_size.lower().split("x"))
    sc = scene(args.work, 0, args.part_only_views, psize)
    gt_ws = args.work / f"{sc.name}_gtws"
    if not (gt_ws / "dense").exists():
        workspace_from_gt(sc, gt_ws)
    res = {"start_model": str(args.adapt_model)}

    def measure(model: Path, tag: str, frame: Path | None = None, seg: Path | None = None) -> dict:
        """Segment with `model` (or reuse the segments `seg` it made), fuse, evaluate."""
        t = time.perf_counter()
        if seg is None:
            seg = args.work / f"{sc.name}_seg_{tag}"
            predict({"threads": args.threads, "overwrite": True}, model, sc / "images", seg)
        ws = args.work / f"{sc.name}_adapt_{tag}"
        shutil.rmtree(ws, ignore_errors=True)
        shutil.copytree(gt_ws / "dense", ws / "dense")
        fuse.main({"meshes": False, "frame": str(frame) if frame else None}, ws, segments=seg)
        rep = evaluate.main(None, ws, sc)
        r = {"masks_2d_miou": rep["masks_2d"]["miou_parts"], "masks_2d_iou": rep["masks_2d"]["iou"],
             "miou_3d": rep["labels_3d"]["miou_parts"], "body_3d": rep["labels_3d"]["body_iou"],
             "views_2d_miou": (rep["views_2d"] or {}).get("miou_parts"),
             "sides": [rep["sides_3d"]["correct"], rep["sides_3d"]["total"]],
             "seconds": time.perf_counter() - t, "ws": str(ws), "segments": str(seg)}
        print(f"adapt {tag}:", json.dumps(r, default=float), flush=True)
        return r

    res["before"] = measure(args.adapt_model, "before")
    t = time.perf_counter()
    extra = {k: v for k, v in (("min_score", args.adapt_min_score), ("epochs", args.adapt_epochs)) if v is not None}
    model = adapt({"threads": args.threads, "seed": args.adapt_seed, "overwrite": True, **extra},
                  Path(res["before"]["ws"]), args.adapt_model, args.work / "adapt_run")
    res["adapt_seconds"] = time.perf_counter() - t
    res["after"] = measure(model, "after")
    # the same masks fused with the statue frame of the fusion adapt learnt from
    res["after_kept_frame"] = measure(model, "after_kept_frame", model.parent / "frame.json",
                                      Path(res["after"]["segments"]))
    res["gain_2d_points"] = 100 * (res["after"]["masks_2d_miou"] - res["before"]["masks_2d_miou"])
    print("adapt gain (2D part mIoU points): %.1f" % res["gain_2d_points"], flush=True)
    return res


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
