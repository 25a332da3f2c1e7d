"""Features and verified matches of one SfM attempt into its COLMAP database: pycolmap's
SIFT (:func:`sift`), a learned method (:func:`learned`) or the union of both (:func:`union`)."""
from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
import pycolmap
from tqdm import tqdm

from ... import logger
from ..config import ReconstructConfig


def _verify_options() -> pycolmap.TwoViewGeometryOptions:
    vo = pycolmap.TwoViewGeometryOptions()
    vo.compute_relative_pose = True  # the relative rotations check_new_views compares against
    return vo


def _chunks(items: list, size: int) -> list[list]:
    return [items[i:i + size] for i in range(0, len(items), size)]


def sift(cfg: ReconstructConfig, db: Path, folder: Path, names: list[str], mask_dir: Path | None = None) -> dict:
    """SIFT features of ``names`` and their matches into ``db``, verified. Exhaustive
    matching pairs every photo with every other while there are at most
    ``sift_exhaustive_max_pairs`` pairs, else each photo with its ``num_retrieval`` most similar
    ones (:func:`.pairs.select`): matching is quadratic in the photos. Extraction and
    matching run in chunks that a progress bar counts. Returns timings and the pairs record."""
    eo = pycolmap.FeatureExtractionOptions()
    eo.max_image_size = cfg.max_image_size
    eo.sift.max_num_features = cfg.max_num_features
    if cfg.num_threads:
        eo.num_threads = cfg.num_threads
    ro = pycolmap.ImageReaderOptions()
    ro.camera_model = cfg.camera_model
    if mask_dir is not None:
        ro.mask_path = str(Path(mask_dir).resolve())
    t = time.perf_counter()
    logger.info("SfM: SIFT features of %d photos (at most %d px, %d features)", len(names),
                eo.max_image_size, eo.sift.max_num_features)
    step = max(4, cfg.threads)
    with tqdm(total=len(names), desc="SIFT features", unit="photo", disable=None) as bar:
        for chunk in _chunks(names, step):
            pycolmap.extract_features(db, folder, image_names=chunk, reader_options=ro, extraction_options=eo,
                                      device=pycolmap.Device.cpu)
            bar.update(len(chunk))
    extract_s = time.perf_counter() - t
    mo = pycolmap.FeatureMatchingOptions()
    mo.skip_geometric_verification = True  # matching.verify does it, faster
    if cfg.num_threads:
        mo.num_threads = cfg.num_threads
    t = time.perf_counter()
    if cfg.matcher == "sequential":
        po = pycolmap.SequentialPairingOptions()
        po.overlap = cfg.sequential_overlap
        po.quadratic_overlap = False  # COLMAP's default pairs i+1, i+2, i+4, ... instead of the neighbours
        pycolmap.match_sequential(db, matching_options=mo, pairing_options=po, device=pycolmap.Device.cpu)
        pair_rec = {"mode": "sequential"}
    else:
        from . import pairs
        pair_list, pair_rec = pairs.select(folder, names, cfg.num_retrieval, 0,
                                           cfg.sift_exhaustive_max_pairs)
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


def learned(cfg: ReconstructConfig, method: str, db: Path, folder: Path, names: list[str],
             mask_dir: Path | None = None) -> dict:
    """Learned features and matches of ``names`` into ``db``, verified. Returns timings and pairs."""
    from . import features, matching, pairs
    t = time.perf_counter()
    feats = features.extract(method, cfg.feature_conf.get(method), folder, names, mask_dir)
    t_feat = time.perf_counter() - t
    pair_list, pair_rec = pairs.select(folder, names, cfg.num_retrieval,
                                       cfg.sequential_overlap if cfg.matcher == "sequential" else 0,
                                       cfg.exhaustive_max_pairs)
    t = time.perf_counter()
    raw = matching.match_pairs(method, cfg.matcher_conf.get(method), feats, pair_list)
    t_match = time.perf_counter() - t
    d = pycolmap.Database.open(db)
    features.write_keypoints(d, feats)
    matching.write_matches(d, raw)
    d.close()
    matching.verify(db, list(raw), _verify_options())
    return {"extract_s": t_feat, "match_s": t_match, "pairs": pair_rec}


def union(sift_db: Path, learned_db: Path, db: Path) -> dict:
    """SIFT's and a learned method's verified matches, learned keypoints appended after SIFT's,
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
