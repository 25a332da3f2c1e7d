"""``heritage3d run``: reconstruct -> segment -> fuse (+ index) -> export, one stage call each.

Every option of every stage is checked, and so is the segmenter checkpoint, before the
first stage starts (:class:`RunConfig`: a section per stage). Resumable and honest about
it: ``WS/report/run.json`` (a :class:`~heritage3d.core.reruns.Rerun` record) holds the
options, the inputs' sha256 and the finished stages; a rerun with the same ones skips
the finished stages, one with others is refused, naming the changed keys, unless
``overwrite`` (which redoes every stage). Each stage also checks its own output's
record; export adds formats that are not there yet.
"""
from __future__ import annotations

import dataclasses
import shutil
import zipfile
from pathlib import Path

from . import logger
from .core.config import Config, setting
from .core.errors import InputError
from .export import FORMATS, ExportConfig
from .fuse.config import FuseConfig
from .core.io import IMAGE_EXTS, read_json
from .core.lock import LOCK_NAME, locked
from .prior import PriorConfig
from .reconstruct.config import ReconstructConfig
from .core.reruns import Rerun, file_record, files_record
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


def _config(conf, **given) -> RunConfig:
    """``conf`` (a :class:`RunConfig`, a mapping or None) with the ``given`` top-level
    options that are not None over it, checked."""
    base = RunConfig.from_dict(conf).to_dict()
    return RunConfig.from_dict({**base, **{k: v for k, v in given.items() if v is not None}})


def _check_inputs(cfg: RunConfig, images: Path, model, annotations, stages) -> None:
    if model is not None and annotations is not None:
        raise InputError("give --model or --annotations, not both")
    if set(stages) - set(STAGES):
        raise InputError(f"run: unknown stage(s) {', '.join(sorted(set(stages) - set(STAGES)))}")
    if not Path(images).is_dir():
        raise InputError(f"{images}: not a folder of images")
    if annotations is not None and not Path(annotations).is_file():
        raise InputError(f"{annotations}: annotations file not found")
    if cfg.mask_background and annotations is not None:
        raise InputError("--mask-background needs a segmenter (the statue class gives the mask), not --annotations")


def _segmenter(cfg: RunConfig, model: Path | None, annotations: Path | None) -> Path | None:
    """The checkpoint to segment with: ``model`` (checked), else the default segmenter
    once trained (None until then: the prior alone), none with ``annotations``."""
    if model is not None:
        return check_model(model)
    if annotations is not None:
        return None
    from .segment.default import cached_segmenter, segmenter
    alone = cfg.use_prior and not cfg.mask_background  # the keypoint masks need the segmenter's statue
    model = cached_segmenter() if alone else segmenter()
    if model is None:
        logger.warning("run: the default segmenter is not trained yet; the pose prior alone labels the "
                       "photos (`heritage3d train-default` trains the segmenter once)")
    else:
        logger.info("run: segmenter %s (the default; --model to use another)", model)
    return model


def _inputs(images: Path, model: Path | None, annotations: Path | None) -> dict:
    out = {"images": _images_record(images)}
    if model is not None:
        out["model"] = file_record(model)
    if annotations is not None:
        out["annotations"] = file_record(annotations)
    return out


def _rerun(ws: Workspace, cfg: RunConfig, inputs: dict) -> Rerun:
    """Run's record, ``WS/report/run.json``: every stage's options but export's (export
    keeps its own record, and more formats only add files), the inputs' digests and the
    finished stages. Each stage's output has its own record too, so a workspace made by
    the stage commands is no unexplained output here."""
    options = {k: v for k, v in RunConfig.outcome(cfg.to_dict()).items() if k not in ("formats", "export")}
    return Rerun("run", ws.report / RECORD, ws.root, options, inputs)


