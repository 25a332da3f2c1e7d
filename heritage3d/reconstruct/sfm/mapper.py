"""Structure from motion with pycolmap: features, matching, mapping, the last views, refinement.

1. Photos are listed with their EXIF (:mod:`.images`); those that need it get upright /
   decoded / smaller copies, and are imported into the COLMAP database with one camera
   per (EXIF make, model, 35 mm focal, size) and the EXIF focal length as the prior.
2. Features (``features``): ``sift`` (pycolmap's SIFT, exhaustive matching -- every pair,
   or above ``sift_exhaustive_max_pairs`` each photo's ``num_retrieval`` most similar ones,
   :func:`.pairs.select` -- or sequential), a learned method (:mod:`.features`, :mod:`.matching`, pairs from
   :mod:`.pairs`), ``union`` (the verified matches of SIFT and the learned method
   re-verified together) or ``auto``: SIFT first, and only when fewer than
   ``min_registered_fraction`` of the views register, the learned method and the union
   on the same images; the model that registers the most views is kept, unless its
   rotations disagree with SIFT's or with its own verified pairs (:func:`choose`).
3. The last views (``retry``), after each attempt's mapping and a refinement of its
   model: photos still out are placed one at a time along a verified pair with a
   registered photo (:func:`.chain.chain_views`: photos 40 degrees apart share too few
   3D points for an absolute pose), then registered with relaxed absolute-pose
   thresholds; each such pose is kept only if it passes
   :func:`.register.check_new_views` (relaxing alone registered a back view 100 degrees
   wrong). Once any is in, all views and points are adjusted together and the new
   views checked again (:func:`adjust_last_views`).
4. Refinement (:func:`.refine.refine`): observations far out in the reprojection-error tail are
   dropped and global bundle adjustment re-run, a few rounds; the principal point and a
   lens distortion the photos do not have are decided there. Mapping itself keeps
   COLMAP's loose 4 px filter, which registers more views.
"""
from __future__ import annotations

import os
import shutil
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pycolmap
from tqdm import tqdm

from ... import logger
from ...core.errors import InputError
from .. import images as photos
from ..images import list_images  # noqa: F401 (listing the photos is part of the SfM API)
from .refine import refine
from .lastviews.chain import chain_views
from .lastviews.register import adjust_last_views, last_views, why_out
from .lastviews.verified import choose

# what COLMAP's image reader opens (heritage3d.core.io.IMAGE_EXTS is what OpenCV opens: it has
# .webp, which COLMAP does not read, and lacks .ppm/.pgm); HEIC/HEIF are decoded to copies
FEATURES = ("sift", "aliked", "disk", "xfeat", "auto", "union")

# Mapper thresholds for registering the last views (pycolmap defaults: init 100 inliers,
# 16 deg; abs-pose 30 inliers, ratio 0.25; 15 matches). On a 7-photo wide-baseline set
# these registered 6/7 correctly; 10/30 registered 7/7 with one back view 100 deg wrong.
RELAXED_MAPPER = {
    "init_min_num_inliers": 50,
    "init_min_tri_angle": 8.0,
    "abs_pose_min_num_inliers": 15,
    "abs_pose_min_inlier_ratio": 0.15,
    "min_num_matches": 10,
}


def _camera_mode(conf: dict, sizes: dict[str, tuple[int, int]]) -> str:
    """"folder", "image" or "exif" (one camera per make, model, focal and size)."""
    if conf["camera_per_folder"]:
        return "folder"
    if not conf["single_camera"]:
        return "image"
    distinct = Counter(sizes.values())
    if len(distinct) > 1:
        desc = ", ".join(f"{w}x{h} ({n})" for (w, h), n in distinct.most_common())
        logger.warning("mixed image sizes %s: one camera per size (and EXIF make, model, focal)", desc)
    return "exif"


