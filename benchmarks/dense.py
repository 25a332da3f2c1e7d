"""Dense stereo and filter benchmark: time (wall and CPU) and accuracy of the ``dense`` and
``filter`` stages of ``heritage3d reconstruct``, on a synthetic scene with exact GT depth.

The scene (36 views 800x600 by default, ``heritage3d synth``) and its reconstruct
workspace are made once into ``--work`` and reused; each run then redoes only the two
stages in ``--work/run``, which links the workspace's undistorted images and cameras and
has a fresh ``stereo/`` folder, so every run measures the same input. Printed per stage: wall
seconds, CPU seconds of this process and its worker processes (on a shared machine CPU / cores bounds the idle
wall time) and the load average; then the accuracy of the raw (photometric) and the
filtered (geometric) depth maps against the GT (``benchmarks/reconstruct.py``'s
``depth_accuracy``: share of statue pixels within 1 % of the GT depth, share with a
depth) and the mean confirming-view count. ``--fscore`` also fuses the workspace with
the GT masks and prints the fused cloud's F-score (``heritage3d.evaluate``).

``--ws`` takes the undistorted images and cameras of any reconstruct workspace instead
(a real dataset): then only valid pixels and consistency are printed, unless ``--scene``
names the synth scene it was reconstructed from. ``--region-check`` runs both stages with
``whole_scene`` and then bounded by the statue region, and compares the clouds (F-score of
the bounded cloud against the whole-frame cloud's points inside the region).

Usage: python benchmarks/dense.py [--work DIR] [--views 36] [--size 800x600] [--seed 0]
       [--ws WS [--scene SCENE]] [--conf KEY=VALUE ...] [--fscore] [--region-check [--tau 0.005]]
       [--markdown [FILE]]
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path

from _markdown import add_markdown_arg, md_table, write_section

import numpy as np
from heritage3d.core.workspace import Workspace


def prepare(work: Path, views: int, size: str, seed: int) -> tuple[Path, Path]:
    """The synthetic scene and its reconstruct workspace (made once)."""
    from heritage3d.reconstruct import main as reconstruct
    from heritage3d.synth import SynthConfig, main as synth

    scene, ws = work / "scene", work / "ws"
    if not (scene / "gt" / "scene.json").exists():
        w, h = map(int, size.split("x"))
        synth(SynthConfig(views=views, width=w, height=h, seed=seed), scene)
    state = Workspace(ws).reconstruct_record
    if not state.exists() or "undistort" not in json.loads(state.read_text()):
        reconstruct({}, scene / "images", ws)
    return scene, ws


def run_folder(ws: Path, run: Path) -> Path:
    """``run``: links to the undistorted images and cameras of ``ws`` and an empty
    ``dense/stereo/``, so that the dense stage recomputes every view and ``ws`` stays as
    it is."""
    shutil.rmtree(run, ignore_errors=True)
    src, dst = Workspace(ws), Workspace(run)
    dst.dense.mkdir(parents=True)
    dst.images.symlink_to(src.images.resolve(), target_is_directory=True)
    dst.sparse.symlink_to(src.sparse.resolve(), target_is_directory=True)
    for sub in ("depth_maps", "normal_maps", "consistency_maps"):
        (dst.stereo / sub).mkdir(parents=True)
    return run


def _cpu() -> float:
    """CPU seconds of this process and its finished children (dense sweeps in worker processes)."""
    import resource

    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + kids.ru_utime + kids.ru_stime


def timed(fn, *args):
    """(result, wall s, CPU s of this process and its children, load average before)."""
    load = os.getloadavg()[0]
    t, c = time.perf_counter(), _cpu()
    out = fn(*args)
    return out, time.perf_counter() - t, _cpu() - c, load


def run_stages(ws: Path, conf: dict) -> dict:
    """The dense and filter stages as ``reconstruct.main`` runs them (same plan, threads)."""
    import cv2
    import torch

    from heritage3d.core.workspace import Workspace
    from heritage3d.reconstruct import _device
    from heritage3d.reconstruct.config import ReconstructConfig
    from heritage3d.reconstruct.dense.filter import run_filter
    from heritage3d.reconstruct.dense.mvs import run_dense
    from heritage3d.reconstruct.plan import dense_plan

    cfg, paths = ReconstructConfig.from_dict(conf), Workspace(ws)
    threads = cfg.threads
    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)
    plan = dense_plan(cfg, paths)
    views, dense_s, dense_cpu, dense_load = timed(run_dense, cfg, paths, plan, _device(cfg))
    coverage, filt_s, filt_cpu, filt_load = timed(run_filter, cfg, paths, plan)
    return {"views": views, "threads": threads, "dense_s": dense_s, "dense_cpu_s": dense_cpu,
            "dense_load": dense_load, "filter_s": filt_s, "filter_cpu_s": filt_cpu, "filter_load": filt_load,
            "coverage": float(np.mean(list(coverage.values())))}


def map_stats(ws: Path) -> dict:
    """Mean share of pixels with a raw / a filtered depth and the mean confirming-view
    count of the filtered pixels, over the views."""
    from heritage3d.core.colmap_io import read_array

    stereo = Workspace(ws).stereo
    dm, cm = stereo / "depth_maps", stereo / "consistency_maps"
    raw, geo, cons = [], [], []
    for p in sorted(dm.glob("*.geometric.bin")):
        name = p.name[: -len(".geometric.bin")]
        raw.append((read_array(dm / f"{name}.photometric.bin") > 0).mean())
        g = read_array(p)
        geo.append((g > 0).mean())
        c = read_array(cm / p.name)
        cons.append(c[g > 0].mean() if (g > 0).any() else 0.0)
    return {"raw_valid": float(np.mean(raw)), "filtered_valid": float(np.mean(geo)),
            "mean_consistency": float(np.mean(cons))}


def fscore(ws: Path, scene: Path) -> float:
    from heritage3d import evaluate, fuse

    fuse.main({"meshes": False}, ws, overwrite=True, annotations=scene / "gt" / "annotations.json")
    return evaluate.main(None, ws, scene, out=Workspace(ws).report / "evaluate_dense_bench.json")["cloud"]["fscore"]


def filtered_cloud(ws: Path, stride: int = 2) -> np.ndarray:
    """(N, 3) world points of every view's filtered depth map, every ``stride``-th pixel."""
    from heritage3d.core.colmap_io import read_array, read_views
    from heritage3d.core.geometry import depth_to_points

    views = read_views(Workspace(ws).sparse)
    out = []
    for name, v in views.items():
        p = Workspace(ws).stereo / "depth_maps" / f"{name}.geometric.bin"
        if p.exists():
            d = read_array(p)[::stride, ::stride]
            K = np.diag([1.0 / stride, 1.0 / stride, 1.0]) @ v.K
            out.append(depth_to_points(d, K, v.R, v.t).reshape(-1, 3)[d.reshape(-1) > 0])
    return np.concatenate(out) if out else np.zeros((0, 3))


