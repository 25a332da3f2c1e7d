"""Frame selection and background masking on a synthetic hand-held statue video.

Renders ``heritage3d synth --mode video`` (default 300 frames at 480x360, 20 % of
the frames motion-blurred; or reuses ``--data``), then

1. selects ``--count`` frames with ``nth``, ``best-of-n`` and ``diverse`` from
   ``video.mp4`` (statue masks from the GT label maps, a stand-in for the segmenter's
   output; ``--no-masks`` scores whole frames) and prints the share of blurred,
   out-of-frame and slow-passage frames selected;
2. runs pycolmap's default SfM (SIFT, exhaustive matching, incremental mapping) on
   each selection and sequential matching (overlap 10) on all frames, and prints the
   registered views, median relative rotation error against the exact cameras and
   the image pairs matched (verified pairs in ``two_view_geometries``; attempted
   pairs in ``matches``);
3. with ``--masking``: reconstructs the ``diverse`` selection with the reconstruct
   stage twice (without masks; with keypoint masks from ``heritage3d.capture.masks``)
   and fuses it with the GT part annotations (without; with the ``statue`` mask),
   and prints the share of fused points farther than ``--off`` metres from the GT
   statue surface (semantic noise) and the evaluate stage's F-score.

Usage: python benchmarks/capture.py [--frames 300] [--size 480x360] [--count 60]
       [--seed 0] [--data DIR] [--work DIR] [--embedding isomap] [--masking] [--no-all]
       [--markdown [FILE]]   (also write its section of docs/benchmarks.md)
"""
from __future__ import annotations

import argparse
import shutil
import sqlite3
import tempfile
import time
from pathlib import Path

import numpy as np

from _markdown import add_markdown_arg, md_table, write_section
from heritage3d.capture import FrameSource, MaskSource, choose, score_frames
from heritage3d.core.colmap_io import read_views
from heritage3d.core.geometry import relative_rotation_errors
from heritage3d.core.io import read_json
from heritage3d.core.workspace import Workspace
from heritage3d.synth import SynthConfig, main as synth


def pair_counts(db: Path) -> tuple[int, int]:
    """(verified pairs with inliers, attempted pairs) of a COLMAP database."""
    with sqlite3.connect(db) as con:
        verified = con.execute("SELECT COUNT(*) FROM two_view_geometries WHERE rows > 0").fetchone()[0]
        attempted = con.execute("SELECT COUNT(*) FROM matches").fetchone()[0]
    return int(verified), int(attempted)


def pycolmap_sfm(images: Path, work: Path, matcher: str = "exhaustive") -> dict:
    import pycolmap

    work.mkdir(parents=True, exist_ok=True)
    db = work / "database.db"
    t0 = time.perf_counter()
    pycolmap.extract_features(db, images, camera_mode=pycolmap.CameraMode.SINGLE)
    if matcher == "sequential":
        po = pycolmap.SequentialPairingOptions()
        po.overlap = 10
        pycolmap.match_sequential(db, pairing_options=po)
    else:
        pycolmap.match_exhaustive(db)
    models = pycolmap.incremental_mapping(db, images, work / "sparse")
    rec = max(models.values(), key=lambda r: r.num_reg_images()) if models else None
    est = {img.name: img.cam_from_world().rotation.matrix() for img in rec.images.values()
           if img.has_pose} if rec else {}
    verified, attempted = pair_counts(db)
    return {"est": est, "verified": verified, "attempted": attempted, "seconds": time.perf_counter() - t0}


def view_dirs(frames: list[dict]) -> np.ndarray:
    """(n, 3) unit viewing directions (statue to camera) from the GT azimuth/elevation."""
    az, el = (np.radians([f[k] for f in frames]) for k in ("azimuth_deg", "elevation_deg"))
    return np.stack([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)], 1)


