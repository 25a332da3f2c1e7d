"""Are synthetic scenes realistic enough for real SfM?

Renders a scene with ``heritage3d synth`` and runs pycolmap's default pipeline
(extract_features, match_exhaustive, incremental_mapping) on it; prints the
share of registered views and the median relative rotation error against the
exact cameras. Usage: python benchmarks/synth_sfm.py [--views 36] [--size 800x600] [--seed 0]
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pycolmap

from heritage3d.colmap_io import read_views
from heritage3d.geometry import relative_rotation_errors
from heritage3d.synth import SynthConfig, main as synth


def pycolmap_default(images: Path, work: Path) -> pycolmap.Reconstruction | None:
    db = work / "database.db"
    pycolmap.extract_features(db, images)
    pycolmap.match_exhaustive(db)
    models = pycolmap.incremental_mapping(db, images, work / "sparse")
    return max(models.values(), key=lambda r: r.num_reg_images()) if models else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=36)
    ap.add_argument("--size", default="800x600")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    w, h = map(int, args.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        synth(SynthConfig(views=args.views, width=w, height=h, seed=args.seed), tmp / "scene")
        t_synth = time.perf_counter() - t0
        gt = {n: v.R for n, v in read_views(tmp / "scene" / "gt" / "sparse").items()}
        t0 = time.perf_counter()
        rec = pycolmap_default(tmp / "scene" / "images", tmp)
        t_sfm = time.perf_counter() - t0
        est = {img.name: img.cam_from_world().rotation.matrix() for img in rec.images.values()
               if img.has_pose} if rec else {}
        err = relative_rotation_errors(est, gt)
    print(f"synthetic scene: {args.views} views {w}x{h} seed {args.seed} (render {t_synth:.1f} s)")
    print(f"pycolmap defaults: registered {len(est)}/{args.views} ({100 * len(est) / args.views:.1f} %), "
          f"median relative rotation error {np.median(err) if len(err) else float('nan'):.4f} deg, "
          f"mean reprojection error {rec.compute_mean_reprojection_error() if rec else float('nan'):.3f} px, "
          f"points {rec.num_points3D() if rec else 0}, SfM {t_sfm:.1f} s")


if __name__ == "__main__":
    main()
