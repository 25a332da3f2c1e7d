"""Structure from motion with pycolmap: features, matching, mapping, the last views, refinement.

1. Photos are listed with their EXIF (:mod:`.images`); those that need it get upright /
   decoded / smaller copies, and are imported into the COLMAP database with one camera
   per (EXIF make, model, 35 mm focal, size) and the EXIF focal length as the prior.
2. Features (``features``): ``sift`` (pycolmap's SIFT, exhaustive matching -- every pair,
   or above ``sift_exhaustive_max_pairs`` each photo's ``num_retrieval`` most similar ones,
   :func:`.pairs.select` -- or sequential), a learned method (:mod:`.features`,
   :mod:`.matching`, pairs from :mod:`.pairs`), ``union`` (the verified matches of SIFT and the learned method
   re-verified together) or ``auto``: SIFT first, and only when fewer than
   ``min_registered_fraction`` of the views register, the learned method and the union
   on the same images; the model that registers the most views is kept, unless its
   rotations disagree with SIFT's or with its own verified pairs (:func:`choose`).
3. The last views (``retry``), after each attempt's mapping and a refinement of its
   model: photos still out are placed one at a time along a verified pair with a
   registered photo (:func:`.chain.chain_views`: photos far apart share too few 3D
   points for an absolute pose), then registered with relaxed absolute-pose
   thresholds; each such pose is kept only if it passes
   :func:`.register.check_new_views` (relaxed thresholds also admit wrong poses).
   Once any is in, all views and points are adjusted together and the new
   views checked again (:func:`adjust_last_views`).
4. Refinement (:func:`.refine.refine`): observations far out in the reprojection-error tail are
   dropped and global bundle adjustment re-run, a few rounds; the principal point and a
   lens distortion the photos do not have are decided there. Mapping itself keeps
   COLMAP's loose 4 px filter, which registers more views.
"""
from __future__ import annotations

import shutil
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap
from tqdm import tqdm

from ... import logger
from ...core.errors import InputError
from .. import images as photos
from ..config import ReconstructConfig
from ..images import list_images  # noqa: F401 (listing the photos is part of the SfM API)
from . import database
from .refine import refine
from .lastviews.chain import chain_views
from .lastviews.register import adjust_last_views, last_views, why_out
from .lastviews.verified import choose

# Mapper thresholds for registering the last views, looser than pycolmap's (init 100
# inliers, 16 deg; abs-pose 30 inliers, ratio 0.25; 15 matches); looser still registers
# wrong poses that the checks must then reject.
RELAXED_MAPPER = {
    "init_min_num_inliers": 50,
    "init_min_tri_angle": 8.0,
    "abs_pose_min_num_inliers": 15,
    "abs_pose_min_inlier_ratio": 0.15,
    "min_num_matches": 10,
}


def _camera_mode(cfg: ReconstructConfig, sizes: dict[str, tuple[int, int]]) -> str:
    """"folder", "image" or "exif" (one camera per make, model, focal and size)."""
    if cfg.camera_per_folder:
        return "folder"
    if not cfg.single_camera:
        return "image"
    distinct = Counter(sizes.values())
    if len(distinct) > 1:
        desc = ", ".join(f"{w}x{h} ({n})" for (w, h), n in distinct.most_common())
        logger.warning("mixed image sizes %s: one camera per size (and EXIF make, model, focal)", desc)
    return "exif"


def _import(cfg: ReconstructConfig, db_path: Path, folder: Path, infos: dict[str, photos.PhotoInfo],
            mode: str) -> list[dict]:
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
        ro.camera_model = cfg.camera_model
        if focal:
            w, h = infos[names[0]].size
            ro.camera_params = pycolmap.Camera.create_from_model_name(1, cfg.camera_model, focal, w, h) \
                .params_to_string()
        pycolmap.import_images(db_path, folder, pycolmap.CameraMode.SINGLE, image_names=names, options=ro)
        cams.append({"images": len(names), "size": list(infos[names[0]].size), "focal_prior_px": focal,
                     "make": infos[names[0]].make, "model": infos[names[0]].model})
    return cams


def _mapper_options(cfg: ReconstructConfig, relaxed: bool = False) -> pycolmap.IncrementalPipelineOptions:
    op = pycolmap.IncrementalPipelineOptions()
    op.ba_refine_principal_point = cfg.principal_point == "refine"
    op.random_seed = cfg.seed
    if cfg.num_threads:
        op.num_threads = cfg.num_threads
    if relaxed:
        # chain_views places the photos that share too few 3D points, with checks; COLMAP's
        # structure-less fallback can take minutes per photo on dense (union) matches
        op.structure_less_registration_fallback = False
        op.min_num_matches = RELAXED_MAPPER["min_num_matches"]
        m = op.mapper
        for key in ("init_min_num_inliers", "init_min_tri_angle", "abs_pose_min_num_inliers",
                    "abs_pose_min_inlier_ratio"):
            setattr(m, key, type(getattr(m, key))(RELAXED_MAPPER[key]))
        op.mapper = m
    return op