def statue_region(ws: Path, share: float) -> dict | None:
    """The statue region that the dense stage bounds its sweep with (heritage3d.reconstruct.dense.region)."""
    import pycolmap

    from heritage3d.core.colmap_io import read_views
    from heritage3d.reconstruct.dense.region import find_region

    rec = pycolmap.Reconstruction(str(Workspace(ws).sparse))
    xyz = np.array([p.xyz for p in rec.points3D.values()]).reshape(-1, 3)
    return find_region(xyz, list(read_views(Workspace(ws).sparse).values()), share)


def inside(xyz: np.ndarray, region: dict) -> np.ndarray:
    """(N,) bool: points (N, 3) inside the region's cylinder."""
    rel = xyz - region["centre"]
    h = rel @ region["up"]
    r = np.linalg.norm(rel - h[:, None] * region["up"], axis=1)
    return (r < region["radius"]) & (h > region["bottom"]) & (h < region["top"])


def point_fscore(est: np.ndarray, ref: np.ndarray, tau: float) -> tuple[float, float, float]:
    """(F-score, precision, recall) of point sets (N, 3), (M, 3) at distance ``tau``."""
    from scipy.spatial import cKDTree

    if not len(est) or not len(ref):
        return 0.0, 0.0, 0.0
    p = float((cKDTree(ref).query(est, distance_upper_bound=tau)[0] < tau).mean())
    r = float((cKDTree(est).query(ref, distance_upper_bound=tau)[0] < tau).mean())
    return (2 * p * r / (p + r) if p + r else 0.0), p, r


