"""Segmentation benchmark: leave one scanned statue out, train on synthetic photos of the
others (procedural + scanned statues, domain randomisation on), evaluate on renders of
the held-out statue; ImageNet-pretrained EfficientNet-Lite vs ResNet-18 from scratch at
equal CPU time; inference speed at 800 px; optionally real photos (statue IoU against
masks, face instances per photo, contact sheet).

    .venv/bin/python benchmarks/segment.py --holdout Maria \
        --meshes training/meshes ../shared/data/mesh_stanford_lucy_decimated ../shared/data/mesh_nefertiti_igea \
        --real ../shared/data/alicevision_buddha_subset/buddha

Photo sets are rendered once into --work (not counted in the training time). Every
figure printed is measured in this run; the load average is printed too, because other
processes on the same two cores slow training down. ``--markdown [FILE]`` also writes the
tables into this benchmark's section of docs/benchmarks.md.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import time
from pathlib import Path

import yaml
from _markdown import add_markdown_arg, md_table, write_section

from heritage3d.synth.randomise import FACTORS

ROOT = Path(__file__).resolve().parents[1]


def merge_sides(data: dict, schema) -> dict:
    """COCO data or results with each mirror pair under one category (the pair's lower id,
    named without its side): AP "with sides merged" scores a left hand found as a right one."""
    mm = schema.mirror_map()
    to = {cid: min(cid, mm.get(cid, cid)) for cid in mm}
    if isinstance(data, list):
        return [{**r, "category_id": to.get(r["category_id"], r["category_id"])} for r in data]
    cats = {}
    for c in data["categories"]:
        paired = mm.get(c["id"], c["id"]) != c["id"]
        name = c["name"].removeprefix("left_").removeprefix("right_") if paired else c["name"]
        cats.setdefault(to.get(c["id"], c["id"]), {**c, "id": to.get(c["id"], c["id"]), "name": name})
    return {**data, "categories": list(cats.values()),
            "annotations": [{**a, "category_id": to.get(a["category_id"], a["category_id"])} for a in data["annotations"]]}


def held_out_metrics(model: Path, data: Path) -> dict:
    """AP on the held-out renders as ``segment`` runs the model (its zoomed statue and head
    passes where it was trained for them), and under "single_pass" with one forward pass at
    the working size (the figures in docs/segment.md before 2026-12-19)."""
    from heritage3d.core.io import read_json
    from heritage3d.segment.data import CocoSegmentation
    from heritage3d.segment.evaluate import coco_metrics, detections
    from heritage3d.segment.model import load_model, resolve_device, zoom_labels

    gt = read_json(data / "gt" / "annotations.json")
    net, schema, arch = load_model(model)
    ds = CocoSegmentation(data / "images", gt, schema, source=str(data))
    ids = [im["id"] for im in gt["images"]]

    def metrics(zoom) -> dict:
        results = detections(net, arch, ds, resolve_device("cpu"), 4, progress=False, zoom=zoom)
        return {"sides": coco_metrics(gt, results, ids),
                "merged": coco_metrics(merge_sides(gt, schema), merge_sides(results, schema), ids)}

    return {**metrics(zoom_labels(net.train_args, schema, None)), "single_pass": metrics((None, None))}


def train_timed(conf: dict, photos: Path, run: Path) -> tuple[Path, float]:
    from heritage3d.segment import train
    t = time.perf_counter()
    model = train.main({**conf, "progress": False, "overwrite": True}, photos / "images", photos / "train.json",
                       run, photos / "val.json")
    return model, time.perf_counter() - t


def inference_speed(model: Path, images: list[Path], threads) -> float:
    """Images per second of ``segment``'s inference as it runs by default (model forward,
    with the zoomed second pass for models trained with statue crops, + full-size masks)
    on photos resized to 800 px on their longer side."""
    import cv2
    import numpy as np
    import torch

    from heritage3d.segment.model import load_model, zoom_labels
    from heritage3d.segment.predict import full_mask, infer

    net, schema, arch = load_model(model)
    zoom = zoom_labels(net.train_args, schema, None)
    rgbs = []
    for p in images:
        im = cv2.imread(str(p))[..., ::-1]
        s = 800 / max(im.shape[:2])
        rgbs.append(np.ascontiguousarray(cv2.resize(im, (round(im.shape[1] * s), round(im.shape[0] * s)))))
    if threads:
        torch.set_num_threads(int(threads))
    infer(net, rgbs[:1], "cpu", arch, *zoom)  # warm-up
    t = time.perf_counter()
    for im in rgbs:
        det = infer(net, [im], "cpu", arch, *zoom)[0]
        for m in det["masks"]:
            full_mask(m, det["size"])
    return len(rgbs) / (time.perf_counter() - t)


def real_photos(model: Path, folder: Path, out: Path, masks: Path | None) -> dict:
    """Segment a folder of real photos with a contact sheet; face instances per photo."""
    from heritage3d.core.io import read_json
    from heritage3d.core.labels import load_schema
    from heritage3d.segment import evaluate, predict

    seg = predict.main({"device": "cpu", "sheet": True, "overwrite": True}, model, folder, out)
    face = load_schema()["face"].id
    inst = read_json(seg / "instances.json")
    names = [r["file_name"] for r in read_json(seg / "images.json")]
    per = {n: sorted(round(r["score"], 2) for r in inst if r["file_name"] == n and r["category_id"] == face)
           for n in names}
    res = {"contact_sheet": str(seg / "contact_sheet.png"), "faces": per,
           "instances": {n: sum(r["file_name"] == n for r in inst) for n in names}}
    if masks:
        res["statue_IoU"] = evaluate.statue_iou({"device": "cpu"}, model, folder, masks)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "heritage3d/segment/recipes/cpu_demo.yaml"),
                    help="the pretrained recipe")
    ap.add_argument("--meshes", nargs="+", default=[str(ROOT / "training/meshes")])
    ap.add_argument("--holdout", required=True, help="mesh name (file stem) left out of training")
    ap.add_argument("--work", default="/tmp/h3d_segbench")
    ap.add_argument("--statues", type=int, default=40)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--bust-fraction", type=float, default=0.25,
                    help="share of training views framed on the head (the default segmenter's photos: 0.25)")
    ap.add_argument("--backgrounds", nargs="*", default=[], help="folders of non-statue photos for backdrops")
    ap.add_argument("--no-dr", nargs="+", default=[], metavar="FACTOR", choices=FACTORS,
                    help=f"randomisation factors to switch off in the rendered training set (ablation): "
                         f"{', '.join(FACTORS)}")
    ap.add_argument("--holdout-views", type=int, default=24)
    ap.add_argument("--epochs", type=int, default=None, help="override the recipe's epochs")
    ap.add_argument("--no-scratch", action="store_true", help="skip the from-scratch comparison")
    ap.add_argument("--pretrained-run", type=Path, default=None,
                    help="an existing run folder of the recipe (e.g. the default segmenter's, trained without "
                         "--holdout) instead of training it; its time comes from its metrics.csv")
    ap.add_argument("--train-photos", type=Path, default=None,
                    help="a rendered photo set (synth --mode photos) to train on instead of rendering one; "
                         "with --pretrained-run, the set that run was trained on (for the from-scratch run)")
    ap.add_argument("--real", type=Path, default=None, help="a folder of real photos (face count, contact sheet)")
    ap.add_argument("--real-masks", type=Path, default=None, help="binary statue masks of --real")
    ap.add_argument("--compare", action="append", default=[], metavar="NAME=MODEL",
                    help="also evaluate this model (e.g. one trained without scans or randomisation)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    add_markdown_arg(ap)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)

    from heritage3d.synth import SynthConfig, main as synth

    work = Path(args.work)
    w, h = (int(x) for x in args.size.lower().split("x"))
    sets = {
        "train": SynthConfig(mode="photos", statues=args.statues, views=args.views, width=w, height=h,
                             seed=args.seed + 1000, meshes=tuple(args.meshes), exclude_meshes=(args.holdout,),
                             bust_fraction=args.bust_fraction,
                             # photo backdrops are part of the backgrounds factor
                             backgrounds=() if "backgrounds" in args.no_dr else tuple(args.backgrounds),
                             **{f"dr_{f}": False for f in args.no_dr}),
        # every photo of the held-out statue: scanned_fraction 1, one "statue" per view
        "holdout": SynthConfig(mode="photos", statues=args.holdout_views, views=1, width=800, height=600,
                               seed=args.seed + 5000, meshes=tuple(args.meshes), only_meshes=(args.holdout,),
                               scanned_fraction=1.0, val_fraction=0.0),
    }
    if args.pretrained_run or args.train_photos:
        sets.pop("train")
    for name, conf in sets.items():
        if not (work / name / "gt" / "annotations.json").is_file():
            t = time.perf_counter()
            synth(conf, work / name, overwrite=True)
            print(f"rendered {name}: {time.perf_counter() - t:.0f} s")
    recipe = yaml.safe_load(Path(args.config).read_text())
    if args.epochs:
        recipe["epochs"] = args.epochs
    threads = recipe.get("threads")
    load0 = os.getloadavg()[0]
    runs = {}
    photos = args.train_photos or work / "train"
    if args.pretrained_run:
        from heritage3d.segment.train import read_metrics
        model, secs = args.pretrained_run / "model.pth", sum(r["seconds"] for r in read_metrics(
            args.pretrained_run / "metrics.csv"))
    else:
        model, secs = train_timed(recipe, photos, work / "run_pretrained")
    runs["pretrained " + recipe["backbone"]] = (model, secs)
    if not args.no_scratch:
        # ResNet-18 from scratch, its epochs set so that it trains as long as the pretrained run
        scratch = {**recipe, "backbone": "resnet18", "weights": "none", "norm": "gn", "head_norm": None,
                   "trainable_layers": 5, "epochs": 1}
        _, one = train_timed(scratch, photos, work / "run_scratch_probe")
        scratch["epochs"] = max(1, round(secs / one))
        model_s, secs_s = train_timed(scratch, photos, work / "run_scratch")
        runs[f"resnet18 from scratch ({scratch['epochs']} epochs)"] = (model_s, secs_s)
    for item in args.compare:
        name, path = item.split("=", 1)
        runs[name] = (Path(path), float("nan"))
    load1 = os.getloadavg()[0]

    report = {"holdout": args.holdout, "recipe": args.config, "no_dr": args.no_dr, "load": [load0, load1], "runs": {}}
    print(f"\nleave-one-statue-out: trained without {args.holdout}, evaluated on {args.holdout_views} renders "
          f"of it (800x600); load average {load0:.1f} -> {load1:.1f} on {os.cpu_count()} cores")
    print(f"{'model':38s}{'train min':>10s}{'segm AP50':>10s}{'merged':>8s}{'statue':>8s}{'bbox AP50':>10s}"
          f"{'merged':>8s}")
    for name, (model, secs) in runs.items():
        m = held_out_metrics(model, work / "holdout")
        report["runs"][name] = {"seconds": secs, **m}
        for label, mm in ((name, m), ("  (one pass, no zoom)", m["single_pass"])):
            print(f"{label:38s}{secs / 60:10.1f}{mm['sides']['segm_AP50']:10.3f}{mm['merged']['segm_AP50']:8.3f}"
                  f"{mm['sides']['segm_AP50_statue']:8.3f}{mm['sides']['bbox_AP50']:10.3f}"
                  f"{mm['merged']['bbox_AP50']:8.3f}")
    best = next(iter(runs))
    m = report["runs"][best]
    print(f"\nper class, {best} (segm AP50 / bbox AP50; NaN: class not in the held-out renders)")
    for kind in ("sides", "merged"):
        names = sorted({k.split("AP50_", 1)[1] for k in m[kind] if k.startswith("segm_AP50_")})
        print(f"  {kind:7s} " + "  ".join(f"{n} {m[kind]['segm_AP50_' + n]:.2f}/{m[kind]['bbox_AP50_' + n]:.2f}"
                                         for n in names))
    ips = inference_speed(runs[best][0], sorted((work / "holdout" / "images").iterdir())[:10], threads)
    report["inference_images_per_s"] = ips
    print(f"\ninference at 800 px long side: {ips:.2f} images/s ({threads} threads)")
    if args.real:
        for k, (name, (model, _)) in enumerate(runs.items()):
            r = real_photos(model, args.real, work / f"real_segments_{k}", args.real_masks)
            report["runs"][name]["real"] = r
            print(f"\nreal photos {args.real}, {name}: contact sheet {r['contact_sheet']}")
            for n, faces in r["faces"].items():
                iou = r["statue_IoU"]["per_image"].get(n) if "statue_IoU" in r else None
                print(f"  {n:30s} instances {r['instances'][n]:3d}  face scores {faces}"
                      + (f"  statue IoU {iou:.3f}" if iou is not None else ""))
            if "statue_IoU" in r:
                print(f"  mean statue IoU {r['statue_IoU']['statue_IoU']:.3f}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1, default=str))
    if args.markdown:
        write_markdown(args, report, best, threads)


def write_markdown(args, report: dict, best: str, threads) -> None:
    runs = report["runs"]
    photos = (f"the photo set `{args.train_photos}`" if args.train_photos else
              f"{args.statues} statues × {args.views} views {args.size}"
              + (f", randomisation off: {', '.join(args.no_dr)}" if args.no_dr else ""))
    md = [f"Leave one statue out: trained on synthetic photos without `{args.holdout}` (recipe "
          f"`{Path(args.config).name}`, {photos}), evaluated on "
          f"{args.holdout_views} renders of it at 800×600; \"merged\": each left/right pair counted as one class.",
          md_table(["model", "training", "segm AP50", "segm AP50 merged", "statue segm AP50", "bbox AP50",
                    "bbox AP50 merged"],
                   [[n, f"{r['seconds'] / 60:.1f} min" if r["seconds"] == r["seconds"] else "–",
                     r["sides"]["segm_AP50"], r["merged"]["segm_AP50"], r["sides"]["segm_AP50_statue"],
                     r["sides"]["bbox_AP50"], r["merged"]["bbox_AP50"]] for n, r in runs.items()])]
    m = runs[best]
    names = sorted({k.split("AP50_", 1)[1] for k in m["sides"] if k.startswith("segm_AP50_")})
    md += [f"Per class, {best} (segm AP50 / bbox AP50; – : class not in the held-out renders):",
           md_table(["class", "segm AP50", "bbox AP50"],
                    [[n, m["sides"]["segm_AP50_" + n], m["sides"]["bbox_AP50_" + n]] for n in names]),
           f"Inference at 800 px long side: {report['inference_images_per_s']:.2f} images/s ({threads} threads)."]
    for name, r in runs.items():
        if "real" in r and "statue_IoU" in r["real"]:
            md.append(f"Real photos `{args.real.name}`, {name}: mean statue IoU {r['real']['statue_IoU']['statue_IoU']:.3f}.")
    write_section("segment", md, title="Segmenter", path=args.markdown,
                  notes=args.markdown_note)


if __name__ == "__main__":
    main()