def _import(conf: dict, db_path: Path, folder: Path, infos: dict[str, photos.PhotoInfo], mode: str) -> list[dict]:
    """Images into a new database, one camera per group, EXIF focal as the prior."""
    pycolmap.Database.open(db_path).close()  # pycolmap 4.x: import_images needs the file
    if mode == "folder":
        keyed = {n: photos.PhotoInfo(i.size, i.orientation, str(Path(n).parent), None, i.focal35_mm)
                 for n, i in infos.items()}
        groups = photos.camera_groups(keyed)
    else:
        groups = photos.camera_groups(infos, per_image=mode == "image")
    cams = []
    for names, focal in groups:
        ro = pycolmap.ImageReaderOptions()
        ro.camera_model = conf["camera_model"]
        if focal:
            w, h = infos[names[0]].size
            ro.camera_params = pycolmap.Camera.create_from_model_name(1, conf["camera_model"], focal, w, h) \
                .params_to_string()
        pycolmap.import_images(db_path, folder, pycolmap.CameraMode.SINGLE, image_names=names, options=ro)
        cams.append({"images": len(names), "size": list(infos[names[0]].size), "focal_prior_px": focal,
                     "make": infos[names[0]].make, "model": infos[names[0]].model})
    return cams


def _verify_options() -> pycolmap.TwoViewGeometryOptions:
    vo = pycolmap.TwoViewGeometryOptions()
    vo.compute_relative_pose = True  # the relative rotations check_new_views compares against
    return vo


def _chunks(items: list, size: int) -> list[list]:
    return [items[i:i + size] for i in range(0, len(items), size)]


def _sift(conf: dict, db: Path, folder: Path, names: list[str]) -> dict:
    """SIFT features of ``names`` and their matches into ``db``, verified. Exhaustive
    matching pairs every photo with every other while there are at most
    ``sift_exhaustive_max_pairs`` pairs, else each photo with its ``num_retrieval`` most similar
    ones (:func:`.pairs.select`): matching is quadratic in the photos and was most of the
    SfM time of a 32-photo set. Extraction and matching run in chunks that a progress bar
    counts. Returns timings and the pairs record."""
    eo = pycolmap.FeatureExtractionOptions()
    eo.max_image_size = int(conf["max_image_size"])
    eo.sift.max_num_features = int(conf["max_num_features"])
    if conf["num_threads"]:
        eo.num_threads = int(conf["num_threads"])
    ro = pycolmap.ImageReaderOptions()
    ro.camera_model = conf["camera_model"]
    if conf["mask_dir"]:
        ro.mask_path = str(Path(conf["mask_dir"]).resolve())
    t = time.perf_counter()
    logger.info("SfM: SIFT features of %d photos (at most %d px, %d features)", len(names),
                eo.max_image_size, eo.sift.max_num_features)
    step = max(4, eo.num_threads if eo.num_threads > 0 else os.cpu_count() or 1)
    with tqdm(total=len(names), desc="SIFT features", unit="photo", disable=None) as bar:
        for chunk in _chunks(names, step):
            pycolmap.extract_features(db, folder, image_names=chunk, reader_options=ro, extraction_options=eo,
                                      device=pycolmap.Device.cpu)
            bar.update(len(chunk))
    extract_s = time.perf_counter() - t
    mo = pycolmap.FeatureMatchingOptions()
    mo.skip_geometric_verification = True  # matching.verify does it, faster
    if conf["num_threads"]:
        mo.num_threads = int(conf["num_threads"])
    t = time.perf_counter()
    if conf["matcher"] == "sequential":
        po = pycolmap.SequentialPairingOptions()
        po.overlap = int(conf["sequential_overlap"])
        po.quadratic_overlap = False  # COLMAP's default pairs i+1, i+2, i+4, ... instead of the neighbours
        pycolmap.match_sequential(db, matching_options=mo, pairing_options=po, device=pycolmap.Device.cpu)
        pair_rec = {"mode": "sequential"}
    else:
        from . import pairs
        pair_list, pair_rec = pairs.select(folder, names, int(conf["num_retrieval"]), 0,
                                           int(conf["sift_exhaustive_max_pairs"]))
        _match_pairs(db, pair_list, mo, db.with_suffix(".pairs.txt"))
    match_s = time.perf_counter() - t
    from . import matching
    t = time.perf_counter()
    matching.verify(db, None, _verify_options())
    return {"extract_s": extract_s, "match_s": match_s, "verify_s": time.perf_counter() - t, "pairs": pair_rec}