def region_check(src: Path, work: Path, conf: dict, tau_share: float) -> dict:
    """The dense and filter stages with the whole frame (``whole_scene``) and bounded by the
    statue region, each on a fresh copy of ``src``'s cameras; the F-score of the bounded
    cloud against the whole-frame cloud's points in the region, at ``tau_share`` x the
    region's height."""
    from heritage3d.reconstruct.config import ReconstructConfig

    out = {}
    for key, extra in (("whole", {"whole_scene": True}), ("region", {"whole_scene": False})):
        ws = run_folder(src, work / f"run_{key}")
        out[key] = {**run_stages(ws, {**conf, **extra}), **map_stats(ws)}
        out[key]["cloud"] = filtered_cloud(ws)
    region = statue_region(src, ReconstructConfig.from_dict(conf).region_share)
    tau = tau_share * (region["top"] - region["bottom"])
    full = out["whole"]["cloud"][inside(out["whole"]["cloud"], region)]
    f, prec, rec = point_fscore(out["region"]["cloud"], full, tau)
    return {"whole": out["whole"], "region": out["region"], "fscore": f, "precision": prec, "recall": rec,
            "tau": tau, "statue_points_whole": len(full), "points_region": len(out["region"]["cloud"])}


def parse_conf(items: list[str]) -> dict:
    out = {}
    for it in items:
        key, _, value = it.partition("=")
        out[key] = json.loads(value) if value[:1] in "-0123456789[{tf" else value
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/heritage3d_dense_bench"))
    ap.add_argument("--views", type=int, default=36)
    ap.add_argument("--size", default="800x600")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ws", type=Path, default=None, help="Use this reconstruct workspace's images and cameras.")
    ap.add_argument("--scene", type=Path, default=None, help="With --ws: the synth scene of its GT.")
    ap.add_argument("--conf", nargs="*", default=[], help="Overrides of the reconstruct options (ReconstructConfig), KEY=VALUE.")
    ap.add_argument("--fscore", action="store_true", help="Also fuse with the GT masks and print the F-score.")
    add_markdown_arg(ap)
    ap.add_argument("--region-check", action="store_true",
                    help="Run the two stages with --whole-scene and bounded by the statue region; print both times "
                         "and the F-score of the bounded cloud against the whole-frame cloud's statue-region points.")
    ap.add_argument("--tau", type=float, default=0.005, help="--region-check: F-score distance, x the region height.")
    args = ap.parse_args()

    scene, src = (args.scene, args.ws) if args.ws else prepare(args.work, args.views, args.size, args.seed)
    if args.region_check:
        return print_region_check(args, src, region_check(src, args.work, parse_conf(args.conf), args.tau))
    ws = run_folder(src, args.work / "run")
    r = run_stages(ws, parse_conf(args.conf))
    r.update(map_stats(ws))
    print(f"{src}: {r['views']} views, {r['threads']} threads")
    print(f"dense  {r['dense_s']:.1f} s wall, {r['dense_cpu_s']:.1f} s CPU (load {r['dense_load']:.1f})")
    print(f"filter {r['filter_s']:.1f} s wall, {r['filter_cpu_s']:.1f} s CPU (load {r['filter_load']:.1f})")
    print(f"pixels with a raw depth {100 * r['raw_valid']:.1f} %, filtered {100 * r['filtered_valid']:.1f} %, "
          f"mean confirming views {r['mean_consistency']:.2f}")
    rows = [["dense", r["dense_s"], r["dense_cpu_s"], r["dense_load"]],
            ["filter", r["filter_s"], r["filter_cpu_s"], r["filter_load"]]]
    acc_rows = []
    if scene is not None:
        from reconstruct import depth_accuracy

        for kind in ("photometric", "geometric"):
            a = depth_accuracy(ws, scene / "gt", kind)
            r[kind] = a
            print(f"{kind:<12} depth vs GT: median |dz|/z {100 * a['median_rel']:.3f} %, statue pixels within "
                  f"1 %: {100 * a['within_1pct']:.1f} %, with a depth {100 * a['statue_coverage']:.1f} %")
            acc_rows.append([kind, 100 * a["median_rel"], 100 * a["within_1pct"], 100 * a["statue_coverage"]])
        if args.fscore:
            r["fscore"] = fscore(ws, scene)
            print(f"fused cloud F-score (GT masks) {r['fscore']:.3f}")
    if args.markdown:
        body = [f"{r['views']} views of `{src}`, {r['threads']} threads; CPU s is this process's CPU time "
                "(on a loaded machine CPU / threads bounds the idle wall time).",
                md_table(["stage", "wall s", "CPU s", "load avg"], rows, floatfmt="{:.1f}"),
                f"Pixels with a raw depth {100 * r['raw_valid']:.1f} %, filtered {100 * r['filtered_valid']:.1f} %, "
                f"mean confirming views {r['mean_consistency']:.2f}."]
        if acc_rows:
            body.append(md_table(["depth maps", "median abs(dz)/z %", "statue px within 1 % (%)",
                                  "statue px with a depth (%)"], acc_rows, floatfmt="{:.2f}"))
        if "fscore" in r:
            body.append(f"Fused cloud F-score with the GT masks: {r['fscore']:.3f}.")
        write_section("dense", body, title="Dense stereo speed", path=args.markdown, notes=args.markdown_note)


