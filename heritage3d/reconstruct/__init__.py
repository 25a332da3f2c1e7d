"""``heritage3d reconstruct``: photos -> calibrated cameras -> filtered per-view depth maps.

Steps (each skipped when already done in the workspace with the same options and photos;
``overwrite`` redoes all):

1. ``sfm``: EXIF-aware photo import, SIFT and/or learned features, matching,
   incremental/global mapping, checked relaxed registration of the last views,
   trim-and-adjust refinement of the kept model (:mod:`.sfm.mapper`).
2. ``undistort``: pycolmap.undistort_images into ``dense/`` (:mod:`.dense.undistort`).
3. ``dense``: CPU (or CUDA) coarse-to-fine plane-sweep stereo per view (:mod:`.dense.mvs`),
   raw maps ``dense/stereo/depth_maps/<name>.photometric.bin`` (resumable per view).
4. ``filter``: geometric consistency + cleanup (:mod:`.dense.filter`) ->
   ``<name>.geometric.bin`` depth, normal and consistency maps.
5. ``report``: ``report/sfm.json`` and PNG plots (:mod:`.report`).

The rerun record (:class:`~heritage3d.core.reruns.Rerun`) is ``WS/report/stages.json``:
the options, the photos' (and masks') sha256 and the version, plus one entry per
finished step. Workspace paths: :class:`~heritage3d.core.workspace.Workspace`.
All arrays are in COLMAP's dense array format (``colmap_io.write_array``).
"""
from __future__ import annotations

import contextlib
import shutil
import time
from pathlib import Path

from .. import logger
from ..core.errors import ChangedOptions, InputError
from ..core.reruns import Rerun, files_record
from ..core.workspace import Workspace
from .config import ReconstructConfig
from .plan import dense_plan

STAGES = ("sfm", "undistort", "dense", "filter", "report")


def _outputs(ws: Workspace, stage: str) -> list[Path]:
    from .report import FILES
    return {"sfm": [ws.database, ws.sfm, ws.photo_copies], "undistort": [ws.dense],
            "report": [ws.report / f for f in FILES]}.get(stage, [])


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


def _device(cfg: ReconstructConfig) -> str:
    """The plane sweep's device (``auto``: CUDA where torch sees one)."""
    import torch
    if cfg.device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise InputError("--device cuda: torch sees no CUDA device")
    return cfg.device


def _check_runtime(cfg: ReconstructConfig) -> str:
    """What the typed config cannot know (this pycolmap's CUDA, torch's device): the device."""
    if cfg.stereo == "colmap":
        import pycolmap
        if not pycolmap.has_cuda:
            raise InputError("--stereo colmap needs a CUDA build of pycolmap (this one has none); use --stereo cpu")
    return _device(cfg)


def _mask_source(cfg: ReconstructConfig, ws: Workspace) -> Path | None:
    """The folder of masks SfM's keypoint masks come from (``mask_dir`` as they are, or
    ``mask_background``'s statue masks), None without masks."""
    if cfg.mask_dir:
        return Path(cfg.mask_dir)
    if not cfg.mask_background:
        return None
    source = Path(cfg.masks) if cfg.masks else ws.segments
    if not source.is_dir():
        raise InputError(f"{source}: no statue masks for --mask-background (run segment or give --masks)")
    return source


def _inputs(images: Path, names: list[str], masks: Path | None) -> dict:
    """The rerun record's inputs: the photos' sha256 and, with masks, those of their files."""
    out = {"photos": files_record(images, [images / n for n in names])}
    if masks is not None:
        out["masks"] = files_record(masks, [p for p in sorted(masks.rglob("*")) if p.is_file()])
    return out


def _state(rerun: Rerun, ws: Workspace, overwrite: bool) -> dict:
    """The steps already done (name -> record), after the rerun decision: ``"same"``
    keeps them, a fresh start or ``overwrite`` clears the old outputs; other options or
    photos raise :class:`~heritage3d.core.errors.ChangedOptions`."""
    saved = rerun.saved()
    outputs = [p for s in STAGES for p in _outputs(ws, s)]
    # a record with no step done is a run killed before it made anything: start afresh
    if overwrite or (saved is not None and not any(s in saved for s in STAGES)):
        _remove(outputs + [ws.reconstruct_record])
        return {}
    if saved is not None and "config" not in saved:  # steps listed by an older heritage3d, no options
        raise ChangedOptions(f"reconstruct: {ws.root} exists and no record says how it was made; "
                             "use --overwrite to recompute")
    if rerun.plan(output_exists=any(p.exists() for p in outputs)) == "run":
        return {}
    return {s: saved[s] for s in STAGES if s in saved}


