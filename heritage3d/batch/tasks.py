"""What a Dask worker runs for ``heritage3d batch``: one stage of one statue.

Every stage is the same ``heritage3d.pipeline.run`` (``stages=(stage,)``), so a batch
is exactly the single-statue pipeline, split into tasks that the scheduler can place
by resource (GPU for segmenting, memory for reconstruct/fuse). A stage never raises:
it returns a record with the error line, so one bad statue cannot stop the others.
"""
from __future__ import annotations

import logging
import os
import resource
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from .. import logger
from ..core.errors import InputError
from .catalogue import write_statue

# capture (videos only) and catalogue wrap the pipeline's stages
ORDER = ("capture", "reconstruct", "segment", "fuse", "export", "catalogue")
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@dataclass
class Job:
    """What every statue's tasks share: the default segmenter, the per-stage options
    (``pipeline``: a mapping of sections, as in ``BatchConfig.pipeline``), the export
    formats and the threads of one task (None: the worker's fair share)."""

    model: Path | None = None
    pipeline: dict = field(default_factory=dict)
    formats: list[str] = field(default_factory=list)
    threads: int | None = None


def statue_dir(out: Path, statue_id: str) -> Path:
    return Path(out) / "statues" / statue_id


def stages_of(statue, job: Job) -> list[str]:
    """The stages of one statue, in order."""
    masks = masks_of(statue, job)
    return [s for s in ORDER if (s != "capture" or statue.video is not None)
            and (s != "segment" or masks["kind"] == "segmenter")]


def masks_of(statue, job: Job) -> dict:
    """Where the statue's masks come from: its annotations, else its model, else --model."""
    if statue.annotations is not None:
        return {"kind": "annotations", "path": statue.annotations}
    return {"kind": "segmenter", "path": statue.model or job.model}


def warm_up() -> int:
    """Import the stages' heavy libraries in this worker (run once per worker before the
    first task, so that statue timings do not include them); returns the pid."""
    import cv2  # noqa: F401
    import pycolmap  # noqa: F401
    import torch  # noqa: F401

    from .. import export, fuse, reconstruct  # noqa: F401
    return os.getpid()


def set_threads(threads: int) -> None:
    """Keep one task's libraries to ``threads`` threads, so that the workers of a machine
    together use its cores and no more (OMP variables also go in the workers' spawn
    environment; these calls cover libraries already loaded)."""
    import cv2
    import torch
    for var in THREAD_VARS:
        os.environ[var] = str(threads)
    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)


def _fair_share() -> int:
    """Cores of this machine per task slot of this worker (a worker of an existing
    cluster, started without heritage3d's sizing)."""
    try:
        from distributed import get_worker
        slots = get_worker().state.nthreads
    except (ImportError, ValueError, AttributeError):
        slots = 1
    return max(1, (len(os.sched_getaffinity(0)) or 1) // max(1, slots))


def error_line(exc: BaseException) -> str:
    if isinstance(exc, InputError):
        return str(exc)
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def run_stage(statue, out: str, stage: str, job: Job, stage_seconds: dict | None = None) -> dict:
    """Run ``stage`` of ``statue`` into ``OUT/statues/<id>/``; returns {"stage", "ok",
    "seconds", "error", "peak_rss_mb", "worker"}. The statue's log goes to
    ``OUT/statues/<id>/batch.log``."""
    ws = statue_dir(out, statue.statue_id)
    ws.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(ws / "batch.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s", "%H:%M:%S"))
    logger.addHandler(handler)
    old_level = logger.level
    logger.setLevel(logging.INFO)
    t0, cpu0 = time.perf_counter(), cpu_seconds()
    rec = {"stage": stage, "ok": True, "error": None}
    try:
        threads = job.threads or _fair_share()
        set_threads(threads)
        import torch
        logger.info("batch: %s stage %s (threads %d: OMP_NUM_THREADS=%s torch=%d, pid %d)", statue.statue_id,
                    stage, threads, os.environ.get("OMP_NUM_THREADS"), torch.get_num_threads(), os.getpid())
        _stage(statue, Path(out), ws, stage, job, threads, stage_seconds or {})
    except Exception as exc:  # isolate the statue: the record carries the error line
        rec.update(ok=False, error=error_line(exc))
        logger.error("batch: %s failed in %s: %s\n%s", statue.statue_id, stage, rec["error"],
                     traceback.format_exc())
    finally:
        logger.removeHandler(handler)
        logger.setLevel(old_level)
        handler.close()
    rec["seconds"] = time.perf_counter() - t0
    rec["cpu_s"] = cpu_seconds() - cpu0  # the worker runs one task at a time: all its threads are this task's
    rec["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # this worker process
    rec["worker"] = f"{os.uname().nodename}:{os.getpid()}"
    return rec


def cpu_seconds() -> float:
    """User + system CPU time of this process, all threads (what a stage costs, whatever
    else the machine runs)."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def images_of(statue, ws: Path) -> Path:
    return ws / "frames" if statue.video is not None else statue.images


def _stage(statue, out: Path, ws: Path, stage: str, job: Job, threads: int, stage_seconds: dict) -> None:
    from ..pipeline import RunConfig, run

    if stage == "capture":
        from ..capture import CaptureConfig, main as capture
        frames = ws / "frames"
        if frames.is_dir() and any(frames.iterdir()):  # capture writes its folder whole
            logger.info("batch: %s exists, capture skipped", frames)
            return
        capture(CaptureConfig.from_dict(job.pipeline.get("capture")), statue.video, frames)
        return
    if stage == "catalogue":
        write_statue(out, statue, ws, masks_of(statue, job), sum(stage_seconds.values()), stage_seconds)
        return
    cfg = RunConfig.from_dict({k: v for k, v in job.pipeline.items() if k != "capture"})
    cfg.reconstruct.num_threads = cfg.segment.threads = threads  # how fast, not what: not in the records
    masks = masks_of(statue, job)
    model = Path(masks["path"]) if masks["kind"] == "segmenter" else None
    annotations = Path(masks["path"]) if masks["kind"] == "annotations" else None
    run(images_of(statue, ws), ws, model=model, annotations=annotations, conf=cfg,
        formats=job.formats, stages=(stage,))