def print_region_check(args, src: Path, r: dict) -> None:
    rows = []
    for key in ("whole", "region"):
        x = r[key]
        print(f"{key:<6} dense {x['dense_s']:.1f} s wall ({x['dense_cpu_s']:.1f} s CPU, load {x['dense_load']:.1f}), "
              f"filter {x['filter_s']:.1f} s wall ({x['filter_cpu_s']:.1f} s CPU), pixels with a filtered depth "
              f"{100 * x['filtered_valid']:.1f} %, {len(x['cloud'])} points")
        rows.append([key, x["dense_s"], x["dense_cpu_s"], x["filter_s"], x["filter_cpu_s"], 100 * x["filtered_valid"]])
    speed = (r["whole"]["dense_s"] + r["whole"]["filter_s"]) / max(r["region"]["dense_s"] + r["region"]["filter_s"], 1e-9)
    line = (f"dense + filter {speed:.2f}x faster in the statue region; F-score of its cloud against the whole-frame "
            f"cloud's {r['statue_points_whole']} points in the region: {r['fscore']:.3f} (precision {r['precision']:.3f}, "
            f"recall {r['recall']:.3f}, tau {r['tau']:.4g} = {args.tau} x the region height)")
    print(line)
    if args.markdown:
        body = [f"`{src}`, {r['whole']['views']} views, {r['whole']['threads']} threads.",
                md_table(["dense over", "dense wall s", "dense CPU s", "filter wall s", "filter CPU s",
                          "px with a filtered depth (%)"], rows, floatfmt="{:.1f}"), line + "."]
        write_section("dense_region", body, title="Dense stereo in the statue region", path=args.markdown,
                      notes=args.markdown_note)


if __name__ == "__main__":
    main()
