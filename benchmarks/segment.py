"""Segmentation benchmark: train Mask R-CNN from scratch on synthetic photos within a CPU
budget, then report COCO bbox/segm mAP (and per-class AP) on the synthetic validation
statues and inference speed.

    .venv/bin/python benchmarks/segment.py                      # defaults below
    .venv/bin/python benchmarks/segment.py --config training/configs/cpu_bench.yaml \
        --statues 50 --views 4 --size 320x240 --data /tmp/h3d_bench --run /tmp/h3d_bench_run

The photo set is rendered once into --data (not counted in the budget). Everything
printed is measured in this run; the machine load (``os.getloadavg``) is printed too,
because other processes on the same cores slow training down.
"""
from __future__ import annotations

import argparse
import logging
import os
import time
from pathlib import Path

import yaml


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(Path(__file__).parents[1] / "training/configs/cpu_bench.yaml"))
    ap.add_argument("--data", default="/tmp/h3d_bench_photos")
    ap.add_argument("--run", default="/tmp/h3d_bench_run")
    ap.add_argument("--statues", type=int, default=50)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=None, help="override the config's torch threads")
    ap.add_argument("--epochs", type=int, default=None, help="override the config's epochs")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s",
                        datefmt="%H:%M:%S")

    from heritage3d.io import read_json
    from heritage3d.segment import evaluate, predict, train
    from heritage3d.synth import SynthConfig, main as synth

    data, run = Path(args.data), Path(args.run)
    if not (data / "train.json").is_file():
        w, h = (int(x) for x in args.size.lower().split("x"))
        t = time.perf_counter()
        synth(SynthConfig(mode="photos", statues=args.statues, views=args.views, width=w, height=h,
                          seed=args.seed), data, overwrite=True)
        print(f"rendered {args.statues} statues x {args.views} views at {args.size} in "
              f"{time.perf_counter() - t:.0f} s")
    conf = yaml.safe_load(Path(args.config).read_text())
    if args.threads:
        conf["threads"] = args.threads
    if args.epochs:
        conf["epochs"] = args.epochs
    conf.update(progress=False, overwrite=True)
    load0 = os.getloadavg()
    t = time.perf_counter()
    model = train.main(conf, data / "images", data / "train.json", run, data / "val.json")
    train_s = time.perf_counter() - t
    load1 = os.getloadavg()
    threads = conf.get("threads")
    metrics = evaluate.main({"device": "cpu", "threads": threads}, model, data / "images", data / "val.json")
    val_names = [im["file_name"] for im in read_json(data / "val.json")["images"]]
    t = time.perf_counter()
    predict.main({"device": "cpu", "threads": threads, "overwrite": True}, model, data / "images",
                 run.with_name(run.name + "_segments"), image_names=val_names)
    infer_s = time.perf_counter() - t

    from heritage3d.labels import load_schema
    print()
    print(f"config            {args.config} ({conf['backbone']}-FPN, image_size {conf['image_size']}, "
          f"{conf['epochs']} epochs, batch {conf['batch_size']}, {conf['optimizer']} lr {conf['lr']}, "
          f"threads {threads})")
    print(f"data              {data}: {metrics['images']} validation images")
    print(f"training time     {train_s / 60:.1f} min (load average {load0[0]:.1f} at start, "
          f"{load1[0]:.1f} at end, {os.cpu_count()} cores)")
    print(f"inference         {len(val_names) / infer_s:.2f} images/s (segment: probabilities, RLE, previews)")
    print()
    print(evaluate.format_table(metrics, load_schema(conf.get("labels"))))


if __name__ == "__main__":
    main()