def _match_pairs(db: Path, pair_list: list[tuple[str, str]], mo: pycolmap.FeatureMatchingOptions,
                 pairs_file: Path, chunk: int = 48) -> None:
    """SIFT matches of the named pairs, ``chunk`` pairs per pycolmap call under a progress bar."""
    logger.info("SfM: matching %d pairs", len(pair_list))
    try:
        with tqdm(total=len(pair_list), desc="SIFT matches", unit="pair", disable=None) as bar:
            for part in _chunks(pair_list, chunk):
                pairs_file.write_text("".join(f"{a} {b}\n" for a, b in part))
                po = pycolmap.ImportedPairingOptions()
                po.match_list_path = pairs_file
                pycolmap.match_image_pairs(db, matching_options=mo, pairing_options=po, device=pycolmap.Device.cpu)
                bar.update(len(part))
    finally:
        pairs_file.unlink(missing_ok=True)


def _learned(conf: dict, method: str, db: Path, folder: Path, names: list[str]) -> dict:
    """Learned features and matches of ``names`` into ``db``, verified. Returns timings and pairs."""
    from . import features, matching, pairs
    t = time.perf_counter()
    feats = features.extract(method, conf["feature_conf"].get(method), folder, names, conf["mask_dir"])
    t_feat = time.perf_counter() - t
    pair_list, pair_rec = pairs.select(folder, names, int(conf["num_retrieval"]),
                                       int(conf["sequential_overlap"]) if conf["matcher"] == "sequential" else 0,
                                       int(conf["exhaustive_max_pairs"]))
    t = time.perf_counter()
    raw = matching.match_pairs(method, conf["matcher_conf"].get(method), feats, pair_list)
    t_match = time.perf_counter() - t
    d = pycolmap.Database.open(db)
    features.write_keypoints(d, feats)
    matching.write_matches(d, raw)
    d.close()
    matching.verify(db, list(raw), _verify_options())
    return {"extract_s": t_feat, "match_s": t_match, "pairs": pair_rec}


def _union(conf: dict, method: str, sift_db: Path, learned_db: Path, db: Path) -> dict:
    """SIFT's and ``method``'s verified matches, learned keypoints appended after SIFT's,
    verified together into ``db`` (a copy of the SIFT database)."""
    from . import features, matching
    shutil.copy(sift_db, db)
    d_l = pycolmap.Database.open(learned_db)
    learned = matching.verified_matches(d_l)
    kps = {img.name: d_l.read_keypoints(img.image_id) for img in d_l.read_all_images()}
    d_l.close()
    d = pycolmap.Database.open(db)
    sift = matching.verified_matches(d)
    offsets = {img.name: d.read_keypoints(img.image_id) for img in d.read_all_images()}
    feats = {n: features.Features(k[:, :2], k[:, :2], np.zeros((len(k), 0), np.float32), (0, 0))
             for n, k in kps.items()}
    features.write_keypoints(d, feats, offsets)
    both = dict(sift)
    for (a, b), m in learned.items():
        key, m = ((a, b), m) if (a, b) in sift or (b, a) not in sift else ((b, a), m[:, ::-1])
        m = m.astype(np.int64) + np.array([len(offsets[key[0]]), len(offsets[key[1]])])
        both[key] = np.concatenate([both[key], m]) if key in both else m
    d.clear_two_view_geometries()
    d.clear_descriptors()  # SIFT's no longer line up with the keypoints; mapping needs none
    matching.write_matches(d, {k: v.astype(np.uint32) for k, v in both.items()})
    d.close()
    matching.verify(db, list(both), _verify_options())
    return {"sift_pairs": len(sift), "learned_pairs": len(learned), "pairs": len(both)}


