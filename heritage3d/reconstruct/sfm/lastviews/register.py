"""The last views: photos still out after mapping and after :mod:`.chain` are registered
again with relaxed thresholds (:func:`last_views`); every new pose is checked against its
verified pairs and the model (:func:`check_new_views`, :func:`model_shift_deg`), and every
photo that stays out gets its reason (:func:`why_out`)."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pycolmap

from .... import logger
from ....core.geometry import relative_rotation_errors
from ...config import ReconstructConfig
from ..refine import ba_options, refine
from .verified import MIN_CHECK_INLIERS, VerifiedPairs, model_pairs, rotation_deg

# check_new_views: a relaxed pose is kept when its own rotation agrees with the relative
# rotations of its verified pairs (essential matrices) to within this many degrees
# (median over pairs with at least MIN_CHECK_INLIERS inliers), and its mean
# reprojection error is at most MAX_ERROR_FACTOR x that of the views already in
MAX_ROTATION_DISAGREEMENT_DEG = 5.0
MAX_ERROR_FACTOR = 2.0
# ... and when the bundle adjustment with it moves the views already in by at most this
# (median change of their relative rotations): a right pose barely moves the model
MAX_MODEL_SHIFT_DEG = 1.0


def model_shift_deg(before: pycolmap.Reconstruction, after: pycolmap.Reconstruction) -> float:
    """Median change (deg) of the relative rotations of the views registered in both."""
    rot = [{i.name: i.cam_from_world().rotation.matrix() for i in r.images.values() if i.has_pose}
           for r in (before, after)]
    errs = relative_rotation_errors(rot[1], rot[0])
    return float(np.median(errs)) if len(errs) else 0.0


def check_new_views(rec: pycolmap.Reconstruction, new: list[str], pairs: dict, ref_error: float,
                    what: str = "relaxed pose") -> dict[str, str]:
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
        dis = [rotation_deg(R_o.T @ by_name[o].cam_from_world().rotation.matrix() @ R_n.T)
               for o, k, R_o in pairs.get(n, []) if R_o is not None and k >= MIN_CHECK_INLIERS
               and o in by_name and o not in new]
        if not errs:
            out[n] = f"{what} rejected: none of its points triangulates with it"
        elif err > MAX_ERROR_FACTOR * max(ref_error, 0.5):
            out[n] = f"{what} rejected: reprojection error {err:.2f} px > {MAX_ERROR_FACTOR} x {ref_error:.2f}"
        elif not dis:
            out[n] = f"{what} rejected: no pair with {MIN_CHECK_INLIERS}+ inliers to a registered view to check it"
        elif np.median(dis) > MAX_ROTATION_DISAGREEMENT_DEG:
            out[n] = (f"{what} rejected: rotation disagrees with its {len(dis)} verified pair(s) by "
                      f"{np.median(dis):.1f} deg (median)")
        else:
            out[n] = ""
    return out


def last_views(cfg: ReconstructConfig, rec: pycolmap.Reconstruction, db: Path, folder: Path, names: list[str],
               work: Path, relaxed: pycolmap.IncrementalPipelineOptions) -> tuple[pycolmap.Reconstruction, dict]:
    """Relaxed re-registration of the views still out, continuing the model; each new pose
    is checked (:func:`check_new_views`) and removed when it fails."""
    before = {img.name for img in rec.images.values() if img.has_pose}
    if len(before) == len(names) or cfg.mapper != "incremental":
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
    dbm = VerifiedPairs(db)
    ids = {img.name: iid for iid, img in trial.images.items()}
    verdict = check_new_views(trial, new, {n: model_pairs(trial, dbm, ids[n]) for n in new}, ref_error)
    rejected = [n for n, why in verdict.items() if why]
    for n in rejected:
        trial.deregister_frame(trial.images[ids[n]].frame_id)
    if rejected:
        pycolmap.bundle_adjustment(trial, ba_options(free_pp=False))
    kept = [n for n in new if not verdict[n]]
    shift = model_shift_deg(rec, trial)
    if kept and shift > MAX_MODEL_SHIFT_DEG:
        for n in kept:
            verdict[n] = f"relaxed pose rejected: with it the model's views moved by {shift:.2f} deg (median)"
        rejected, kept, trial = rejected + kept, [], rec
    logger.info("last views: %d newly registered with relaxed thresholds, %d kept (%s), %d rejected in %.1f s",
                len(new), len(kept), ", ".join(kept) or "-", len(rejected), time.perf_counter() - t)
    for n in rejected:
        logger.warning("%s: %s", n, verdict[n])
    return (trial if new else rec), {"new": new, "kept": kept, "rejected": {n: verdict[n] for n in rejected},
                                     "model_shift_deg": round(shift, 3),
                                     "seconds": round(time.perf_counter() - t, 2)}


def why_out(db: Path, registered: set[str], out: list[str], rejected: dict) -> dict[str, dict]:
    """For each unregistered photo of ``out``: its best verified pairs (inliers, whether the
    partner is among the ``registered`` names) and a reason."""
    dbm = VerifiedPairs(db)
    names = {iid: img.name for iid, img in dbm.images.items()}
    table = {n: [] for n in names.values()}
    for (a, b), m in dbm.matches.items():
        table[names[a]].append((names[b], len(m)))
    res = {}
    for n in out:
        pairs = sorted(table.get(n, []), key=lambda x: -x[1])
        best = [{"image": o, "inliers": k, "registered": o in registered} for o, k in pairs[:3]]
        linked = next(((o, k) for o, k in pairs if o in registered and k > 0), None)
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


def adjust_last_views(rec: pycolmap.Reconstruction, cfg: ReconstructConfig, db: Path, added: list[str]
                      ) -> tuple[pycolmap.Reconstruction, dict[str, str]]:
    """A global bundle adjustment of all views and points once the last views are in, then
    trim-and-adjust (:func:`.refine.refine`): each of them was placed against the model as
    it was then, the focal length included. Each added view is then checked again
    against its verified pairs (:func:`.register.check_new_views`); one that no longer
    agrees is removed and the rest adjusted once more. Returns the model and
    {name: why} of the views removed."""
    # one plain adjustment first: trimming at once would drop the observations of a view
    # that is still a few degrees off before it is adjusted
    pycolmap.bundle_adjustment(rec, ba_options(free_pp=False))
    rec, _ = refine(rec, cfg)
    dbm = VerifiedPairs(db)
    ids = {img.name: iid for iid, img in rec.images.items() if img.has_pose}
    added = [n for n in added if n in ids]
    others = [ids[n] for n in ids if n not in added]
    errs = [p.error for p in rec.points3D.values()]
    ref_error = float(np.mean(errs)) if errs else 0.5
    verdict = check_new_views(rec, added, {n: model_pairs(rec, dbm, ids[n]) for n in added}, ref_error,
                              "pose after the global adjustment")
    dropped = {n: why for n, why in verdict.items() if why}
    for n in dropped:
        logger.warning("%s: %s", n, dropped[n])
        rec.deregister_frame(rec.images[ids[n]].frame_id)
    if dropped and others:
        pycolmap.bundle_adjustment(rec, ba_options(free_pp=False))
    logger.info("last views: global adjustment of %d views, %d of the %d added kept", rec.num_reg_images(),
                len(added) - len(dropped), len(added))
    return rec, dropped
