"""The dense steps' plan: per registered view, its sweep and filter neighbours, depth
range and image windows, from the undistorted sparse model (:func:`dense_plan`)."""
from __future__ import annotations

import numpy as np

from .. import logger
from ..core.workspace import Workspace
from .config import ReconstructConfig

MIN_PLANES = 16  # coarse planes of a sweep bounded to the statue, at least


def dense_plan(cfg: ReconstructConfig, ws: Workspace) -> dict[str, dict]:
    """Per registered view: sweep neighbours, filter neighbours, depth range and image
    windows (None: the whole image), from the sparse model; unless ``whole_scene``, the
    windows and range are bounded by the statue's region (:mod:`.dense.region`)."""
    import pycolmap

    from ..core.colmap_io import read_views
    from .dense.mvs import select_neighbors
    from .sfm.mapper import sparse_depth_ranges
    rec = pycolmap.Reconstruction(str(ws.sparse))
    nbs = select_neighbors(rec, max(cfg.filter_neighbors, cfg.num_neighbors))
    ranges = sparse_depth_ranges(rec)
    names = {iid: img.name for iid, img in rec.images.items()}
    views = read_views(ws.sparse)
    region = None if cfg.whole_scene else _region(cfg, rec, views)
    plan = {}
    for iid, near_far in ranges.items():
        ids = nbs.get(iid, [])
        windows, near, far = None, near_far[0], near_far[1]
        planes = cfg.num_planes
        if region is not None:
            from .dense.region import view_bounds
            windows, near, far = view_bounds(region, views[names[iid]], near, far)
            # the whole-frame sweep's plane step over the narrower range: the statue's depths are sampled alike
            share = (1 / near - 1 / far) / (1 / near_far[0] - 1 / near_far[1])
            planes = int(np.clip(np.ceil(planes * share), min(MIN_PLANES, planes), planes))
        plan[names[iid]] = {"neighbors": [names[j] for j in ids[:cfg.num_neighbors]],
                            "filter_neighbors": [names[j] for j in ids],
                            "near": near, "far": far, "windows": windows, "planes": planes}
    if region is not None:
        swept = [1.0 if p["windows"] is None else sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in p["windows"])
                 / (views[n].width * views[n].height) for n, p in plan.items()]
        logger.info("dense: the statue's windows hold %.0f %% of the pixels (mean over %d views)",
                    100 * np.mean(swept), len(swept))
    for iid, name in names.items():
        if iid not in ranges and rec.images[iid].has_pose:
            # an empty map keeps the workspace complete for COLMAP's fusion
            logger.warning("%s: too few sparse points for a depth range; its depth map stays empty", name)
            plan[name] = {"neighbors": [], "filter_neighbors": [], "near": 0.0, "far": 0.0, "windows": None}
    return plan


def _region(cfg: ReconstructConfig, rec, views) -> dict | None:
    """The statue's region (:func:`.dense.region.find_region`) from the sparse points, or
    None (logged) where too few lie near where the cameras look."""
    from .dense.region import find_region
    xyz = np.array([p.xyz for p in rec.points3D.values()]).reshape(-1, 3)
    region = find_region(xyz, list(views.values()), cfg.region_share)
    if region is None:
        logger.warning("dense: too few sparse points near where the cameras look to bound the statue; "
                       "whole frames are swept")
    else:
        logger.info("dense: statue region r=%.3g, height %.3g, from %d sparse points", region["radius"],
                    region["top"] - region["bottom"], region["points"])
    return region
