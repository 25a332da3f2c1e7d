"""The reconstruct stage's typed config: SfM, dense stereo and filtering options."""
from __future__ import annotations

import os
from typing import Literal

from ..core.config import Config, setting
from ..core.errors import InputError


class ReconstructConfig(Config, name="reconstruct"):
    """Options of ``heritage3d reconstruct`` (the first stage of ``run``)."""

    # --- photos and masks ---
    max_size: int = setting(1600, "Longest image side in px for SIFT and dense stereo both (what max_image_size "
                                  "and dense_max_size take unless given).", rerun=False)
    max_photo_size: int = setting(4000, "Photos with a longer side get a downscaled copy (bounds the memory of "
                                        "12-48 MP phone photos).")
    mask_dir: str | None = setting(None, "Keypoint masks: <mask-dir>/<image name>.png, 0 = ignore.")
    mask_background: bool = setting(
        False, "Drop keypoints off the statue: masks made from --masks (a segment folder, label maps or binary "
               "masks), dilated by --mask-margin, written to WS/keypoint_masks/.", cli="flag")
    masks: str | None = setting(None, "Statue masks for --mask-background (default WS/segments).")
    mask_margin: int | None = setting(None, "Dilation of the statue mask in px (default 20 % of the image's "
                                            "longer side).")
    # --- SfM (pycolmap; features and matching: docs/features.md) ---
    features: Literal["sift", "aliked", "disk", "xfeat", "union", "auto"] = setting(
        "auto", "sift, aliked, disk, xfeat, union, or auto: SIFT, and only when it registers fewer than "
                "min_registered_fraction of the photos, the learned method and the union.")
    learned_features: Literal["aliked", "disk", "xfeat"] = setting(
        "aliked", "The learned method of auto/union (ALIKED gives the more accurate poses, XFeat is the fastest "
                  "on a CPU; docs/benchmarks.md).")
    feature_conf: dict = setting({}, "Per learned method, overrides of its extractor options (--config only).")
    matcher_conf: dict = setting({}, "Per learned method, overrides of its matcher options (--config only).")
    num_retrieval: int = setting(8, "Exhaustive (SIFT) and learned matching: pairs per image by global-descriptor "
                                          "retrieval...")
    exhaustive_max_pairs: int = setting(120, "... once there are more pairs than this (16 views = 120: all).")
    sift_exhaustive_max_pairs: int = setting(
        300, "SIFT: all pairs up to this many (25 photos), retrieval beyond (retrieval can pair look-alike "
             "opposite sides of a statue, so SIFT matches every pair while that is affordable).", cli=False)
    max_image_size: int | None = setting(None, "SIFT extraction: longest image side in px (default: --max-size).")
    max_num_features: int = setting(8192, "SIFT features per image (pycolmap's default; fewer give worse poses).")
    camera_model: str = setting("SIMPLE_RADIAL", "COLMAP camera model.")
    single_camera: bool = setting(True, "One camera per (EXIF make, model, focal, size); off: one per image.")
    camera_per_image: bool = setting(False, "One camera per photo (--no-single-camera).", cli="flag", rerun=False)
    camera_per_folder: bool = setting(False, "One camera per sub-folder of the photos instead.")
    principal_point: Literal["auto", "fixed", "refine"] = setting(
        "auto", "Principal point in the final bundle adjustment: auto frees it only where that clearly fits "
                "better, fixed keeps the image centre, refine always frees it (mapping too).")
    refine_factor: float = setting(3.0, "After mapping: drop observations above this x the median track error...")
    refine_max_reproj_error: float = setting(
        1.0, "... (at most this many px) and re-run global BA, a few rounds; 0 = off.")
    matcher: Literal["exhaustive", "sequential"] = setting(
        "exhaustive", "Pairs to match: exhaustive, or sequential for ordered captures (learned: + retrieval).")
    sequential_overlap: int = setting(10, "sequential: neighbours matched per image.")
    mapper: Literal["incremental", "global"] = setting("incremental", "SfM mapper.")
    retry: bool = setting(True, "Register the views still out again with relaxed thresholds, checked.")
    min_registered_fraction: float = setting(0.9, "auto: SIFT registers too few below this share of the photos.")
    min_registered: int = setting(3, "Fewer registered views is an error.")
    max_disagreement_deg: float = setting(
        5.0, "auto/union: a model with more views is kept only if its relative rotations agree with SIFT's on "
             "the views both registered (median, deg); otherwise it is a wrong model.", cli=False)
    seed: int = setting(0, "pycolmap's random seed (mapper, RANSAC, structure-less fallback).")
    # --- dense stereo ---
    stereo: Literal["cpu", "colmap"] = setting(
        "cpu", "Dense stereo: cpu plane sweep, or COLMAP PatchMatch (CUDA pycolmap only).")
    device: Literal["cpu", "cuda", "auto"] = setting("auto", "Device of the plane sweep.", rerun=False)
    whole_scene: bool = setting(False, "Dense stereo over every photo's whole frame and sparse depth range; "
                                       "off: only in the statue's region found from the sparse points and "
                                       "where the cameras look.", cli="flag")
    region_share: float = setting(0.5, "Statue region: sparse points within this x the near cameras' horizontal "
                                       "distance of the axis they look at.", cli=False)
    dense_max_size: int | None = setting(None, "Undistorted images and depth maps: longest side in px "
                                               "(default: --max-size).")
    num_neighbors: int = setting(6, "Source views per depth map (more are slower, not more accurate).",
                                 option="neighbors")
    coarse_size: int = setting(200, "Longest side of the coarsest sweep level in px.")
    num_planes: int = setting(64, "Inverse-depth planes of the coarse sweep.")
    ncc_window: int = setting(5, "NCC window side in px (every level).")
    best_k: int = setting(4, "Aggregate the best k source views per pixel.")
    refine_radius: float = setting(1.5, "Finer levels search +-radius coarse plane steps, halving per level.")
    refine_hypotheses: int = setting(7, "Per-pixel inverse depths tried per finer level, evenly over +-radius.")
    min_ncc: float = setting(0.05, "Raw depths with a lower aggregated NCC are dropped.")
    # --- filtering ---
    filter_neighbors: int = setting(10, "Views checked for geometric consistency.")
    min_consistent: int = setting(2, "Keep a depth confirmed by at least this many views.")
    max_reproj_px: float = setting(2.0, "Consistency: forward-backward reprojection error (px).")
    max_rel_depth: float = setting(0.01, "Consistency: relative depth difference.")
    flying_rel: float = setting(0.02, "Drop pixels this far (relative) off their 3x3 median.")
    speckle_size: int = setting(100, "Drop connected depth regions smaller than this (px).")
    num_threads: int = setting(0, "Threads, 0 = all cores (pycolmap, the sweep's row strips, the filter's views).",
                              rerun=False)

    def __post_init__(self):
        # the shorthands resolve into the options they stand for: the record compares those
        if self.max_image_size is None:
            self.max_image_size = self.max_size
        if self.dense_max_size is None:
            self.dense_max_size = self.max_size
        if self.camera_per_image:
            self.single_camera = False

    def check(self):
        if self.dense_max_size < 32 or self.max_image_size < 32:
            raise InputError("max_image_size and dense_max_size must be at least 32 px")
        if self.mask_background and self.mask_dir:
            raise InputError("give --mask-dir or --mask-background, not both")

    @property
    def threads(self) -> int:
        """``num_threads``, 0 resolved to the machine's cores."""
        return self.num_threads or os.cpu_count() or 1
