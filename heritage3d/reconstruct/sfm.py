"""Structure from motion with pycolmap: SIFT, matching, mapping, keep the largest model.

The chosen model is then refined (:func:`refine`): observations far out in the
reprojection-error tail are dropped and global bundle adjustment re-run, a few
rounds. Mapping itself keeps COLMAP's loose 4 px filter, which registers more views;
the tight filter only sharpens the poses afterwards.

When a run registers too few views the stage retries once with more permissive
settings (more features, DSP-SIFT, lower initial-pair and
registration thresholds) and keeps whichever model registered more views.
"""
from __future__ import annotations

import shutil
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pycolmap
from PIL import Image

from .. import logger
from ..errors import InputError

# what COLMAP's image reader opens (heritage3d.io.IMAGE_EXTS is what OpenCV opens: it has
# .webp, which COLMAP does not read, and lacks .ppm/.pgm)
COLMAP_IMAGE_EXTS = {".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".ppm", ".pgm"}

# Settings of the permissive retry (applied over the user's conf).
# Retries when too few views register, in order, each only while still too few:
# 1. the same matches, a more permissive mapper (fast: no new features);
# 2. also more features (lower SIFT peak threshold, DSP-SIFT). Guided matching is left
#    off: on the dino ring it registered 3-5 views where plain matching gave 5 every time.
# Loose enough for wide baselines and little texture, not so loose that repetitive
# texture (tiled floors) yields a confident wrong model.
RELAXED_MAPPER = {
    "init_min_num_inliers": 50,
    "init_min_tri_angle": 8.0,
    "abs_pose_min_num_inliers": 15,
    "abs_pose_min_inlier_ratio": 0.15,
    "min_num_matches": 10,
}
MORE_FEATURES = {
    "max_num_features": 16384,
    "peak_threshold": 0.004,
    "domain_size_pooling": True,
}


def list_images(images: Path, mask_dir: Path | None = None) -> tuple[list[str], dict[str, tuple[int, int]]]:
    """Readable image files under ``images`` (relative names, sorted) and their (width, height).

    Unreadable files are skipped with one warning naming them; fewer than 3 usable
    images is an InputError."""
    images = Path(images)
    if not images.is_dir():
        raise InputError(f"{images}: not a folder of images")
    files = sorted(p for p in images.rglob("*") if p.is_file() and p.suffix.lower() in COLMAP_IMAGE_EXTS
                   and not any(part.startswith(".") for part in p.relative_to(images).parts))
    if not files:
        raise InputError(f"{images}: no image files ({', '.join(sorted(COLMAP_IMAGE_EXTS))})")
    names, sizes, bad = [], {}, []
    for p in files:
        try:
            with Image.open(p) as im:
                size = im.size
            ok = cv2.imread(str(p), cv2.IMREAD_REDUCED_GRAYSCALE_8) is not None
        except Exception:  # noqa: BLE001 - any decoder failure means "unreadable"
            ok = False
        if not ok:
            bad.append(p.name)
            continue
        name = p.relative_to(images).as_posix()
        names.append(name)
        sizes[name] = size
    if bad:
        logger.warning("skipping %d unreadable image(s) in %s: %s", len(bad), images, ", ".join(bad))
    if len(names) < 3:
        raise InputError(f"{images}: {len(names)} readable image(s), need at least 3")
    if mask_dir is not None:
        mask_dir = Path(mask_dir)
        if not mask_dir.is_dir():
            raise InputError(f"{mask_dir}: mask folder does not exist")
        missing = [n for n in names if not (mask_dir / f"{n}.png").exists()]
        if missing:
            logger.warning("no keypoint mask for %d image(s) (e.g. %s): all their keypoints are kept",
                           len(missing), missing[0])
    return names, sizes


def _camera_mode(conf: dict, sizes: dict[str, tuple[int, int]]) -> pycolmap.CameraMode:
    distinct = Counter(sizes.values())
    if conf["camera_per_folder"]:
        return pycolmap.CameraMode.PER_FOLDER
    if conf["single_camera"] and len(distinct) > 1:
        desc = ", ".join(f"{w}x{h} ({n})" for (w, h), n in distinct.most_common())
        logger.warning("mixed image sizes %s: using one camera per image instead of a single camera", desc)
        return pycolmap.CameraMode.PER_IMAGE
    return pycolmap.CameraMode.SINGLE if conf["single_camera"] else pycolmap.CameraMode.AUTO


def _extract(conf: dict, db: Path, images: Path, names: list[str], mode) -> None:
    eo = pycolmap.FeatureExtractionOptions()
    eo.max_image_size = int(conf["max_image_size"])
    eo.sift.max_num_features = int(conf["max_num_features"])
    eo.sift.domain_size_pooling = bool(conf.get("domain_size_pooling", False))
    if "peak_threshold" in conf:
        eo.sift.peak_threshold = float(conf["peak_threshold"])
    if conf["num_threads"]:
        eo.num_threads = int(conf["num_threads"])
    ro = pycolmap.ImageReaderOptions()
    ro.camera_model = conf["camera_model"]
    if conf["mask_dir"]:
        ro.mask_path = str(Path(conf["mask_dir"]).resolve())
    pycolmap.extract_features(db, images, image_names=names, camera_mode=mode, reader_options=ro,
                              extraction_options=eo, device=pycolmap.Device.cpu)


def _match(conf: dict, db: Path) -> None:
    mo = pycolmap.FeatureMatchingOptions()
    if conf["num_threads"]:
        mo.num_threads = int(conf["num_threads"])
    vo = pycolmap.TwoViewGeometryOptions()
    if conf["matcher"] == "sequential":
        po = pycolmap.SequentialPairingOptions()
        po.overlap = int(conf["sequential_overlap"])
        pycolmap.match_sequential(db, matching_options=mo, pairing_options=po, verification_options=vo,
                                  device=pycolmap.Device.cpu)
    else:
        pycolmap.match_exhaustive(db, matching_options=mo, verification_options=vo, device=pycolmap.Device.cpu)


def _map(conf: dict, db: Path, images: Path, out: Path) -> dict[int, pycolmap.Reconstruction]:
    out.mkdir(parents=True, exist_ok=True)
    if conf["mapper"] == "global":
        go = pycolmap.GlobalPipelineOptions()
        if conf["num_threads"]:
            go.num_threads = int(conf["num_threads"])
        return pycolmap.global_mapping(db, images, out, options=go)
    op = pycolmap.IncrementalPipelineOptions()
    op.ba_refine_principal_point = conf["refine_principal_point"] is True
    if "min_num_matches" in conf:
        op.min_num_matches = int(conf["min_num_matches"])
    if conf["num_threads"]:
        op.num_threads = int(conf["num_threads"])
    m = op.mapper
    for key in ("init_min_num_inliers", "init_min_tri_angle", "abs_pose_min_num_inliers",
                "abs_pose_min_inlier_ratio"):
        if key in conf:
            setattr(m, key, type(getattr(m, key))(conf[key]))
    op.mapper = m
    return pycolmap.incremental_mapping(db, images, out, options=op)


def _attempt(conf: dict, images: Path, names: list[str], mode, work: Path,
             reuse_db: Path | None = None) -> tuple[pycolmap.Reconstruction | None, dict]:
    """One SfM run in ``work``; with ``reuse_db`` the features and matches of an earlier
    attempt are copied instead of computed again."""
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    db = work / "database.db"
    times = {}
    if reuse_db is not None:
        shutil.copy(reuse_db, db)
    else:
        t = time.perf_counter()
        _extract(conf, db, images, names, mode)
        times["extract_s"] = time.perf_counter() - t
        t = time.perf_counter()
        _match(conf, db)
        times["match_s"] = time.perf_counter() - t
    t = time.perf_counter()
    models = _map(conf, db, images, work / "models")
    times["map_s"] = time.perf_counter() - t
    rec = max(models.values(), key=lambda r: (r.num_reg_images(), r.num_points3D())) if models else None
    return rec, times


def _ba_options(free_pp: bool) -> pycolmap.BundleAdjustmentOptions:
    ba = pycolmap.BundleAdjustmentOptions()
    ba.refine_principal_point = free_pp
    ba.print_summary = False
    return ba


def _trim_and_adjust(rec: pycolmap.Reconstruction, conf: dict, free_pp: bool) -> list[dict]:
    max_err, factor = float(conf["refine_max_reproj_error"]), float(conf["refine_factor"])
    ba = _ba_options(free_pp)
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
                       "free_principal_point": free_pp,
                       "mean_reprojection_error": rec.compute_mean_reprojection_error()})
        if threshold <= target and dropped < 1e-3 * total:
            break
    return rounds


