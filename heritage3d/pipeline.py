"""``heritage3d run``: reconstruct -> segment -> fuse (+ index) -> export, one stage call each.

Every option of every stage is checked, and so is the segmenter checkpoint, before the
first stage starts (:class:`RunConfig`: a section per stage). Resumable and honest about
it: ``WS/report/run.json`` records each finished stage's options and inputs (sha256);
a rerun skips a stage made with the same ones, and refuses, naming the changed keys,
one made otherwise, unless ``overwrite`` (which redoes every stage). Fuse and export
also check their own outputs' records (``WS/model/manifest.json``,
``WS/exports/export.json``); export adds formats that are not there yet.
"""
from __future__ import annotations

import zipfile
from pathlib import Path


from . import logger
from .core.config import Config, setting
from .core.errors import InputError
from .export import FORMATS, ExportConfig
from .fuse.config import FuseConfig
from .core.io import IMAGE_EXTS, read_json, write_json
from .core.lock import locked
from .prior import PriorConfig
from .reconstruct.config import ReconstructConfig
from .core.reruns import differences, file_record, files_record, refuse
from .segment.config import PredictConfig
from .core.workspace import Workspace

DEFAULT_FORMATS = ("ply", "las", "stl", "glb")
STAGES = ("reconstruct", "segment", "fuse", "export")
PRIOR_ALONE_SHARE = 0.5  # the prior labels alone only where it found the figure in this share of the photos
RECORD = "run.json"  # in WS/report


class RunConfig(Config, name="run"):
    """Options of ``heritage3d run``: its own, then one section per stage."""

    formats: list[str] = setting(list(DEFAULT_FORMATS), "Export formats, comma-separated: ply, las, stl, 3mf, glb.",
                                 option="format")
    mask_background: bool = setting(
        False, "Segment the photos first and drop SfM keypoints off the statue (needs a segmenter).", cli="flag")
    mask_margin: int | None = setting(None, "Dilation of the statue mask in px (default 20 % of the image's "
                                            "longer side).")
    use_prior: bool = setting(True, "Combine the pose prior (a pretrained human-body model) with the segmenter's "
                                    "masks; with no segmenter given or cached, the prior alone (docs/prior.md).",
                              option="prior")
    prior: PriorConfig = setting(PriorConfig, "Options of the pose prior.")
    reconstruct: ReconstructConfig = setting(ReconstructConfig, "Options of the reconstruct stage.")
    segment: PredictConfig = setting(PredictConfig, "Options of the segment stage.")
    fuse: FuseConfig = setting(FuseConfig, "Options of the fuse stage (index options included).")
    export: ExportConfig = setting(ExportConfig, "Options of the export stage (its formats: the run's).")

    def check(self):
        bad = [f for f in self.formats if f not in FORMATS]
        if bad or not self.formats:
            raise InputError(f"formats: unknown {', '.join(bad) or '(none given)'} "
                             f"(choose from {', '.join(FORMATS)})")
        if self.export.formats != ExportConfig().formats:
            raise InputError("export.formats: give the run's formats instead")
        if self.mask_background and self.reconstruct.mask_dir:
            raise InputError("mask_background and reconstruct.mask_dir: give one of them")


def stage_configs(capture: bool = False) -> dict[str, type[Config]]:
    """The config class of each pipeline stage (and of capture, which batch runs first)."""
    out = {f.name: RunConfig.type_hints()[f.name] for f in RunConfig.config_fields() if f.name in STAGES}
    if capture:
        from .capture import CaptureConfig
        out["capture"] = CaptureConfig
    return out


def check_model(model: Path) -> Path:
    """A one-line error unless ``model`` is a readable heritage3d segmenter checkpoint."""
    model = Path(model)
    if not model.is_file():
        raise InputError(f"{model}: model file not found")
    if not zipfile.is_zipfile(model):  # torch.save's format; cheap, before torch is imported
        raise InputError(f"{model}: not a torch checkpoint")
    from .segment.model import load_checkpoint
    load_checkpoint(model)
    return model


def _images_record(images: Path) -> dict:
    files = [p for p in sorted(images.rglob("*")) if p.is_file() and p.suffix.lower() in IMAGE_EXTS
             and not p.name.startswith(".")]
    return files_record(images, files)


