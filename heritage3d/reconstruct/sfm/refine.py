"""SfM refinement: trim-and-adjust rounds of the kept model, and the principal point
freed only where it clearly explains the observations better (:func:`refine`)."""
from __future__ import annotations

import numpy as np
import pycolmap

from ... import logger
from ..config import ReconstructConfig


FEWER_PARAMS_TOLERANCE = 0.002  # relative error increase allowed to a model with one free parameter fewer


def ba_options(free_pp: bool, free_distortion: bool = True) -> pycolmap.BundleAdjustmentOptions:
    ba = pycolmap.BundleAdjustmentOptions()
    ba.refine_principal_point = free_pp
    ba.refine_extra_params = free_distortion
    ba.print_summary = False
    return ba


def trim_and_adjust(rec: pycolmap.Reconstruction, cfg: ReconstructConfig, free_pp: bool,
                    free_distortion: bool = True) -> list[dict]:
    max_err, factor = cfg.refine_max_reproj_error, cfg.refine_factor
    ba = ba_options(free_pp, free_distortion)
    rounds = []
    for r in range(6):
        total = rec.compute_num_observations()
        median = float(np.median([p.error for p in rec.points3D.values()])) if total else 0.0
        target = min(max_err, max(0.3, factor * median))
        # Halve the threshold from max_err down to the target: cutting straight at the
        # target also drops the good observations that gross ones have pulled off.
        threshold = max(target, max_err * 0.5 ** r)
        dropped = pycolmap.ObservationManager(rec).filter_all_points3D(threshold, 1.5)
        pycolmap.bundle_adjustment(rec, ba)
        rounds.append({"threshold_px": threshold, "dropped_observations": int(dropped), "observations": int(total),
                       "free_principal_point": free_pp, "free_distortion": free_distortion,
                       "mean_reprojection_error": rec.compute_mean_reprojection_error()})
        if threshold <= target and dropped < 1e-3 * total:
            break
    return rounds


def refine(rec: pycolmap.Reconstruction, cfg: ReconstructConfig) -> tuple[pycolmap.Reconstruction, list[dict]]:
    """Trim-and-adjust rounds: drop observations whose reprojection error exceeds a
    threshold, then global bundle adjustment. The threshold starts at
    ``refine_max_reproj_error`` and halves each round down to ``refine_factor`` x the
    median track error (clamped to [0.3 px, ``refine_max_reproj_error``]); at most 6
    rounds, until a round at that target drops fewer than 0.1 % of the observations.
    Halving, not one cut at the target, keeps the good observations that gross ones
    have pulled off.

    ``principal_point`` "auto" then frees the principal point in one bundle adjustment
    of the trimmed observations and keeps it only where it explains them clearly
    better: mean reprojection error at least 1 % lower, every principal point within 5 %
    of the image size of the centre; the trim rounds are then repeated with it free
    ("refine" always frees it, "fixed" never). Returns the refined model (``rec`` or a
    refined copy) and one record per round."""
    if cfg.refine_max_reproj_error <= 0 or cfg.refine_factor <= 0:
        return rec, []
    free = cfg.principal_point == "refine"
    rounds = trim_and_adjust(rec, cfg, free)
    if cfg.principal_point != "auto":
        return _without_distortion(rec, cfg, free, rounds)
    # The gain is measured on the same observations: trimming them further would lower
    # the error whether or not the principal point helps.
    trial = _adjusted(rec, free_pp=True)
    gain = 1 - trial.compute_mean_reprojection_error() / max(rec.compute_mean_reprojection_error(), 1e-12)
    accepted = gain >= 0.01 and _pp_shift(trial) <= 0.05
    logger.info("SfM refinement: free principal point lowers the reprojection error by %.1f %% and moves it "
                "%.1f %% of the image size: %s", 100 * gain, 100 * _pp_shift(trial), "kept" if accepted else "not kept")
    if not accepted:
        return _without_distortion(rec, cfg, False, rounds, may_free_pp=True)
    return _without_distortion(trial, cfg, True, rounds + trim_and_adjust(trial, cfg, True))


def _pp_shift(rec: pycolmap.Reconstruction) -> float:
    """Largest principal-point offset from the image centre, as a share of the image size."""
    return max(max(abs(c.principal_point_x - c.width / 2), abs(c.principal_point_y - c.height / 2))
               / max(c.width, c.height) for c in rec.cameras.values())


def _corner_distortion_px(cam: pycolmap.Camera) -> float:
    """How far (px) the lens distortion moves an image corner."""
    corner = np.array([[0.0, 0.0]])
    x = np.asarray(cam.cam_from_img(corner)).reshape(2)
    return float(np.hypot(cam.focal_length_x * x[0] + cam.principal_point_x,
                          cam.focal_length_y * x[1] + cam.principal_point_y))


def _adjusted(rec: pycolmap.Reconstruction, free_pp: bool, no_distortion: bool = False) -> pycolmap.Reconstruction:
    """A bundle-adjusted copy of ``rec`` (same observations); ``no_distortion``: lens
    distortion set to 0 and held there."""
    trial = pycolmap.Reconstruction(rec)
    if no_distortion:
        for c in trial.cameras.values():
            params = np.array(c.params)
            params[c.extra_params_idxs()] = 0
            c.params = params
    pycolmap.bundle_adjustment(trial, ba_options(free_pp, free_distortion=not no_distortion))
    return trial


def _without_distortion(rec: pycolmap.Reconstruction, cfg: ReconstructConfig, free_pp: bool, rounds: list[dict],
                        may_free_pp: bool = False) -> tuple[pycolmap.Reconstruction, list[dict]]:
    """The refined model again with no lens distortion (0 and held there), kept when its
    mean reprojection error on the same observations is no higher (0.2 % higher at most
    with the principal point as it was: one free parameter fewer; or, with
    ``may_free_pp``, the principal point freed, within 5 % of the centre, taken only where
    the model without distortion fails with it fixed); only where the distortion moves an
    image corner by 3 px or more (below that it is noise, and the trial would free the
    principal point on it). The mapper's distortion can be a false minimum that bends the
    model (photos with an off-centre principal point, which mapping holds fixed); real
    lens distortion makes the error higher, and the model is kept as it was."""
    if max(_corner_distortion_px(c) for c in rec.cameras.values()) < 3.0:
        return rec, rounds
    before = rec.compute_mean_reprojection_error()
    trials = [(free_pp, _adjusted(rec, free_pp, no_distortion=True))]
    if may_free_pp and not free_pp:
        trials.append((True, _adjusted(rec, True, no_distortion=True)))
    # without distortion and with the principal point as it was, the model has a parameter
    # fewer: it may fit a little worse (FEWER_PARAMS_TOLERANCE)
    ok = [(t.compute_mean_reprojection_error(), pp, t) for pp, t in trials
          if t.compute_mean_reprojection_error() <= before * (1 + FEWER_PARAMS_TOLERANCE * (pp == free_pp))
          and (not pp or _pp_shift(t) <= 0.05)]
    logger.info("SfM refinement: without lens distortion the reprojection error is %s px against %.5f: %s",
                " / ".join(f"{t.compute_mean_reprojection_error():.5f}" for _, t in trials), before,
                "kept" if ok else "not kept")
    if not ok:
        return rec, rounds
    # the fewest free parameters that fit: the principal point is freed only where the
    # model without distortion needs it (an extra parameter always lowers the error a little)
    _, pp, trial = ok[0]
    return trial, rounds + trim_and_adjust(trial, cfg, pp, free_distortion=False)