def _mapper_options(conf: dict, relaxed: bool = False) -> pycolmap.IncrementalPipelineOptions:
    op = pycolmap.IncrementalPipelineOptions()
    op.ba_refine_principal_point = conf["refine_principal_point"] is True
    op.random_seed = int(conf["seed"])
    if conf["num_threads"]:
        op.num_threads = int(conf["num_threads"])
    if relaxed:
        # chain_views places the photos that share too few 3D points, with checks; COLMAP's
        # structure-less fallback took minutes per photo on the dino ring's union matches
        op.structure_less_registration_fallback = False
        op.min_num_matches = RELAXED_MAPPER["min_num_matches"]
        m = op.mapper
        for key in ("init_min_num_inliers", "init_min_tri_angle", "abs_pose_min_num_inliers",
                    "abs_pose_min_inlier_ratio"):
            setattr(m, key, type(getattr(m, key))(RELAXED_MAPPER[key]))
        op.mapper = m
    return op


def _last_views(conf: dict, rec: pycolmap.Reconstruction, db: Path, folder: Path, names: list[str],
                work: Path) -> tuple[pycolmap.Reconstruction, dict]:
    """The views the mapper left out: along verified pairs first (on the temple ring its
    poses were the better: 0.20-0.29 deg in the end against 0.82 deg with the relaxed
    mapper's for the same two photos), then the relaxed mapper for the rest. The model is
    refined first: the new poses are checked against it, and the temple ring's mapped
    model was bent by a false lens distortion (k = -0.43) that refinement removes."""
    if rec.num_reg_images() < len(names):
        rec, _ = refine(rec, conf)
    rec, chain = chain_views(rec, db, folder, work / "chain")
    rec, last = last_views(conf, rec, db, folder, names, work / "last_views", _mapper_options(conf, relaxed=True))
    if chain:
        last["chain"] = chain
        last["rejected"] = {**chain["rejected"], **last.get("rejected", {})}
    added = list(chain.get("kept", {})) + list(last.get("kept", []))
    if added:
        rec, dropped = adjust_last_views(rec, conf, db, added)
        last["after_global_ba"] = {"checked": added, "dropped": dropped}
        last["rejected"] = {**last.get("rejected", {}), **dropped}
    return rec, last


def _map(conf: dict, db: Path, folder: Path, out: Path) -> pycolmap.Reconstruction | None:
    out.mkdir(parents=True, exist_ok=True)
    if conf["mapper"] == "global":
        go = pycolmap.GlobalPipelineOptions()
        if conf["num_threads"]:
            go.num_threads = int(conf["num_threads"])
        models = pycolmap.global_mapping(db, folder, out, options=go)
    else:
        d = pycolmap.Database.open(db)
        n = d.num_images()
        d.close()
        logger.info("SfM: incremental mapping of %d photos", n)
        with tqdm(total=n, desc="mapping", unit="view", disable=None) as bar:
            def placed(k: int = 1) -> None:
                bar.update(min(k, n - bar.n))
            models = pycolmap.incremental_mapping(db, folder, out, options=_mapper_options(conf),
                                                  initial_image_pair_callback=lambda: placed(2),
                                                  next_image_callback=placed)
    return max(models.values(), key=lambda r: (r.num_reg_images(), r.num_points3D())) if models else None


def _figures(rec: pycolmap.Reconstruction | None) -> dict:
    return {"registered": rec.num_reg_images() if rec else 0, "points": rec.num_points3D() if rec else 0,
            "mean_reprojection_error": rec.compute_mean_reprojection_error() if rec else None}