def _plan(ws: Workspace, conf: dict, images: Path, model: Path | None, annotations: Path | None,
          stages, overwrite: bool) -> dict[str, dict]:
    """Each stage's record (outcome options and inputs) for this run; a stage recorded
    with others refuses the run before anything starts (unless ``overwrite``)."""
    plan = {"reconstruct": {"config": {**RunConfig.outcome(conf)["reconstruct"],
                                       "mask_background": conf["mask_background"],
                                       "mask_margin": conf["mask_margin"]},
                            "inputs": {"images": _images_record(images)}},
            "segment": {"config": {**PredictConfig.outcome(conf["segment"]), "prior": conf["use_prior"] and
                                   PriorConfig.outcome(conf["prior"])},
                        "inputs": {"model": file_record(model)} if model else {}},
            "fuse": {"config": FuseConfig.outcome(conf["fuse"]),
                     "inputs": {"annotations": file_record(annotations)} if annotations else {}}}
    path = ws.report / RECORD
    old = read_json(path) if path.exists() else {}
    if not overwrite:
        changed = [f"{stage}.{c}" for stage in stages if stage in plan and stage in old
                   for c in differences(old[stage], plan[stage]["config"], plan[stage]["inputs"])]
        if changed:
            raise refuse("run", ws.root, changed)
    return plan


def _done(ws: Workspace, stage: str, plan: dict) -> None:
    path = ws.report / RECORD
    old = read_json(path) if path.exists() else {}
    write_json(path, {**old, stage: plan[stage]})


