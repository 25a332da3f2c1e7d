"""``heritage3d evaluate WS --gt GT``: the indexed model against ``heritage3d synth`` ground truth.

The reconstruction frame is an arbitrary similarity of the GT frame, so the
workspace cameras are first aligned to the GT cameras (Umeyama Sim3 on the
camera centres matched by image name); then

- cameras: rotation and centre errors after alignment, relative rotation errors;
- cloud: accuracy (share of model points within tau of the GT surface), completeness
  (share of GT points within tau of the model) and their F-score, tau = 1 % of the
  GT bounding-box diagonal (``threshold``);
- 3D labels: every GT surface point (``gt/points.ply``) takes the label of the nearest
  model point within tau (none if there is none); IoU per label over GT points. The
  part mIoU averages the named parts; the body IoU is reported separately;
- 2D masks: the hard masks fusion used (argmax of its class probabilities, at their
  own resolution) against the GT label maps, IoU per label summed over views, and the
  per-view part mIoU.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING


import numpy as np
from scipy.spatial import cKDTree

from . import logger
from .core.colmap_io import read_views
from .core.config import Config, setting
from .core.errors import InputError
from .core.geometry import relative_rotation_errors, rotation_angle_deg
from .core.io import read_ply, write_json
from .core.labels import BACKGROUND, BODY, load_schema
from .core.workspace import Workspace

if TYPE_CHECKING:
    from .index import IndexedModel


class EvaluateConfig(Config, name="evaluate"):
    """Options of ``heritage3d evaluate``."""

    threshold: float = setting(0.01, "F-score distance as a share of the GT bounding-box diagonal.")
    labels: str | None = setting(None, "Label schema file (default: the bundled one).")

    def check(self):
        if not self.threshold > 0:
            raise InputError(f"threshold must be positive, got {self.threshold}")


def umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity (s, R (3,3), t (3,)) minimising |dst - (s R src + t)|^2 over (N, 3) pairs."""
    if len(src) < 3:
        raise InputError(f"need at least 3 cameras shared with the GT to align, got {len(src)}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1
    R = U @ D @ Vt
    var = (a ** 2).sum() / len(src)
    if var <= 0:
        raise InputError("cannot align: the workspace cameras all share one centre")
    s = float(np.trace(np.diag(S) @ D) / var)
    return s, R, mu_d - s * R @ mu_s


def camera_errors(est: dict, gt: dict) -> tuple[dict, tuple[float, np.ndarray, np.ndarray]]:
    """Camera metrics and the Sim3 (est -> gt) from views matched by name."""
    names = sorted(set(est) & set(gt))
    s, R, t = umeyama(np.array([est[n].center for n in names]), np.array([gt[n].center for n in names]))
    rot = [rotation_angle_deg(est[n].R @ R.T, gt[n].R) for n in names]
    pos = [float(np.linalg.norm(s * R @ est[n].center + t - gt[n].center)) for n in names]
    rel = relative_rotation_errors({n: est[n].R for n in names}, {n: gt[n].R for n in names})
    return ({"registered": len(names), "gt_views": len(gt), "sim3_scale": s,
             "rotation_deg_median": float(np.median(rot)), "rotation_deg_max": float(np.max(rot)),
             "center_median": float(np.median(pos)), "center_max": float(np.max(pos)),
             "relative_rotation_deg_median": float(np.median(rel)) if len(rel) else 0.0},
            (s, R, t))


def cloud_metrics(pred: np.ndarray, gt: np.ndarray, tau: float):
    """Accuracy/completeness/F at tau of clouds pred (N, 3) and gt (M, 3); also returns the
    distance and index of each GT point's nearest predicted point."""
    d_pg, _ = cKDTree(gt).query(pred, k=1)
    d_gp, nn = cKDTree(pred).query(gt, k=1)
    p, r = float((d_pg < tau).mean()), float((d_gp < tau).mean())
    f = 2 * p * r / (p + r) if p + r > 0 else 0.0
    return ({"threshold": tau, "accuracy": p, "completeness": r, "fscore": f,
             "accuracy_mean_dist": float(d_pg.mean()), "completeness_mean_dist": float(d_gp.mean())},
            d_gp, nn)


def iou_table(gt_label: np.ndarray, pred_label: np.ndarray, ids: list[int]) -> dict[int, float]:
    """IoU per label id over aligned label arrays (NaN for labels absent from both)."""
    out = {}
    for i in ids:
        g, p = gt_label == i, pred_label == i
        u = (g | p).sum()
        out[i] = float((g & p).sum() / u) if u else float("nan")
    return out


def masks_2d(manifest: dict, ws: Workspace, gt_dir: Path, schema) -> dict | None:
    """IoU of the hard masks fusion used against the GT label maps (None if unavailable)."""
    import cv2

    from .fuse.sources import AnnotationSource, SegmentSource, classes_of
    from .core.views import fit_to_view, photo_cameras
    from .synth import gt_labels_path

    m = manifest.get("inputs", {}).get("masks", {})
    if not m.get("path") or not Path(m["path"]).exists():
        logger.warning("evaluate: the masks used by fuse (%s) are gone; no 2D figures", m.get("path"))
        return None
    source = (SegmentSource if m["kind"] == "segments" else AnnotationSource)(Path(m["path"]), schema)
    photos = photo_cameras(ws)
    classes = classes_of(schema)
    ids = [BODY, *schema.part_ids]
    inter, union = {i: 0 for i in ids}, {i: 0 for i in ids}
    per_view = {}
    for name, view in sorted(read_views(ws.sparse).items()):
        gpath = gt_labels_path(gt_dir, name)
        probs = source.raw(view)  # at the masks' own resolution, like the GT photos
        if probs is None or not gpath.exists():
            continue
        gl = cv2.imread(str(gpath), cv2.IMREAD_UNCHANGED)
        pl = classes[probs.argmax(0)].astype(np.uint8)
        if pl.shape != gl.shape:  # masks of the undistorted view: bring the GT there
            gl = fit_to_view(gl[None], view, photos.get(name), True, str(gpath), BACKGROUND)[0]
            if pl.shape != gl.shape:
                pl = cv2.resize(pl, gl.shape[::-1], interpolation=cv2.INTER_NEAREST)
        ious = []
        for i in ids:
            g, p = gl == i, pl == i
            inter[i] += int((g & p).sum())
            union[i] += int((g | p).sum())
            if i != BODY and (g | p).any():
                ious.append((g & p).sum() / (g | p).sum())
        per_view[name] = float(np.mean(ious)) if ious else float("nan")
    iou = {schema.by_id[i].name: (inter[i] / union[i] if union[i] else float("nan")) for i in ids}
    parts = [iou[schema.by_id[i].name] for i in _scored_parts(schema) if not np.isnan(iou[schema.by_id[i].name])]
    return {"iou": iou, "miou_parts": float(np.mean(parts)) if parts else float("nan"),
            "per_view_miou": per_view, "views": len(per_view)}


def views_2d(ws: Workspace, gt_dir: Path, schema) -> dict | None:
    """The propagated label maps ``WS/model/views/<stem>.png`` against the GT label maps:
    IoU per label summed over views and the part mIoU (None without views)."""
    import cv2

    from .synth import gt_labels_path

    folder = ws.model / "views"
    if not folder.is_dir():
        return None
    ids = [BODY, *schema.part_ids]
    inter, union = {i: 0 for i in ids}, {i: 0 for i in ids}
    n = 0
    for name in sorted(read_views(ws.sparse)):
        pred, gpath = folder / f"{Path(name).stem}.png", gt_labels_path(gt_dir, name)
        if not pred.exists() or not gpath.exists():
            continue
        pl = cv2.imread(str(pred), cv2.IMREAD_UNCHANGED)
        gl = cv2.imread(str(gpath), cv2.IMREAD_UNCHANGED)
        if pl.shape != gl.shape:
            continue
        n += 1
        for i in ids:
            g, p = gl == i, pl == i
            inter[i] += int((g & p).sum())
            union[i] += int((g | p).sum())
    iou = {schema.by_id[i].name: (inter[i] / union[i] if union[i] else float("nan")) for i in ids}
    parts = [iou[schema.by_id[i].name] for i in _scored_parts(schema) if not np.isnan(iou[schema.by_id[i].name])]
    return {"iou": iou, "miou_parts": float(np.mean(parts)) if parts else float("nan"), "views": n}


def _scored_parts(schema) -> list[int]:
    """The parts averaged into the part mIoU: those inside the statue (a plinth is
    reported in the table but not averaged)."""
    return [p.id for p in schema.parts if getattr(p, "in_statue", True)]


def sides_3d(model: IndexedModel, gt_label: np.ndarray, nn_of_model: np.ndarray, near: np.ndarray, schema) -> dict:
    """Anatomical side of each mirror-pair instance of the model against the GT: an
    instance is correct when most of its points (those within tau of the GT surface,
    nearest GT point's label) carry the GT label of its own side."""
    from .anatomy.frame import mirror_pairs

    pts = model.points
    pair_of = {}
    for a, b in mirror_pairs(schema):
        pair_of[a] = pair_of[b] = (a, b)
    rows = []
    for _, r in model.parts.iterrows():
        lab = int(r["label_id"])
        if lab not in pair_of:
            continue
        sel = (pts["scalar_part"] == int(r["part_id"])) & near
        g = gt_label[nn_of_model[sel]]
        a, b = pair_of[lab]
        na, nb = int((g == a).sum()), int((g == b).sum())
        if na + nb == 0:
            continue
        truth = a if na >= nb else b
        rows.append({"part": r["name"], "label": schema.by_id[lab].name, "gt": schema.by_id[truth].name,
                     "correct": lab == truth, "points": int(sel.sum())})
    return {"instances": rows, "correct": sum(r["correct"] for r in rows), "total": len(rows)}


def main(cfg: EvaluateConfig | dict | None, workspace: Path, gt: Path, out: Path | None = None) -> dict:
    """Evaluate ``WS/model`` against synth GT folder ``gt`` (the synth OUT, or its gt/);
    writes the report JSON to ``out`` (default ``WS/report/evaluate.json``) and returns it."""
    from .index import read_model

    cfg = EvaluateConfig.from_dict(cfg)
    ws = Workspace(workspace)
    gt = Path(gt)
    gt_dir = gt / "gt" if (gt / "gt").is_dir() else gt
    if not (gt_dir / "points.ply").exists() or not (gt_dir / "sparse").is_dir():
        raise InputError(f"{gt}: not a heritage3d synth ground truth (no gt/points.ply or gt/sparse)")
    logger.info("evaluate %s against %s: %s", ws.root, gt_dir, cfg)
    schema = load_schema(cfg.labels)
    model = read_model(ws.model)
    cams, (s, R, t) = camera_errors(read_views(ws.sparse), read_views(gt_dir / "sparse"))
    pts = model.points
    pred = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64) @ (s * R).T + t
    g = read_ply(gt_dir / "points.ply")
    gxyz = np.stack([g["x"], g["y"], g["z"]], 1).astype(np.float64)
    tau = cfg.threshold * float(np.linalg.norm(gxyz.max(0) - gxyz.min(0)))
    cloud, d_gp, nn = cloud_metrics(pred, gxyz, tau)
    pred_label = np.where(d_gp < tau, pts["scalar_label"][nn].astype(np.int64), -1)
    ids = [BODY, *schema.part_ids]
    iou = iou_table(g["scalar_label"].astype(np.int64), pred_label, ids)
    parts = [iou[i] for i in _scored_parts(schema) if not np.isnan(iou[i])]
    d_pg, nn_pg = cKDTree(gxyz).query(pred, k=1)
    report = {"workspace": str(ws.root), "gt": str(gt_dir), "method": (model.manifest.get("config") or {}).get("method"),
              "cameras": cams, "cloud": cloud,
              "labels_3d": {"iou": {schema.by_id[i].name: iou[i] for i in ids},
                            "miou_parts": float(np.mean(parts)) if parts else float("nan"),
                            "body_iou": iou[BODY]},
              "masks_2d": masks_2d(model.manifest, ws, gt_dir, schema),
              "views_2d": views_2d(ws, gt_dir, schema),
              "sides_3d": sides_3d(model, g["scalar_label"].astype(np.int64), nn_pg, d_pg < tau, schema),
              "points": int(len(pred)), "gt_points": int(len(gxyz))}
    write_json(Path(out) if out else ws.report / "evaluate.json", report)
    return report