def selection_table(scores, truth, count: int, strategies, embedding: str, cell_ratio: float,
                    rows: list | None = None) -> dict[str, list[str]]:
    out = {}
    every = view_dirs(truth)
    for strategy in strategies:
        chosen, info = choose(scores, {"count": count, "strategy": strategy, "embedding": embedding,
                                       "cell_sharpness_ratio": cell_ratio})
        sel = [truth[scores[k].index] for k in chosen]
        n = len(sel)
        blurred = sum(f["blurred"] for f in sel)
        # coverage: angle from each frame's viewpoint to the nearest selected viewpoint
        gap = np.degrees(np.arccos(np.clip(every @ view_dirs(sel).T, -1, 1))).min(1)
        print(f"  {strategy:10s} selected {n:3d}: blurred {blurred:2d} ({100 * blurred / n:4.1f} %), "
              f"out of frame {sum(f['out_of_frame'] for f in sel)}, slow-passage {sum(f['redundant'] for f in sel)}, "
              f"rejected as out of frame {info['rejected_out_of_frame']}, "
              f"viewpoint gap mean {gap.mean():.2f} max {gap.max():.2f} deg")
        if rows is not None:
            rows.append([strategy, n, f"{blurred} ({100 * blurred / n:.1f} %)", sum(f["out_of_frame"] for f in sel),
                         sum(f["redundant"] for f in sel), f"{gap.mean():.2f}° / {gap.max():.2f}°"])
        out[strategy] = [f["name"] for f in sel]
    return out


def copy_images(src: Path, names: list[str], dst: Path) -> Path:
    dst.mkdir(parents=True, exist_ok=True)
    for n in names:
        shutil.copy2(src / n, dst / n)
    return dst


def masking(data: Path, names: list[str], work: Path, off: float, dilate: list[int]) -> list[list]:
    """Reconstruct + fuse the selection without and with background masking; table rows."""
    from scipy.spatial import cKDTree

    from heritage3d import evaluate, fuse, reconstruct
    from heritage3d.capture.masks import statue_masks
    from heritage3d.evaluate import camera_errors
    from heritage3d.core.io import read_ply, write_json

    images = copy_images(data / "images", names, work / "images")
    coco = read_json(data / "gt" / "annotations.json")
    keep = {im["id"] for im in coco["images"] if im["file_name"] in set(names)}
    statue_cat = next(c["id"] for c in coco["categories"] if c["name"] == "statue")
    rows = []
    for margin in [None, *dilate]:
        masked = margin is not None
        tag = f"masked, margin {margin} px" if masked else "unmasked"
        ws = work / (f"ws_masked{margin}" if masked else "ws_unmasked")
        anns = [a for a in coco["annotations"] if a["image_id"] in keep and (masked or a["category_id"] != statue_cat)]
        ann_file = write_json(work / f"annotations_{'masked' if masked else 'unmasked'}.json",
                              {**coco, "images": [im for im in coco["images"] if im["id"] in keep],
                               "annotations": anns})
        # the frames are exact pinhole images: a distortion model fitted to keypoints on
        # the statue alone would change the undistorted size, which the GT masks must match
        mask_dir = str(statue_masks(data / "gt" / "labels", work / f"keypoint_masks{margin}",
                                    dilate_px=margin, images=images, overwrite=True)) if masked else None
        conf = {"camera_model": "SIMPLE_PINHOLE", "mask_dir": mask_dir}
        t0 = time.perf_counter()
        reconstruct.main(conf, images, ws, overwrite=True)
        t_rec = time.perf_counter() - t0
        fuse.main(None, ws, annotations=ann_file, overwrite=True)
        rep = evaluate.main(None, ws, data)
        # semantic noise: fused points far from the statue surface, in the GT frame
        _, (s, R, t) = camera_errors(read_views(Workspace(ws).sfm), read_views(data / "gt" / "sparse"))
        pts = read_ply(Workspace(ws).model / "points.ply")
        p = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64) @ (s * R).T + t
        g = read_ply(data / "gt" / "points.ply")
        gxyz = np.stack([g["x"], g["y"], g["z"]], 1).astype(np.float64)
        d, _ = cKDTree(gxyz).query(p, k=1)
        noise = float((d > off).mean()) if len(d) else float("nan")
        # the statue's own F-score: accuracy over the fused points in the statue's box
        # (grown by 2 tau), so that background noise does not count against it
        cloud = rep["cloud"]
        tau = cloud["threshold"]
        box = np.all((p >= gxyz.min(0) - 2 * tau) & (p <= gxyz.max(0) + 2 * tau), axis=1)
        acc = float((d[box] < tau).mean()) if box.any() else 0.0
        f_statue = 2 * acc * cloud["completeness"] / max(acc + cloud["completeness"], 1e-12)
        cams = rep["cameras"]
        print(f"  {tag:22s}: fused points {len(p):7d}, off the statue (> {off * 100:.0f} cm) {100 * noise:5.2f} %; "
              f"F-score {cloud['fscore']:.3f} (accuracy {cloud['accuracy']:.3f}, completeness "
              f"{cloud['completeness']:.3f} at {tau * 100:.1f} cm); statue F-score {f_statue:.3f} "
              f"(accuracy in the statue box {acc:.3f}); registered {cams['registered']}/{len(names)}, "
              f"rotation error median {cams['rotation_deg_median']:.3f} deg (relative "
              f"{cams['relative_rotation_deg_median']:.3f}); SfM settings {sfm_settings(ws)}; "
              f"reconstruct {t_rec:.0f} s")
        rows.append([tag, len(p), f"{100 * noise:.2f} %", f"{f_statue:.3f} ({acc:.3f}, {cloud['completeness']:.3f})",
                     f"{cams['relative_rotation_deg_median']:.3f}°", sfm_settings(ws), f"{t_rec:.0f} s"])
    return rows