def refine(rec: pycolmap.Reconstruction, conf: dict) -> tuple[pycolmap.Reconstruction, list[dict]]:
    """Trim-and-adjust rounds: drop observations whose reprojection error exceeds a
    threshold, then global bundle adjustment. The threshold starts at
    ``refine_max_reproj_error`` and halves each round down to ``refine_factor`` x the
    median track error (clamped to [0.3 px, ``refine_max_reproj_error``]); at most 6
    rounds, until a round at that target drops fewer than 0.1 % of the observations.
    (Same unrefined models, against a single cut at the target: synthetic 0.029 -> 0.027
    deg, temple 0.254 -> 0.241, Herz-Jesu 0.048 -> 0.049, dino unchanged.)

    ``refine_principal_point`` "auto" then frees the principal point in one bundle
    adjustment of the trimmed observations and keeps it only where it explains them
    clearly better: mean reprojection error at least 1 % lower, every principal point
    within 5 % of the image size of the centre; the trim rounds are then repeated with it
    free. (Fixed vs auto: temple, 18 px off-centre, 0.86 -> 0.24 deg; Herz-Jesu 0.106 ->
    0.049; synthetic, centred: 0.0 % gain, declined; dino: it runs 13 % off, declined.)
    Returns the refined model (``rec`` or a refined copy) and one record per round."""
    if float(conf["refine_max_reproj_error"]) <= 0 or float(conf["refine_factor"]) <= 0:
        return rec, []
    pp = conf["refine_principal_point"]
    rounds = _trim_and_adjust(rec, conf, pp is True)
    if pp != "auto":
        return rec, rounds
    # The gain is measured on the same observations: trimming them further would lower
    # the error whether or not the principal point helps.
    trial = pycolmap.Reconstruction(rec)
    pycolmap.bundle_adjustment(trial, _ba_options(free_pp=True))
    gain = 1 - trial.compute_mean_reprojection_error() / max(rec.compute_mean_reprojection_error(), 1e-12)
    shift = max(max(abs(c.principal_point_x - c.width / 2), abs(c.principal_point_y - c.height / 2))
                / max(c.width, c.height) for c in trial.cameras.values())
    accepted = gain >= 0.01 and shift <= 0.05
    logger.info("SfM refinement: free principal point lowers the reprojection error by %.1f %% and moves it "
                "%.1f %% of the image size: %s", 100 * gain, 100 * shift, "kept" if accepted else "not kept")
    if not accepted:
        return rec, rounds
    return trial, rounds + _trim_and_adjust(trial, conf, True)


