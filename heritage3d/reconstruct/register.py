"""The last views: photos still out after mapping are registered again with relaxed
thresholds, each new pose checked against its verified pairs (:func:`check_new_views`),
and every photo that stays out gets its reason (:func:`why_out`)."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pycolmap

from .. import logger
from .refine import ba_options

# check_new_views: a relaxed pose is kept when its own rotation agrees with the relative
# rotations of its verified pairs (essential matrices) to within this many degrees
# (median over pairs with at least MIN_CHECK_INLIERS inliers), and its mean
# reprojection error is at most MAX_ERROR_FACTOR x that of the views already in
MAX_ROTATION_DISAGREEMENT_DEG = 5.0
MIN_CHECK_INLIERS = 30
MAX_ERROR_FACTOR = 2.0


def _rotation_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def pair_table(db_path: Path) -> dict[str, list[tuple[str, int, np.ndarray | None]]]:
    """name -> [(other name, verified inliers, R of cam_other_from_cam_name or None)], most inliers first."""
    d = pycolmap.Database.open(db_path)
    names = {img.image_id: img.name for img in d.read_all_images()}
    table = {n: [] for n in names.values()}
    pair_ids, geoms = d.read_two_view_geometries()
    d.close()
    C = pycolmap.TwoViewGeometryConfiguration
    for pid, g in zip(pair_ids, geoms):
        i, j = pycolmap.pair_id_to_image_pair(pid)
        n = len(g.inlier_matches)
        R = None
        if g.config in (C.CALIBRATED, C.UNCALIBRATED) and g.cam2_from_cam1 is not None:
            R = g.cam2_from_cam1.rotation.matrix()
            if np.allclose(R, np.eye(3)) and not np.any(g.cam2_from_cam1.translation):
                R = None  # no relative pose was estimated
        table[names[i]].append((names[j], n, R))
        table[names[j]].append((names[i], n, None if R is None else R.T))
    for v in table.values():
        v.sort(key=lambda x: -x[1])
    return table


def check_new_views(rec: pycolmap.Reconstruction, new: list[str], pairs: dict, ref_error: float) -> dict[str, str]:
    """name -> why a newly registered view's pose is rejected ('' = kept): its mean
    reprojection error above MAX_ERROR_FACTOR x ``ref_error`` (px, that of the views
    registered before), or the median disagreement between its relative rotations to
    registered views in the model and their two-view estimates above
    MAX_ROTATION_DISAGREEMENT_DEG (over pairs with MIN_CHECK_INLIERS+ inliers; a view
    with no such pair is rejected)."""
    by_name = {img.name: img for img in rec.images.values() if img.has_pose}
    out = {}
    for n in new:
        img = by_name[n]
        errs = [np.hypot(*(np.asarray(img.project_point(rec.points3D[p.point3D_id].xyz)) - p.xy))
                for p in img.points2D if p.has_point3D()]
        err = float(np.mean(errs)) if errs else np.inf
        R_n = img.cam_from_world().rotation.matrix()
        dis = [_rotation_deg(R_o.T @ by_name[o].cam_from_world().rotation.matrix() @ R_n.T)
               for o, k, R_o in pairs.get(n, []) if R_o is not None and k >= MIN_CHECK_INLIERS
               and o in by_name and o not in new]
        if err > MAX_ERROR_FACTOR * max(ref_error, 0.5):
            out[n] = f"relaxed pose rejected: reprojection error {err:.2f} px > {MAX_ERROR_FACTOR} x {ref_error:.2f}"
        elif not dis:
            out[n] = f"relaxed pose rejected: no pair with {MIN_CHECK_INLIERS}+ inliers to a registered view to check it"
        elif np.median(dis) > MAX_ROTATION_DISAGREEMENT_DEG:
            out[n] = (f"relaxed pose rejected: rotation disagrees with its {len(dis)} verified pair(s) by "
                      f"{np.median(dis):.1f} deg (median)")
        else:
            out[n] = ""
    return out


def last_views(conf: dict, rec: pycolmap.Reconstruction, db: Path, folder: Path, names: list[str],
               work: Path, relaxed: pycolmap.IncrementalPipelineOptions) -> tuple[pycolmap.Reconstruction, dict]:
    """Relaxed re-registration of the views still out, continuing the model; each new pose
    is checked (:func:`check_new_views`) and removed when it fails."""
    before = {img.name for img in rec.images.values() if img.has_pose}
    if len(before) == len(names) or conf["mapper"] != "incremental":
        return rec, {}
    t = time.perf_counter()
    ref_error = rec.compute_mean_reprojection_error()
    (work / "in").mkdir(parents=True, exist_ok=True)
    rec.write(str(work / "in"))
    (work / "out").mkdir(parents=True, exist_ok=True)
    models = pycolmap.incremental_mapping(db, folder, work / "out", options=relaxed,
                                          input_path=work / "in")
    trial = max(models.values(), key=lambda r: r.num_reg_images()) if models else None
    if trial is None:
        return rec, {}
    now = {img.name for img in trial.images.values() if img.has_pose}
    if not before <= now:
        logger.warning("relaxed re-registration dropped views of the model: not used")
        return rec, {}
    new = sorted(now - before)
    verdict = check_new_views(trial, new, pair_table(db), ref_error)
    rejected = [n for n, why in verdict.items() if why]
    ids = {img.name: img for img in trial.images.values()}
    for n in rejected:
        trial.deregister_frame(ids[n].frame_id)
    if rejected:
        pycolmap.bundle_adjustment(trial, ba_options(free_pp=False))
    kept = [n for n in new if not verdict[n]]
    logger.info("last views: %d newly registered with relaxed thresholds, %d kept (%s), %d rejected in %.1f s",
                len(new), len(kept), ", ".join(kept) or "-", len(rejected), time.perf_counter() - t)
    for n in rejected:
        logger.warning("%s: %s", n, verdict[n])
    return (trial if new else rec), {"new": new, "kept": kept, "rejected": {n: verdict[n] for n in rejected},
                                     "seconds": round(time.perf_counter() - t, 2)}


def why_out(db: Path, registered: set[str], out: list[str], rejected: dict) -> dict[str, dict]:
    """For each unregistered photo of ``out``: its best verified pairs (inliers, whether the
    partner is among the ``registered`` names) and a reason."""
    table = pair_table(db)
    res = {}
    for n in out:
        pairs = table.get(n, [])
        best = [{"image": o, "inliers": k, "registered": o in registered} for o, k, _ in pairs[:3]]
        linked = next(((o, k) for o, k, _ in pairs if o in registered and k > 0), None)
        if n in rejected:
            why = rejected[n]
        elif not pairs or pairs[0][1] == 0:
            why = "no verified pair with any other photo"
        elif linked is None:
            why = "its verified pairs are with photos that did not register either (a separate group)"
        else:
            why = (f"the mapper could not register it from its pairs with registered photos (best: "
                   f"{linked[0]}, {linked[1]} inliers)")
        res[n] = {"why": why, "best_pairs": best}
    return res