def sfm_settings(ws: Path) -> str:
    return read_json(ws / "report" / "stages.json")["sfm"]["record"].get("chosen", "?")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--size", default="480x360")
    ap.add_argument("--count", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--blur-fraction", type=float, default=0.2)
    ap.add_argument("--data", type=Path, default=None, help="reuse a rendered synth video folder")
    ap.add_argument("--work", type=Path, default=None, help="keep intermediate results here")
    ap.add_argument("--no-masks", action="store_true", help="score whole frames (no statue masks)")
    ap.add_argument("--no-sfm", action="store_true", help="skip the pose-accuracy SfM runs")
    ap.add_argument("--no-all", action="store_true", help="skip SfM on all frames")
    ap.add_argument("--sfm", nargs="+", default=["nth", "best-of-n", "diverse"], help="strategies to run SfM on")
    ap.add_argument("--embedding", default="isomap", help="diverse: isomap | tsne | pca")
    ap.add_argument("--cell-ratio", type=float, default=1.0, help="diverse: cell_sharpness_ratio")
    ap.add_argument("--masking", action="store_true", help="also measure background masking (slow)")
    ap.add_argument("--off", type=float, default=0.05, help="off-statue distance in metres")
    ap.add_argument("--dilate", type=int, nargs="+", default=[16, 96], help="keypoint mask margins in pixels")
    add_markdown_arg(ap)
    args = ap.parse_args()
    w, h = map(int, args.size.split("x"))
    tmp = tempfile.TemporaryDirectory()
    work = args.work or Path(tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    data = args.data
    if data is None:
        data = work / "video"
        t0 = time.perf_counter()
        synth(SynthConfig(mode="video", views=args.frames, width=w, height=h, seed=args.seed,
                          blur_fraction=args.blur_fraction), data, overwrite=True)
        print(f"rendered {args.frames} frames {w}x{h} in {time.perf_counter() - t0:.0f} s")
    truth = read_json(data / "gt" / "frames.json")["frames"]
    n = len(truth)
    print(f"synthetic video {data}: {n} frames, {sum(f['blurred'] for f in truth)} blurred, "
          f"{sum(f['out_of_frame'] for f in truth)} out of frame, {sum(f['redundant'] for f in truth)} in slow passages")
    sel = None
    md = [f"Synthetic hand-held video (`synth --mode video`): {n} frames {w}×{h}, seed {args.seed}, "
          f"{sum(f['blurred'] for f in truth)} blurred, {sum(f['out_of_frame'] for f in truth)} out of frame, "
          f"{sum(f['redundant'] for f in truth)} in slow passages. Viewpoint gap: for every frame, the angle "
          "to the nearest selected viewpoint (mean / max)."]
    for use_masks in ([False] if args.no_masks else [True, False]):
        t0 = time.perf_counter()
        masks = MaskSource(data / "gt" / "labels") if use_masks else None
        scores = score_frames(FrameSource(data / "video.mp4"), masks)
        print(f"scored {len(scores)} frames from video.mp4 in {time.perf_counter() - t0:.1f} s "
              f"({'statue ROI from GT label masks' if masks else 'whole frames, no masks'}); selecting {args.count}:")
        t0 = time.perf_counter()
        rows = []
        table = selection_table(scores, truth, args.count, ("nth", "best-of-n", "diverse"), args.embedding,
                                args.cell_ratio, rows)
        md += [f"Selecting {args.count} frames, " + ("statue masks from the GT label maps:" if masks
                                                      else "whole frames, no masks:"),
               md_table(["strategy", "selected", "blurred", "out of frame", "slow passage", "viewpoint gap"], rows)]
        print(f"  (selection of all three in {time.perf_counter() - t0:.1f} s)")
        sel = sel or table  # SfM uses the first: with masks unless --no-masks
    if not args.no_sfm:
        rows = pose_table(data, truth, {k: v for k, v in sel.items() if k in args.sfm}, work, not args.no_all)
        md += ["pycolmap's default SfM on each selection (pairs: verified with inliers, attempted in brackets):",
               md_table(["input", "registered", "median relative rotation error", "pairs matched", "time"], rows)]
    if args.masking:
        print(f"background masking on the diverse selection ({len(sel['diverse'])} frames):")
        rows = masking(data, sel["diverse"], work / "masking", args.off, args.dilate)
        md += [f"Background masking, diverse selection, reconstruct stage, fusion with the GT part masks; "
               f"off the statue: fused points farther than {args.off * 100:.0f} cm from the GT surface; statue "
               "F-score: accuracy over the points in the statue's box only:",
               md_table(["", "fused points", "off the statue", "statue F-score (accuracy, completeness)",
                         "median relative rotation error", "SfM settings", "reconstruct"], rows)]
    if args.markdown:
        write_section("capture", md, title="Frame selection and background masking", path=args.markdown,
                  notes=args.markdown_note)


def pose_table(data: Path, truth: list, sel: dict, work: Path, all_frames: bool) -> list[list]:
    gt = {k: v.R for k, v in read_views(data / "gt" / "sparse").items()}
    rows = []
    print("pycolmap default SfM:")
    runs = [(s, "exhaustive", names) for s, names in sel.items()]
    if all_frames:
        runs.append(("all frames", "sequential", [f["name"] for f in truth]))
    for label, matcher, names in runs:
        images = copy_images(data / "images", names, work / f"sel_{label.replace(' ', '_')}" / "images")
        r = pycolmap_sfm(images, work / f"sel_{label.replace(' ', '_')}", matcher)
        err = relative_rotation_errors(r["est"], gt)
        print(f"  {label:10s} ({matcher}, {len(names)} frames): registered {len(r['est'])}/{len(names)}, "
              f"median relative rotation error {np.median(err) if len(err) else float('nan'):.4f} deg, "
              f"pairs matched {r['verified']} (attempted {r['attempted']}), {r['seconds']:.0f} s")
        rows.append([f"{label}, {len(names)} frames ({matcher})", f"{len(r['est'])}/{len(names)}",
                     f"{np.median(err) if len(err) else float('nan'):.3f}°", f"{r['verified']} ({r['attempted']})",
                     f"{r['seconds']:.0f} s"])
    return rows


if __name__ == "__main__":
    main()