@locked("run")
def run(images: Path, workspace: Path, model: Path | None = None, annotations: Path | None = None,
        conf: dict | None = None, formats=None, overwrite: bool = False,
        mask_background: bool | None = None, mask_margin: int | None = None, stages=STAGES):
    """Photos in ``images`` -> indexed model and exports in ``workspace``.

    Masks come from the segmenter checkpoint ``model`` (its predictions go to
    ``WS/segments``; neither given: the default segmenter, ``segment/default.py``) or
    from COCO ``annotations`` of the images. ``conf`` is a :class:`RunConfig` mapping
    (sections ``reconstruct``, ``segment``, ``fuse``, ``export``); ``formats``,
    ``mask_background`` and ``mask_margin`` override its top-level keys.
    ``mask_background`` segments the photos first and drops SfM keypoints off the
    statue. ``stages`` runs only those of :data:`STAGES` (the others must be complete;
    ``heritage3d batch`` runs them as separate tasks). Returns the part table (pandas
    DataFrame, one row per part instance, as in ``WS/model/parts.csv``), or None when the
    model is not built yet."""
    given = {"formats": formats, "mask_background": mask_background, "mask_margin": mask_margin}
    conf = RunConfig.resolve({**(conf or {}), **{k: v for k, v in given.items() if v is not None}})
    if model is not None and annotations is not None:
        raise InputError("give --model or --annotations, not both")
    if set(stages) - set(STAGES):
        raise InputError(f"run: unknown stage(s) {', '.join(sorted(set(stages) - set(STAGES)))}")
    images = Path(images)
    if not images.is_dir():
        raise InputError(f"{images}: not a folder of images")
    if annotations is not None and not Path(annotations).is_file():
        raise InputError(f"{annotations}: annotations file not found")
    if conf["mask_background"] and annotations is not None:
        raise InputError("--mask-background needs a segmenter (the statue class gives the mask), not --annotations")
    use_prior = conf["use_prior"] and annotations is None
    if model is not None:
        model = check_model(model)
    elif annotations is None:  # the default segmenter once trained; until then the prior alone
        from .segment.default import cached_segmenter, segmenter
        alone = use_prior and not conf["mask_background"]  # the keypoint masks need the segmenter's statue
        model = cached_segmenter() if alone else segmenter()
        if model is None:
            logger.warning("run: the default segmenter is not trained yet; the pose prior alone labels the "
                           "photos (`heritage3d train-default` trains the segmenter once, about 6 min)")
        else:
            logger.info("run: segmenter %s (the default; --model to use another)", model)
    ws = Workspace(workspace)
    plan = _plan(ws, conf, images, model, annotations, stages, overwrite)
    ws.root.mkdir(parents=True, exist_ok=True)
    logger.info("run %s -> %s (model=%s, annotations=%s)", images, ws.root, model, annotations)

    from . import export, fuse
    from .index import read_model
    from .reconstruct import main as reconstruct

    def segment(source: Path) -> Path:
        from .segment.predict import main as predict
        if overwrite or not (ws.segments / "segments.json").exists():
            predict({**conf["segment"], "overwrite": overwrite}, model, source, ws.segments)
        else:
            logger.info("run: %s exists (same options), segment skipped", ws.segments)
        return ws.segments

    rconf = dict(conf["reconstruct"])
    segments = None
    if conf["mask_background"]:  # the photos' statue masks are needed before SfM
        from .capture.masks import statue_masks
        if "segment" in stages:
            segments = segment(images)
            _done(ws, "segment", plan)
            rconf["mask_dir"] = str(statue_masks(segments, ws.keypoint_masks, conf["mask_margin"], images=images,
                                                 overwrite=True))
        else:  # segmented by an earlier call
            segments, rconf["mask_dir"] = ws.segments, str(ws.keypoint_masks)
    if "reconstruct" in stages:
        reconstruct(rconf, images, ws.root, overwrite=overwrite)
        _done(ws, "reconstruct", plan)
    prior = None
    if use_prior:
        prior = run_prior(ws, conf["prior"], overwrite) if "segment" in stages else ws.prior
        if model is None and segments is None and not prior_is_enough(prior):
            from .segment.default import segmenter
            logger.warning("run: the pose prior found a figure in too few photos (%d of %d) to label the statue "
                           "alone; training the default segmenter", *found_figures(prior))
            model = segmenter()
            plan["segment"]["inputs"] = {"model": file_record(model)}
    if model is not None and segments is None:
        if "segment" in stages:
            segments = segment(ws.images)
        else:
            segments = ws.segments
    if "segment" in stages:
        _done(ws, "segment", plan)
    if "fuse" in stages:
        fuse.main({**conf["fuse"], "prior": use_prior}, ws.root, segments=segments, annotations=annotations,
                  overwrite=overwrite, prior=prior)
        _done(ws, "fuse", plan)
    if "export" in stages:  # export keeps what it made with these options and adds missing formats
        export.main({**conf["export"], "formats": conf["formats"], "images": conf["export"]["images"] or str(images)},
                    ws.root, overwrite=overwrite)  # the run's photos: IIIF canvases and the deposit's EXIF
    return read_model(ws.model)["parts"] if (ws.model / "manifest.json").exists() else None


def run_prior(ws: Workspace, conf: dict, overwrite: bool) -> Path:
    """The pose prior of the workspace's views into ``WS/prior`` (searched again where SfM
    puts the figure), unless it is there already (run's record says with which options)."""
    from .core.colmap_io import read_views
    from .prior import main as prior

    if not overwrite and (ws.prior / "segments.json").exists():
        logger.info("run: %s exists (same options), prior skipped", ws.prior)
        return ws.prior
    return prior(conf, ws.images, ws.prior, views=read_views(ws.sparse), overwrite=True)


def found_figures(prior: Path) -> tuple[int, int]:
    """In how many photos of how many the prior of ``prior`` (its segments.json) found a figure or face."""
    path = Path(prior) / "segments.json"
    if not path.exists():
        return 0, 0
    seg = read_json(path)
    return int(seg.get("found", 0)), len(seg.get("images", []))


def prior_is_enough(prior: Path) -> bool:
    """Whether the prior found the figure in at least :data:`PRIOR_ALONE_SHARE` of the photos."""
    found, photos = found_figures(prior)
    return photos > 0 and found >= PRIOR_ALONE_SHARE * photos


def summary(parts) -> str:
    """Printable table of the part instances."""
    cols = ["part_id", "name", "points", "mean_confidence", "views", "aabb_x", "aabb_y", "aabb_z",
            "mesh_area", "mesh_volume", "watertight"]
    return parts[cols].to_string(index=False, float_format=lambda v: f"{v:.3g}")