def main(cfg: ReconstructConfig | dict | None, images: Path, workspace: Path | Workspace,
         overwrite: bool = False) -> Path:
    """Reconstruct the photos in ``images`` into ``workspace`` (paths: :class:`Workspace`)
    and return its root. Steps done with the same options and photos are skipped, a run
    killed midway resumes; other options or photos are refused naming them, unless
    ``overwrite``."""
    cfg = ReconstructConfig.from_dict(cfg)
    images, ws = Path(images), workspace if isinstance(workspace, Workspace) else Workspace(workspace)
    logger.info("reconstruct %s -> %s conf %s", images, ws.root, cfg.to_dict())
    if images.resolve() == ws.photo_copies.resolve():
        raise InputError(f"{images}: the workspace keeps its photo copies there; put the photos elsewhere")
    device = _check_runtime(cfg)
    import cv2
    import torch
    torch.set_num_threads(cfg.threads)
    cv2.setNumThreads(cfg.threads)

    from .images import list_images
    masks = _mask_source(cfg, ws)
    # the photos are checked and hashed before anything in the workspace changes
    names, infos = list_images(images, cfg.mask_dir)
    rerun = Rerun.of("reconstruct", ws.reconstruct_record, ws.root, cfg, _inputs(images, names, masks))
    state = _state(rerun, ws, overwrite)
    todo = [s for s in STAGES if s not in state]
    if not todo:
        logger.info("%s: all steps done with these options (use overwrite to redo)", ws.root)
        return ws.root
    for stage in todo:  # a step that is redone invalidates the ones after it
        if stage != "dense":  # raw depth maps are resumable view by view
            _remove(_outputs(ws, stage))
    created = not ws.root.exists()
    ws.report.mkdir(parents=True, exist_ok=True)
    rerun.save(**state, complete=False)
    try:
        with _quiet_pycolmap():
            _run(cfg, images, ws, Steps(rerun, state), todo, (names, infos), device)
    except BaseException:
        if created and "sfm" not in state:
            shutil.rmtree(ws.root, ignore_errors=True)  # nothing done: leave no workspace behind
        raise
    return ws.root


class Steps:
    """The finished steps, saved into the rerun record as each one ends."""

    def __init__(self, rerun: Rerun, state: dict):
        self.rerun, self.state = rerun, state

    def __contains__(self, stage: str) -> bool:
        return stage in self.state

    def __getitem__(self, stage: str) -> dict:
        return self.state[stage]

    def done(self, stage: str, t0: float, **extra) -> None:
        self.state[stage] = {"seconds": round(time.perf_counter() - t0, 2), **extra}
        self.rerun.save(**self.state, complete=all(s in self.state for s in STAGES))
        logger.info("step %s done in %.1f s", stage, self.state[stage]["seconds"])


def _run(cfg: ReconstructConfig, images: Path, ws: Workspace, steps: Steps, todo: list[str], listing,
         device: str) -> None:
    plan = None
    if "sfm" in todo:
        _sfm(cfg, images, ws, steps, listing)
    if "undistort" in todo:
        from .dense.undistort import undistort
        t0 = time.perf_counter()
        shutil.rmtree(ws.dense_work, ignore_errors=True)
        try:
            photos = ws.photo_copies if ws.photo_copies.is_dir() else images  # upright copies, where made
            undistort(ws.sfm, photos, ws.dense_work, cfg.dense_max_size, cfg.num_threads or -1)
            ws.dense_work.rename(ws.dense)
        finally:
            shutil.rmtree(ws.dense_work, ignore_errors=True)
        steps.done("undistort", t0)
    if "dense" in todo:
        t0 = time.perf_counter()
        plan = dense_plan(cfg, ws)
        if cfg.stereo == "colmap":
            _colmap_stereo(cfg, ws.dense)
        else:
            from .dense.mvs import run_dense
            logger.info("dense: plane sweep on %s, %d views", device, len(plan))
            run_dense(cfg, ws, plan, device)
        steps.done("dense", t0)
    if "filter" in todo:
        from .dense.filter import run_filter
        t0 = time.perf_counter()
        plan = plan or dense_plan(cfg, ws)
        steps.done("filter", t0, coverage=run_filter(cfg, ws, plan))
    if "report" in todo:
        _report(ws, steps, plan or dense_plan(cfg, ws))


def _sfm(cfg: ReconstructConfig, images: Path, ws: Workspace, steps: Steps, listing) -> None:
    """SfM into a scratch folder, renamed into place when done (a kill leaves no half model)."""
    from .sfm.mapper import run_sfm
    t0 = time.perf_counter()
    names, infos = listing
    mask_dir = _mask_source(cfg, ws)
    if cfg.mask_background:  # the statue masks, turned into keypoint masks
        from ..capture.masks import statue_masks
        mask_dir = statue_masks(mask_dir, ws.keypoint_masks, cfg.mask_margin, images=images, overwrite=True)
    tmp = ws.sfm_work
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        record = run_sfm(cfg, images, names, infos, tmp, mask_dir)
        (tmp / "database.db").rename(ws.database)
        (tmp / "sparse").rename(ws.sfm)
        if (tmp / "images").exists():  # upright/decoded photo copies (mapper.run_sfm)
            (tmp / "images").rename(ws.photo_copies)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    steps.done("sfm", t0, record=record)


def _report(ws: Workspace, steps: Steps, plan: dict) -> None:
    import pycolmap

    from . import report
    t0 = time.perf_counter()
    rec = pycolmap.Reconstruction(str(ws.sfm))
    times = {s: steps[s]["seconds"] for s in STAGES if s in steps}
    rep = report.build(rec, steps["sfm"]["record"], steps["filter"]["coverage"],
                       {n: p["neighbors"] for n, p in plan.items()}, times)
    report.write(rep, ws.report)
    steps.done("report", t0)


def _colmap_stereo(cfg: ReconstructConfig, dense: Path) -> None:
    """COLMAP's PatchMatch (CUDA builds of pycolmap only), photometric maps only: the
    consistency filter of this package then runs on them like on the CPU maps."""
    import pycolmap
    opts = pycolmap.PatchMatchOptions()
    opts.max_image_size = cfg.dense_max_size
    opts.geom_consistency = False
    pycolmap.patch_match_stereo(dense, options=opts)