def run_sfm(conf: dict, images: Path, names: list[str], sizes: dict, out: Path) -> dict:
    """Run SfM on ``names`` (relative to ``images``) and write ``out/database.db`` and the
    largest model to ``out/sparse/``. Returns a record of what was tried and how it went.
    Raises InputError (nothing kept) when fewer than ``min_registered`` views register."""
    mode = _camera_mode(conf, sizes)
    pycolmap.set_random_seed(int(conf["seed"]))  # RANSAC and mapper draws: same photos, same model
    need = conf["min_registered_fraction"] * len(names)
    plans = [("default", conf, False)]
    if conf["retry"]:
        plans += [("relaxed mapper", {**conf, **RELAXED_MAPPER}, True),
                  ("more features", {**conf, **RELAXED_MAPPER, **MORE_FEATURES,
                                     "max_num_features": max(conf["max_num_features"], MORE_FEATURES["max_num_features"])},
                   False)]
    attempts, best = [], None
    for i, (label, c, reuse) in enumerate(plans):
        got = best[0].num_reg_images() if best else 0
        if i > 0:
            if got >= need:
                break
            changed = {k: v for k, v in c.items() if conf.get(k) != v}
            logger.warning("SfM registered %d/%d views (< %.0f %%): retrying with %s (%s)", got, len(names),
                           100 * conf["min_registered_fraction"], label,
                           ", ".join(f"{k}={v}" for k, v in changed.items()))
        work = out / f"attempt_{i}"
        rec, times = _attempt(c, images, names, mode, work, out / "attempt_0" / "database.db" if reuse else None)
        n = rec.num_reg_images() if rec else 0
        attempts.append({"settings": label, "registered": n, "points": rec.num_points3D() if rec else 0,
                         "mean_reprojection_error": rec.compute_mean_reprojection_error() if rec else None,
                         **times})
        logger.info("SfM attempt %r: %d/%d views registered", label, n, len(names))
        if rec is not None and n > got:
            best = (rec, work, label)
    n_best = best[0].num_reg_images() if best else 0
    if n_best < conf["min_registered"]:
        raise InputError(f"{images}: only {n_best} of {len(names)} views registered (need "
                         f"{conf['min_registered']}); do the photos overlap?")
    rec, work, label = best
    t = time.perf_counter()
    rec, rounds = refine(rec, conf)
    if rounds:
        logger.info("SfM refinement: %d round(s) dropped %d of %d observations (last threshold %.2f px); "
                    "mean reprojection error %.3f px", len(rounds), sum(r["dropped_observations"] for r in rounds),
                    rounds[0]["observations"], rounds[-1]["threshold_px"], rounds[-1]["mean_reprojection_error"])
    refine_s = time.perf_counter() - t
    (out / "sparse").mkdir(parents=True, exist_ok=True)
    rec.write(str(out / "sparse"))
    (work / "database.db").rename(out / "database.db")
    for i in range(len(attempts)):
        shutil.rmtree(out / f"attempt_{i}", ignore_errors=True)
    registered = {img.name for img in rec.images.values() if img.has_pose}
    unregistered = [n for n in names if n not in registered]
    if unregistered:
        logger.warning("%d view(s) did not register: %s", len(unregistered), ", ".join(unregistered))
    return {"camera_mode": mode.name, "chosen": label, "attempts": attempts,
            "refinement": {"rounds": rounds, "refine_s": refine_s},
            "num_images": len(names), "registered": len(registered), "unregistered": unregistered}


def sparse_depth_ranges(rec: pycolmap.Reconstruction) -> dict[int, tuple[float, float]]:
    """image_id -> (near, far) z-depth of the sparse points the image observes,
    from the 1st/99th percentiles widened by 25 %."""
    out = {}
    for iid, img in rec.images.items():
        if not img.has_pose:
            continue
        xyz = np.array([rec.points3D[p.point3D_id].xyz for p in img.points2D if p.has_point3D()])
        if len(xyz) < 3:
            continue
        z = (xyz @ img.cam_from_world().rotation.matrix().T + img.cam_from_world().translation)[:, 2]
        z = z[z > 0]
        if len(z) < 3:
            continue
        out[iid] = (float(np.percentile(z, 1) * 0.75), float(np.percentile(z, 99) * 1.25))
    return out
