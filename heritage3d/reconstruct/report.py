"""SfM and depth diagnostics: ``report/sfm.json`` and PNG plots.

Per photo that did not register: why, and its best verified pairs with their inlier
counts. Per view: mean reprojection error (px) of its observations, number of
observations (landmarks it sees), mean track length of those landmarks, depth
coverage (share of pixels with a kept depth). Totals: registered/unregistered
images, points, mean reprojection error, mean track length.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pycolmap

from ..core.io import atomic_file, write_json

FILES = ("sfm.json", "sfm_views.png", "depth_coverage.png")  # what write() puts into WS/report


def view_stats(rec: pycolmap.Reconstruction) -> dict[str, dict]:
    """name -> {reprojection_error_px, observations, mean_track_length} per registered image."""
    out = {}
    for img in rec.images.values():
        if not img.has_pose:
            continue
        errs, tracks = [], []
        for p in img.points2D:
            if not p.has_point3D():
                continue
            pt = rec.points3D[p.point3D_id]
            proj = img.project_point(pt.xyz)
            if proj is not None:
                errs.append(float(np.hypot(*(np.asarray(proj) - p.xy))))
            tracks.append(pt.track.length())
        out[img.name] = {"reprojection_error_px": float(np.mean(errs)) if errs else None,
                         "observations": len(tracks),
                         "mean_track_length": float(np.mean(tracks)) if tracks else None}
    return out


def build(rec: pycolmap.Reconstruction, sfm_record: dict, coverage: dict[str, float],
          neighbors: dict[str, list[str]], times: dict[str, float]) -> dict:
    views = view_stats(rec)
    for name, v in views.items():
        v["depth_coverage"] = coverage.get(name)
        v["neighbors"] = neighbors.get(name, [])
    cov = [c for c in coverage.values() if c is not None]
    return {
        "totals": {
            "images": sfm_record["num_images"],
            "registered": sfm_record["registered"],
            "unregistered": sfm_record["unregistered"],
            "points": rec.num_points3D(),
            "observations": int(rec.compute_num_observations()),
            "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()),
            "mean_track_length": float(rec.compute_mean_track_length()),
            "mean_observations_per_image": float(rec.compute_mean_observations_per_reg_image()),
            "mean_depth_coverage": float(np.mean(cov)) if cov else None,
        },
        "sfm": {k: sfm_record.get(k) for k in ("camera_mode", "cameras", "features", "chosen", "attempts",
                                                "last_views")},
        # every photo that stayed out: why, and its best verified pairs (inliers)
        "unregistered": sfm_record.get("unregistered_why", {}),
        "cameras": {int(cid): {"model": cam.model.name, "width": cam.width, "height": cam.height,
                               "params": [float(x) for x in cam.params]} for cid, cam in rec.cameras.items()},
        "stage_seconds": times,
        "views": views,
    }


def plot(report: dict, out: Path) -> list[Path]:
    """Bar charts per view: reprojection error, observations, mean track length, depth coverage."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted(report["views"])
    panels = [("reprojection_error_px", "mean reprojection error (px)"), ("observations", "observations (landmarks)"),
              ("mean_track_length", "mean track length (views)"), ("depth_coverage", "depth coverage (share of pixels)")]
    paths = []
    for files, group in ((FILES[1], panels[:3]), (FILES[2], panels[3:])):
        fig, axes = plt.subplots(len(group), 1, figsize=(max(6, 0.25 * len(names)), 2.4 * len(group)), squeeze=False)
        for ax, (key, title) in zip(axes[:, 0], group):
            vals = [report["views"][n][key] or 0 for n in names]
            ax.bar(range(len(names)), vals, color="#4a7ab5")
            ax.set_title(title, fontsize=9)
            ax.set_xticks(range(len(names)))
            ax.set_xticklabels(names, rotation=90, fontsize=6)
        fig.tight_layout()
        path = out / files
        with atomic_file(path) as tmp:
            fig.savefig(tmp, dpi=100, format="png")
        plt.close(fig)
        paths.append(path)
    return paths


def write(report: dict, out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    plot(report, out)
    return write_json(out / FILES[0], report)


def table(report: dict, max_rows: int = 40) -> str:
    """Short text table of the per-view figures and the totals."""
    t = report["totals"]
    lines = [f"{'view':<24} {'reproj px':>9} {'obs':>6} {'track':>6} {'depth %':>8}"]
    names = sorted(report["views"])
    for n in names[:max_rows]:
        v = report["views"][n]
        err = f"{v['reprojection_error_px']:.3f}" if v["reprojection_error_px"] is not None else "-"
        trk = f"{v['mean_track_length']:.2f}" if v["mean_track_length"] is not None else "-"
        cov = f"{100 * v['depth_coverage']:.1f}" if v.get("depth_coverage") is not None else "-"
        lines.append(f"{n[:24]:<24} {err:>9} {v['observations']:>6} {trk:>6} {cov:>8}")
    if len(names) > max_rows:
        lines.append(f"... {len(names) - max_rows} more views in sfm.json")
    cov = t["mean_depth_coverage"]
    lines.append(f"registered {t['registered']}/{t['images']} images, {t['points']} points, "
                 f"mean reprojection error {t['mean_reprojection_error_px']:.3f} px, "
                 f"mean track length {t['mean_track_length']:.2f}, "
                 f"mean depth coverage {'-' if cov is None else f'{100 * cov:.1f} %'}")
    if t["unregistered"]:
        why = report.get("unregistered", {})
        lines.append("unregistered: " + "; ".join(
            f"{n} ({why[n]['why']})" if n in why else n for n in t["unregistered"]))
    times = report.get("stage_seconds", {})
    if times:
        lines.append("stage times: " + ", ".join(f"{k} {v:.1f} s" for k, v in times.items()))
    return "\n".join(lines)
