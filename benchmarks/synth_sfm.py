"""Are synthetic scenes realistic enough for real SfM?

Renders a scene with ``heritage3d synth`` and runs pycolmap's default pipeline
(extract_features, match_exhaustive, incremental_mapping) on it; prints the
share of registered views and the median relative rotation error against the
exact cameras. Usage: python benchmarks/synth_sfm.py [--views 36] [--size 800x600] [--seed 0]
[--markdown [FILE]] (``--markdown``: also write its section of docs/benchmarks.md)
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from _markdown import add_markdown_arg, md_table, write_section
from heritage3d.core.colmap_io import read_views
from heritage3d.core.geometry import relative_rotation_errors
from heritage3d.synth import SynthConfig, main as synth
from reconstruct import pycolmap_default  # benchmarks/reconstruct.py


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=36)
    ap.add_argument("--size", default="800x600")
    ap.add_argument("--seed", type=int, default=0)
    add_markdown_arg(ap)
    args = ap.parse_args()
    w, h = map(int, args.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        synth(SynthConfig(views=args.views, width=w, height=h, seed=args.seed), tmp / "scene")
        t_synth = time.perf_counter() - t0
        gt = {n: v.R for n, v in read_views(tmp / "scene" / "gt" / "sparse").items()}
        rec, t_sfm = pycolmap_default(tmp / "scene" / "images", tmp)
        est = {img.name: img.cam_from_world().rotation.matrix() for img in rec.images.values()
               if img.has_pose} if rec else {}
        err = relative_rotation_errors(est, gt)
    med = float(np.median(err)) if len(err) else float("nan")
    reproj = rec.compute_mean_reprojection_error() if rec else float("nan")
    points = rec.num_points3D() if rec else 0
    print(f"synthetic scene: {args.views} views {w}x{h} seed {args.seed} (render {t_synth:.1f} s)")
    print(f"pycolmap defaults: registered {len(est)}/{args.views} ({100 * len(est) / args.views:.1f} %), "
          f"median relative rotation error {med:.4f} deg, mean reprojection error {reproj:.3f} px, "
          f"points {points}, SfM {t_sfm:.1f} s")
    if args.markdown:
        write_section("synth_sfm", [
            f"`heritage3d synth` scene, {args.views} views {w}×{h}, seed {args.seed}, rendered in "
            f"{t_synth:.0f} s; pycolmap's default pipeline (extract_features, match_exhaustive, "
            "incremental_mapping) against the exact cameras:",
            md_table(["registered", "median relative rotation error", "mean reprojection error", "3D points",
                      "SfM time"],
                     [[f"{len(est)}/{args.views}", f"{med:.3f}°", f"{reproj:.2f} px", points, f"{t_sfm:.0f} s"]]),
        ], title="Synthetic scenes under real SfM", path=args.markdown,
                  notes=args.markdown_note)


if __name__ == "__main__":
    main()