def run_sfm(conf: dict, images: Path, names: list[str], infos: dict, out: Path,
            models: dict | None = None) -> dict:
    """Run SfM on ``names`` (relative to ``images``; ``infos`` from :func:`list_images`) and
    write ``out/database.db``, the kept model to ``out/sparse/`` and, where photos needed
    upright/decoded copies, ``out/images/`` (what every later stage must read). Returns a
    record of what was tried and how it went; ``models``, when given, receives each
    attempt's model (label -> Reconstruction or None, before the last views and the
    refinement; for benchmarks). Raises InputError (nothing kept) when fewer than
    ``min_registered`` views register."""
    method = conf["features"]
    if method not in FEATURES:
        raise InputError(f"--features must be one of {', '.join(FEATURES)}, got {method!r}")
    learned = conf["learned_features"]
    if learned not in ("aliked", "disk", "xfeat"):
        raise InputError(f"--learned-features must be aliked, disk or xfeat, got {learned!r}")
    pycolmap.set_random_seed(int(conf["seed"]))  # RANSAC and mapper draws: same photos, same model
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    folder, names, infos = photos.prepare(images, names, infos, out / "images", int(conf["max_photo_size"]))
    mode = _camera_mode(conf, {n: i.size for n, i in infos.items()})
    template = out / "images.db"
    cameras = _import(conf, template, folder, infos, mode)
    prepare_s = time.perf_counter() - t0
    need = conf["min_registered_fraction"] * len(names)
    plan = {"sift": ["sift"], "auto": ["sift", learned, "union"], "union": ["sift", learned, "union"]}.get(method, [method])
    attempts, kept = [], models
    models, lasts = {}, {}
    for label in plan:
        if method == "auto" and label != "sift" and models["sift"] is not None \
                and models["sift"].num_reg_images() >= need:
            break
        if label == learned and method == "auto":
            logger.warning("SIFT registered %d/%d views (< %.0f %%): trying %s features and the union",
                           models["sift"].num_reg_images() if models["sift"] else 0, len(names),
                           100 * conf["min_registered_fraction"], learned)
        work = out / label
        shutil.rmtree(work, ignore_errors=True)
        work.mkdir(parents=True)
        db = work / "database.db"
        t = time.perf_counter()
        if label == "union":
            times = _union(conf, learned, out / "sift" / "database.db", out / learned / "database.db", db)
        else:
            shutil.copy(template, db)
            times = _learned(conf, label, db, folder, names) if label != "sift" else _sift(conf, db, folder, names)
        times["features_s"] = time.perf_counter() - t
        t = time.perf_counter()
        models[label] = _map(conf, db, folder, work / "models")
        if kept is not None:
            kept[label] = pycolmap.Reconstruction(models[label]) if models[label] else None
        times["map_s"] = time.perf_counter() - t
        mapped = models[label].num_reg_images() if models[label] else 0
        if conf["retry"] and models[label] is not None:
            models[label], lasts[label] = _last_views(conf, models[label], db, folder, names, work)
        attempts.append({"settings": label, "mapped": mapped, **_figures(models[label]), **times})
        logger.info("SfM with %s: %d/%d views registered (%d by the mapper)", label, attempts[-1]["registered"],
                    len(names), mapped)
    label = choose(attempts, models, conf["max_disagreement_deg"], {a["settings"]: out / a["settings"] / "database.db"
                                                                   for a in attempts})
    rec = models[label]
    n_best = rec.num_reg_images() if rec else 0
    if rec is None or n_best < conf["min_registered"]:
        raise InputError(f"{images}: only {n_best} of {len(names)} views registered (need "
                         f"{conf['min_registered']}); do the photos overlap?")
    db = out / label / "database.db"
    last = lasts.get(label, {})
    t = time.perf_counter()
    rec, rounds = refine(rec, conf)
    if rounds:
        logger.info("SfM refinement: %d round(s) dropped %d of %d observations (last threshold %.2f px); "
                    "mean reprojection error %.3f px", len(rounds), sum(r["dropped_observations"] for r in rounds),
                    rounds[0]["observations"], rounds[-1]["threshold_px"], rounds[-1]["mean_reprojection_error"])
    refine_s = time.perf_counter() - t
    registered = {img.name for img in rec.images.values() if img.has_pose}
    unregistered = [n for n in names if n not in registered]
    why = why_out(db, registered, unregistered, last.get("rejected", {}))
    (out / "sparse").mkdir(parents=True, exist_ok=True)
    rec.write(str(out / "sparse"))
    db.rename(out / "database.db")
    for p in [out / a["settings"] for a in attempts] + [template]:
        shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
    for n in unregistered:
        logger.warning("%s did not register: %s", n, why[n]["why"])
    return {"camera_mode": mode, "cameras": cameras, "features": method, "chosen": label, "attempts": attempts,
            "last_views": last, "refinement": {"rounds": rounds, "refine_s": refine_s}, "prepare_s": prepare_s,
            "images_folder": "images" if folder != images else None,
            "num_images": len(names), "registered": len(registered), "unregistered": unregistered,
            "unregistered_why": why}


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
