"""``heritage3d reconstruct``: photos -> calibrated cameras -> filtered per-view depth maps.

Stages (each skipped when already complete in the workspace; ``overwrite`` redoes all):

1. ``sfm``: EXIF-aware photo import, SIFT and/or learned features, matching,
   incremental/global mapping, checked relaxed registration of the last views,
   trim-and-adjust refinement of the kept model (:mod:`.sfm`).
2. ``undistort``: pycolmap.undistort_images into ``dense/`` (:mod:`.undistort`).
3. ``dense``: CPU (or CUDA) coarse-to-fine plane-sweep stereo per view (:mod:`.mvs`),
   raw maps ``dense/stereo/depth_maps/<name>.photometric.bin`` (resumable per view).
4. ``filter``: geometric consistency + cleanup (:mod:`.filter`) ->
   ``<name>.geometric.bin`` depth, normal and consistency maps.
5. ``report``: ``report/sfm.json`` and PNG plots (:mod:`.report`).

Workspace (fixed names)::

    WS/database.db                      COLMAP database
    WS/sparse/                          COLMAP binary model (largest), original cameras
    WS/images/                          only where photos needed upright/decoded/smaller copies
    WS/dense/images/, WS/dense/sparse/  undistorted images, PINHOLE model
    WS/dense/stereo/depth_maps/<name>.geometric.bin        float32 z-depth, 0 = invalid
    WS/dense/stereo/normal_maps/<name>.geometric.bin       (H, W, 3) unit normals, camera frame
    WS/dense/stereo/consistency_maps/<name>.geometric.bin  float32 confirming-view count
    WS/report/stages.json, sfm.json, sfm_views.png, depth_coverage.png

All arrays are in COLMAP's dense array format (``colmap_io.write_array``).
"""
from __future__ import annotations

import contextlib
import os
import shutil
import time
from pathlib import Path

import numpy as np

from .. import logger
from ..core.errors import InputError
from ..core.io import read_json, write_json
from .config import ReconstructConfig

STAGES = ("sfm", "undistort", "dense", "filter", "report")

default_conf = ReconstructConfig.defaults()  # derived, for reading only (options: config.py)
MIN_PLANES = 16  # coarse planes of a sweep bounded to the statue, at least


def _state_path(ws: Path) -> Path:
    return ws / "report" / "stages.json"


def _outputs(ws: Path, stage: str) -> list[Path]:
    return {"sfm": [ws / "database.db", ws / "sparse", ws / "images"], "undistort": [ws / "dense"],
            "report": [ws / "report" / "sfm.json", ws / "report" / "sfm_views.png",
                       ws / "report" / "depth_coverage.png"]}.get(stage, [])


def _remove(paths: list[Path]) -> None:
    for p in paths:
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()


@contextlib.contextmanager
def _quiet_pycolmap():
    """pycolmap logs every image at INFO through glog; keep it to warnings unless -vv."""
    import logging

    import pycolmap
    old = pycolmap.logging.minloglevel
    if logger.getEffectiveLevel() > logging.DEBUG:
        pycolmap.logging.minloglevel = 1
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = old


def _device(conf: dict) -> str:
    import torch
    dev = conf["device"]
    if dev == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if dev == "cuda" and not torch.cuda.is_available():
        raise InputError("--device cuda: torch sees no CUDA device")
    if dev not in ("cpu", "cuda"):
        raise InputError(f"--device must be cpu, cuda or auto, got {dev!r}")
    return dev


def _check_conf(conf: dict) -> None:
    """What the typed config cannot know: whether this pycolmap can run PatchMatch."""
    if conf["stereo"] == "colmap":
        import pycolmap
        if not pycolmap.has_cuda:
            raise InputError("--stereo colmap needs a CUDA build of pycolmap (this one has none); use --stereo cpu")