def format_report(rep: dict) -> str:
    """The report as a printed table: per label, 3D IoU beside the 2D mask IoU."""
    c, cl, l3 = rep["cameras"], rep["cloud"], rep["labels_3d"]
    m2 = rep.get("masks_2d") or {"iou": {}, "miou_parts": float("nan")}
    lines = [f"cameras: {c['registered']}/{c['gt_views']} registered, rotation median "
             f"{c['rotation_deg_median']:.3f} deg, centre median {c['center_median']:.4g}",
             f"cloud ({rep['points']} points, tau {cl['threshold']:.4g}): accuracy {cl['accuracy']:.3f}  "
             f"completeness {cl['completeness']:.3f}  F-score {cl['fscore']:.3f}",
             f"{'label':<14}{'3D IoU':>8}{'2D IoU':>8}"]
    for name, v in l3["iou"].items():
        lines.append(f"{name:<14}{v:>8.3f}{m2['iou'].get(name, float('nan')):>8.3f}")
    lines.append(f"{'parts mIoU':<14}{l3['miou_parts']:>8.3f}{m2['miou_parts']:>8.3f}")
    if rep.get("views_2d"):
        v2 = rep["views_2d"]
        lines.append(f"propagated labels ({v2['views']} views): part mIoU {v2['miou_parts']:.3f}, "
                     f"body IoU {v2['iou'].get('body', float('nan')):.3f}")
    if rep.get("sides_3d") and rep["sides_3d"]["total"]:
        lines.append(f"sides: {rep['sides_3d']['correct']}/{rep['sides_3d']['total']} mirror-pair instances "
                     "on the GT side")
    return "\n".join(lines)