def _last_views(cfg: ReconstructConfig, rec: pycolmap.Reconstruction, db: Path, folder: Path, names: list[str],
                work: Path) -> tuple[pycolmap.Reconstruction, dict]:
    """The views the mapper left out: along verified pairs first (their poses come out
    closer than the relaxed mapper's), then the relaxed mapper for the rest. The model is
    refined first: the new poses are checked against it, and a mapped model can be bent
    by a false lens distortion that refinement removes."""
    if rec.num_reg_images() < len(names):
        rec, _ = refine(rec, cfg)
    rec, chain = chain_views(rec, db, folder, work / "chain")
    rec, last = last_views(cfg, rec, db, folder, names, work / "last_views", _mapper_options(cfg, relaxed=True))
    if chain:
        last["chain"] = chain
        last["rejected"] = {**chain["rejected"], **last.get("rejected", {})}
    added = list(chain.get("kept", {})) + list(last.get("kept", []))
    if added:
        rec, dropped = adjust_last_views(rec, cfg, db, added)
        last["after_global_ba"] = {"checked": added, "dropped": dropped}
        last["rejected"] = {**last.get("rejected", {}), **dropped}
    return rec, last


def _map(cfg: ReconstructConfig, db: Path, folder: Path, out: Path) -> pycolmap.Reconstruction | None:
    out.mkdir(parents=True, exist_ok=True)
    if cfg.mapper == "global":
        go = pycolmap.GlobalPipelineOptions()
        if cfg.num_threads:
            go.num_threads = cfg.num_threads
        models = pycolmap.global_mapping(db, folder, out, options=go)
    else:
        d = pycolmap.Database.open(db)
        n = d.num_images()
        d.close()
        logger.info("SfM: incremental mapping of %d photos", n)
        with tqdm(total=n, desc="mapping", unit="view", disable=None) as bar:
            def placed(k: int = 1) -> None:
                bar.update(min(k, n - bar.n))
            models = pycolmap.incremental_mapping(db, folder, out, options=_mapper_options(cfg),
                                                  initial_image_pair_callback=lambda: placed(2),
                                                  next_image_callback=placed)
    return max(models.values(), key=lambda r: (r.num_reg_images(), r.num_points3D())) if models else None


def _figures(rec: pycolmap.Reconstruction | None) -> dict:
    return {"registered": rec.num_reg_images() if rec else 0, "points": rec.num_points3D() if rec else 0,
            "mean_reprojection_error": rec.compute_mean_reprojection_error() if rec else None}


@dataclass(frozen=True)
class _Job:
    """What every SfM attempt works on: the photos it reads (``folder``, ``names``), the
    database ``template`` holding their cameras, the scratch folder ``out`` and the
    keypoint masks (``mask_dir``, None: all keypoints)."""
    folder: Path
    names: list[str]
    out: Path
    template: Path
    mask_dir: Path | None

    def db(self, label: str) -> Path:
        """The database of attempt ``label`` (sift, a learned method, union)."""
        return self.out / label / "database.db"


def run_sfm(cfg: ReconstructConfig, images: Path, names: list[str], infos: dict, out: Path,
            mask_dir: Path | None = None) -> dict:
    """Run SfM on ``names`` (relative to ``images``; ``infos`` from :func:`list_images`,
    keypoint masks ``<mask_dir>/<name>.png`` where given) and write ``out/database.db``,
    the kept model to ``out/sparse/`` and, where photos needed upright/decoded copies,
    ``out/images/`` (what every later stage must read). Returns a record of what was
    tried and how it went. Raises InputError (nothing kept) when fewer than
    ``min_registered`` views register."""
    pycolmap.set_random_seed(cfg.seed)  # RANSAC and mapper draws: same photos, same model
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    folder, names, infos = photos.prepare(images, names, infos, out / "images", cfg.max_photo_size)
    mode = _camera_mode(cfg, {n: i.size for n, i in infos.items()})
    job = _Job(folder, names, out, out / "images.db", Path(mask_dir) if mask_dir else None)
    cameras = _import(cfg, job.template, folder, infos, mode)
    prepare_s = time.perf_counter() - t0
    attempts, models, lasts = _attempts(cfg, job)
    label = choose(attempts, models, cfg.max_disagreement_deg,
                   {a["settings"]: job.db(a["settings"]) for a in attempts})
    rec = models[label]
    n_best = rec.num_reg_images() if rec else 0
    if rec is None or n_best < cfg.min_registered:
        raise InputError(f"{images}: only {n_best} of {len(names)} views registered (need "
                         f"{cfg.min_registered}); do the photos overlap?")
    record = _finish(cfg, job, label, rec, lasts.get(label, {}), attempts)
    return {"camera_mode": mode, "cameras": cameras, "features": cfg.features, "chosen": label,
            "attempts": attempts, "prepare_s": prepare_s, "images_folder": "images" if folder != images else None,
            "num_images": len(names), **record}