def _plan(conf: dict, ws: Path) -> dict[str, dict]:
    """Per registered view: sweep neighbours, filter neighbours, depth range and image
    windows (None: the whole image), from the sparse model; unless ``whole_scene``, the
    windows and range are bounded by the statue's region (:mod:`.region`)."""
    import pycolmap

    from ..core.colmap_io import read_views
    from .dense.mvs import select_neighbors
    from .dense.region import find_region, view_bounds
    from .sfm.mapper import sparse_depth_ranges
    rec = pycolmap.Reconstruction(str(ws / "dense" / "sparse"))
    n_filter = max(int(conf["filter_neighbors"]), int(conf["num_neighbors"]))
    nbs = select_neighbors(rec, n_filter)
    ranges = sparse_depth_ranges(rec)
    names = {iid: img.name for iid, img in rec.images.items()}
    views = read_views(ws / "dense" / "sparse")
    region = None
    if not conf["whole_scene"]:
        xyz = np.array([p.xyz for p in rec.points3D.values()]).reshape(-1, 3)
        region = find_region(xyz, list(views.values()), float(conf["region_share"]))
        if region is None:
            logger.warning("dense: too few sparse points near where the cameras look to bound the statue; "
                           "whole frames are swept")
        else:
            logger.info("dense: statue region r=%.3g, height %.3g, from %d sparse points", region["radius"],
                        region["top"] - region["bottom"], region["points"])
    plan = {}
    for iid, near_far in ranges.items():
        ids = nbs.get(iid, [])
        windows, near, far = None, near_far[0], near_far[1]
        planes = int(conf["num_planes"])
        if region is not None:
            windows, near, far = view_bounds(region, views[names[iid]], near, far)
            # the whole-frame sweep's plane step over the narrower range: the statue's depths are sampled alike
            share = (1 / near - 1 / far) / (1 / near_far[0] - 1 / near_far[1])
            planes = int(np.clip(np.ceil(planes * share), min(MIN_PLANES, planes), planes))
        plan[names[iid]] = {"neighbors": [names[j] for j in ids[:int(conf["num_neighbors"])]],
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


def main(conf: dict | None, images: Path, workspace: Path, overwrite: bool = False) -> Path:
    """Reconstruct the photos in ``images`` into the workspace ``workspace`` (layout in the
    module docstring) and return the workspace. Completed stages are skipped unless
    ``overwrite``."""
    conf = ReconstructConfig.resolve(conf)
    images, ws = Path(images), Path(workspace)
    logger.info("reconstruct %s -> %s conf %s", images, ws, conf)
    _check_conf(conf)
    threads = int(conf["num_threads"]) or os.cpu_count() or 1
    import cv2
    import torch
    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)

    state = {} if overwrite or not _state_path(ws).exists() else read_json(_state_path(ws))
    listing = None
    if "sfm" not in state:  # check the input before anything in the workspace changes
        from .images import list_images
        listing = list_images(images, conf["mask_dir"])
    if overwrite:
        for stage in STAGES:
            _remove(_outputs(ws, stage))
        _remove([_state_path(ws)])
    todo = [s for s in STAGES if s not in state]
    if not todo:
        logger.info("%s: all stages complete (use overwrite to redo)", ws)
        return ws
    # a stage that is redone invalidates the ones after it
    for stage in todo:
        if stage != "dense":  # raw depth maps are resumable view by view
            _remove(_outputs(ws, stage))
        state.pop(stage, None)
    created = not ws.exists()
    try:
        with _quiet_pycolmap():
            _run(conf, images, ws, state, todo, listing)
    except BaseException:
        if created and "sfm" not in state:
            shutil.rmtree(ws, ignore_errors=True)  # nothing complete: leave no workspace behind
        raise
    return ws


def _run(conf: dict, images: Path, ws: Path, state: dict, todo: list[str], listing) -> None:
    plan = None

    def done(stage: str, t0: float, **extra) -> None:
        state[stage] = {"seconds": round(time.perf_counter() - t0, 2), **extra}
        write_json(_state_path(ws), state)
        logger.info("stage %s done in %.1f s", stage, state[stage]["seconds"])

    if "sfm" in todo:
        from .sfm.mapper import run_sfm
        t0 = time.perf_counter()
        names, sizes = listing
        ws.mkdir(parents=True, exist_ok=True)
        tmp = ws / ".sfm.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            record = run_sfm(conf, images, names, sizes, tmp)
            (tmp / "database.db").rename(ws / "database.db")
            (tmp / "sparse").rename(ws / "sparse")
            if (tmp / "images").exists():  # upright/decoded photo copies (sfm.run_sfm)
                (tmp / "images").rename(ws / "images")
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        done("sfm", t0, record=record)

    if "undistort" in todo:
        from .dense.undistort import undistort
        t0 = time.perf_counter()
        tmp = ws / ".dense.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            photos = ws / "images" if (ws / "images").is_dir() else images  # upright copies, where made
            undistort(ws / "sparse", photos, tmp, conf["dense_max_size"], int(conf["num_threads"]) or -1)
            tmp.rename(ws / "dense")
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        done("undistort", t0)

    if "dense" in todo:
        t0 = time.perf_counter()
        plan = _plan(conf, ws)
        if conf["stereo"] == "colmap":
            _colmap_stereo(conf, ws / "dense")
        else:
            from .dense.mvs import run_dense
            device = _device(conf)
            logger.info("dense: plane sweep on %s, %d views", device, len(plan))
            run_dense(conf, ws / "dense", plan, device)
        done("dense", t0)

    if "filter" in todo:
        from .dense.filter import run_filter
        t0 = time.perf_counter()
        plan = plan or _plan(conf, ws)
        coverage = run_filter(conf, ws / "dense", plan)
        done("filter", t0, coverage=coverage)

    if "report" in todo:
        import pycolmap

        from . import report
        t0 = time.perf_counter()
        plan = plan or _plan(conf, ws)
        rec = pycolmap.Reconstruction(str(ws / "sparse"))
        times = {s: state[s]["seconds"] for s in STAGES if s in state}
        rep = report.build(rec, state["sfm"]["record"], state["filter"]["coverage"],
                           {n: p["neighbors"] for n, p in plan.items()}, times)
        report.write(rep, ws / "report")
        done("report", t0)


def _colmap_stereo(conf: dict, dense: Path) -> None:
    """COLMAP's PatchMatch (CUDA builds of pycolmap only), photometric maps only: the
    consistency filter of this package then runs on them like on the CPU maps."""
    import pycolmap
    opts = pycolmap.PatchMatchOptions()
    opts.max_image_size = int(conf["dense_max_size"])
    opts.geom_consistency = False
    pycolmap.patch_match_stereo(dense, options=opts)
