"""Speed and hit rate of the pose prior on a folder of real photos.

    python benchmarks/prior.py ../shared/data/photogrammetrycourse_saharov32 --markdown docs/benchmarks.md

Prints per photo the wall and CPU seconds, the megapixels and what was found, then the
medians per photo and per megapixel (one warm-up photo first: the networks load once).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from _markdown import add_markdown_arg, md_table, write_section

from heritage3d.core.labels import load_schema
from heritage3d.prior import PriorConfig, label_photo
from heritage3d.segment.data import list_images, read_image


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("images", type=Path)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--limit", type=int, default=0, help="At most this many photos (0: all).")
    add_markdown_arg(ap)
    args = ap.parse_args()
    conf, schema = PriorConfig(threads=args.threads), load_schema(None)
    names = list_images(args.images)[: args.limit or None]
    label_photo(read_image(args.images / names[0]), conf, schema)  # warm-up
    rows, secs, per_mp, cpus, found = [], [], [], [], 0
    for name in names:
        rgb = read_image(args.images / name)
        t, c = time.perf_counter(), time.process_time()
        _, _, rec, _ = label_photo(rgb, conf, schema)
        dt, cpu = time.perf_counter() - t, time.process_time() - c
        mp = rgb.shape[0] * rgb.shape[1] / 1e6
        secs.append(dt)
        per_mp.append(dt / mp)
        cpus.append(cpu / mp)
        found += rec["found"] is not None
        rows.append([name, f"{mp:.2f}", f"{dt:.2f}", f"{cpu:.2f}", rec["found"] or "-", rec.get("face") or "-"])
    summary = (f"{args.images.name}: a figure or face in {found}/{len(names)} photos; median "
               f"{np.median(secs):.2f} s per photo, {np.median(per_mp):.2f} s per megapixel wall, "
               f"{np.median(cpus):.2f} CPU s per megapixel ({args.threads} threads)")
    print(md_table(["photo", "MP", "s", "CPU s", "found", "face"], rows))
    print(summary)
    if args.markdown:
        write_section("prior", [summary], title=f"Pose prior speed: {args.images.name}",
                      path=args.markdown, notes=args.markdown_note)


if __name__ == "__main__":
    main()