def _attempts(cfg: ReconstructConfig, job: _Job) -> tuple[list[dict], dict, dict]:
    """Each attempt of ``features`` (auto: SIFT, and the learned method and the union only
    where SIFT registered too few): their records, models and last-view records by label."""
    method, learned = cfg.features, cfg.learned_features
    plan = {"sift": ["sift"], "auto": ["sift", learned, "union"], "union": ["sift", learned, "union"]}.get(
        method, [method])
    need = cfg.min_registered_fraction * len(job.names)
    attempts, models, lasts = [], {}, {}
    for label in plan:
        if method == "auto" and label != "sift":
            sift = models["sift"]
            if sift is not None and sift.num_reg_images() >= need:
                break
            if label == learned:
                logger.warning("SIFT registered %d/%d views (< %.0f %%): trying %s features and the union",
                               sift.num_reg_images() if sift else 0, len(job.names),
                               100 * cfg.min_registered_fraction, learned)
        models[label], lasts[label], attempt = _attempt(cfg, job, label)
        attempts.append(attempt)
    return attempts, models, lasts


def _attempt(cfg: ReconstructConfig, job: _Job, label: str) -> tuple[pycolmap.Reconstruction | None, dict, dict]:
    """One attempt (``label``: sift, a learned method or union) in ``job.out/<label>/``:
    features, matches, mapping and the last views. Returns its model, last-view record
    and attempt record."""
    work = job.out / label
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    db = job.db(label)
    t = time.perf_counter()
    if label == "union":
        learned = cfg.learned_features
        times = database.union(job.db("sift"), job.db(learned), db)
    else:
        shutil.copy(job.template, db)
        args = (db, job.folder, job.names, job.mask_dir)
        times = database.sift(cfg, *args) if label == "sift" else database.learned(cfg, label, *args)
    times["features_s"] = time.perf_counter() - t
    t = time.perf_counter()
    rec = _map(cfg, db, job.folder, work / "models")
    times["map_s"] = time.perf_counter() - t
    mapped = rec.num_reg_images() if rec else 0
    last = {}
    if cfg.retry and rec is not None:
        rec, last = _last_views(cfg, rec, db, job.folder, job.names, work)
    attempt = {"settings": label, "mapped": mapped, **_figures(rec), **times}
    logger.info("SfM with %s: %d/%d views registered (%d by the mapper)", label, attempt["registered"],
                len(job.names), mapped)
    return rec, last, attempt


def _finish(cfg: ReconstructConfig, job: _Job, label: str, rec: pycolmap.Reconstruction, last: dict,
            attempts: list[dict]) -> dict:
    """Refine the kept model, write it and its database into ``job.out``, drop the
    attempts' scratch; the record of the refinement and of the photos that stayed out."""
    t = time.perf_counter()
    rec, rounds = refine(rec, cfg)
    if rounds:
        logger.info("SfM refinement: %d round(s) dropped %d of %d observations (last threshold %.2f px); "
                    "mean reprojection error %.3f px", len(rounds), sum(r["dropped_observations"] for r in rounds),
                    rounds[0]["observations"], rounds[-1]["threshold_px"], rounds[-1]["mean_reprojection_error"])
    refine_s = time.perf_counter() - t
    db = job.db(label)
    registered = {img.name for img in rec.images.values() if img.has_pose}
    unregistered = [n for n in job.names if n not in registered]
    why = why_out(db, registered, unregistered, last.get("rejected", {}))
    (job.out / "sparse").mkdir(parents=True, exist_ok=True)
    rec.write(str(job.out / "sparse"))
    db.rename(job.out / "database.db")
    for p in [job.out / a["settings"] for a in attempts] + [job.template]:
        shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
    for n in unregistered:
        logger.warning("%s did not register: %s", n, why[n]["why"])
    return {"last_views": last, "refinement": {"rounds": rounds, "refine_s": refine_s},
            "registered": len(registered), "unregistered": unregistered, "unregistered_why": why}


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