class _Stages:
    """One run's stages over a workspace, each skipped when the record lists it as
    finished with these options and inputs (export is always asked: it adds formats)."""

    def __init__(self, ws: Workspace, cfg: RunConfig, images: Path, model, annotations, overwrite: bool,
                 rerun: Rerun, done: list[str]):
        self.ws, self.cfg, self.images, self.model, self.annotations = ws, cfg, images, model, annotations
        self.overwrite, self.rerun, self.done = overwrite, rerun, done
        self.use_prior = cfg.use_prior and annotations is None

    def finished(self, stage: str) -> None:
        if stage not in self.done:
            self.done.append(stage)
        self.rerun.save(stages=self.done, complete=all(s in self.done for s in STAGES))

    def skip(self, stage: str) -> bool:
        if stage in self.done and not self.overwrite:
            logger.info("run: %s done (same options and inputs), skipped", stage)
            return True
        return False

    def segment(self, source: Path) -> Path:
        from .segment.predict import main as predict
        ws = self.ws
        if self.overwrite or not (ws.segments / "segments.json").exists():
            predict(dataclasses.replace(self.cfg.segment, overwrite=self.overwrite), self.model, source, ws.segments)
        else:
            logger.info("run: %s exists (same options), segment skipped", ws.segments)
        return ws.segments

    def run(self, stages) -> None:
        from . import export, fuse
        from .reconstruct import main as reconstruct

        cfg, ws = self.cfg, self.ws
        rcfg, segments = cfg.reconstruct, None
        if cfg.mask_background:  # the photos' statue masks are needed before SfM
            from .capture.masks import statue_masks
            if "segment" in stages:
                segments = self.segment(self.images)
                masks = statue_masks(segments, ws.keypoint_masks, cfg.mask_margin, images=self.images, overwrite=True)
            else:  # segmented by an earlier call
                segments, masks = ws.segments, ws.keypoint_masks
            rcfg = dataclasses.replace(rcfg, mask_dir=str(masks))
        if "reconstruct" in stages and not self.skip("reconstruct"):
            reconstruct(rcfg, self.images, ws.root, overwrite=self.overwrite)
            self.finished("reconstruct")
        prior = self.prior(stages, segments) if self.use_prior else None
        if self.model is not None and segments is None:
            segments = self.segment(ws.images) if "segment" in stages else ws.segments
        if "segment" in stages:
            self.finished("segment")
        if "fuse" in stages and not ((ws.model / "manifest.json").exists() and self.skip("fuse")):
            fuse.main(dataclasses.replace(cfg.fuse, prior=self.use_prior), ws.root, segments=segments,
                      annotations=self.annotations, overwrite=self.overwrite, prior=prior)
            self.finished("fuse")
        if "export" in stages:  # export keeps what it made with these options and adds missing formats
            export.main(dataclasses.replace(cfg.export, formats=cfg.formats,  # the run's photos: IIIF canvases
                                            images=cfg.export.images or str(self.images)),  # and deposit EXIF
                        ws.root, overwrite=self.overwrite)
            self.finished("export")

    def prior(self, stages, segments) -> Path:
        """The pose prior (run in the segment stage); trains the default segmenter when
        the prior alone cannot label the statue."""
        prior = run_prior(self.ws, self.cfg.prior, self.overwrite) if "segment" in stages else self.ws.prior
        if self.model is None and segments is None and not prior_is_enough(prior):
            from .segment.default import segmenter
            logger.warning("run: the pose prior found a figure in too few photos (%d of %d) to label the statue "
                           "alone; training the default segmenter", *found_figures(prior))
            self.model = segmenter()
            self.rerun.inputs["model"] = file_record(self.model)
        return prior


@locked("run")
def run(images: Path, workspace: Path, model: Path | None = None, annotations: Path | None = None,
        conf: RunConfig | dict | None = None, formats=None, overwrite: bool = False,
        mask_background: bool | None = None, mask_margin: int | None = None, stages=STAGES):
    """Photos in ``images`` -> indexed model and exports in ``workspace``.

    Masks come from the segmenter checkpoint ``model`` (its predictions go to
    ``WS/segments``; neither given: the default segmenter, ``segment/default.py``) or
    from COCO ``annotations`` of the images. ``conf`` is a :class:`RunConfig` (or its
    mapping: sections ``reconstruct``, ``segment``, ``fuse``, ``export``); ``formats``,
    ``mask_background`` and ``mask_margin`` override its top-level options.
    ``mask_background`` segments the photos first and drops SfM keypoints off the
    statue. ``stages`` runs only those of :data:`STAGES` (the others must be complete;
    ``heritage3d batch`` runs them as separate tasks). A rerun with the same options
    and inputs skips the finished stages; other ones are refused, naming them, unless
    ``overwrite`` (which redoes every stage). Returns the part table (pandas DataFrame,
    one row per part instance, as in ``WS/model/parts.csv``), or None when the model is
    not built yet."""
    cfg = _config(conf, formats=formats, mask_background=mask_background, mask_margin=mask_margin)
    _check_inputs(cfg, images, model, annotations, stages)
    images = Path(images)
    model = _segmenter(cfg, model, annotations)
    ws = Workspace(workspace)
    rerun = _rerun(ws, cfg, _inputs(images, model, annotations))
    # output_exists=False: the stages' outputs have their own records
    done = [] if rerun.plan(overwrite, output_exists=False) == "run" else list(rerun.saved().get("stages") or [])
    fresh = not [p for p in ws.root.iterdir() if p.name != LOCK_NAME] if ws.root.exists() else True
    ws.root.mkdir(parents=True, exist_ok=True)
    logger.info("run %s -> %s (model=%s, annotations=%s)", images, ws.root, model, annotations)
    rerun.save(stages=done, complete=False)  # before the first stage: a killed run resumes from it
    try:
        _Stages(ws, cfg, images, model, annotations, overwrite, rerun, done).run(stages)
    except InputError:
        if fresh and not rerun.saved().get("stages"):  # refused before any stage finished: leave nothing
            for p in ws.root.iterdir():
                if p.name != LOCK_NAME:
                    shutil.rmtree(p) if p.is_dir() else p.unlink()
        raise
    from .index import read_model
    return read_model(ws.model).parts if (ws.model / "manifest.json").exists() else None


def run_prior(ws: Workspace, cfg: PriorConfig, overwrite: bool) -> Path:
    """The pose prior of the workspace's views into ``WS/prior`` (searched again where SfM
    puts the figure), unless it is there already (run's record says with which options)."""
    from .core.colmap_io import read_views
    from .prior import main as prior

    if not overwrite and (ws.prior / "segments.json").exists():
        logger.info("run: %s exists (same options), prior skipped", ws.prior)
        return ws.prior
    return prior(cfg, ws.images, ws.prior, views=read_views(ws.sparse), overwrite=True)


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
