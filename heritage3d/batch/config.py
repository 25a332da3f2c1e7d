"""Options of ``heritage3d batch`` (:class:`BatchConfig`)."""
from __future__ import annotations

from ..core.config import Config, setting
from ..core.errors import InputError
from ..pipeline import DEFAULT_FORMATS, stage_configs


class BatchConfig(Config, name="batch"):
    """Options of ``heritage3d batch``. The cluster's size and the retry mode decide how
    a batch runs, not what it makes: its rerun record leaves them out."""

    model: str | None = setting(None, "Segmenter for every statue whose manifest row names no model and no "
                                      "annotations.")
    scheduler: str | None = setting(None, "Address of an existing Dask scheduler (tcp://host:8786); default: a "
                                          "LocalCluster.", rerun=False)
    scheduler_timeout: float = setting(10.0, "Seconds to wait for --scheduler to answer.", rerun=False)
    workers: int | None = setting(None, "LocalCluster workers (default: sized to cores and memory).", rerun=False)
    threads: int | None = setting(None, "Threads of one statue's stage: torch, OpenCV, pycolmap, OMP "
                                        "(default: cores / workers).", rerun=False)
    memory_limit: str | int | None = setting(None, "Per LocalCluster worker, bytes or e.g. 4GB "
                                                   "(default: memory / workers).", rerun=False)
    statue_memory: str | int = setting("2GB", "Memory one statue's stage may need: sizes the workers; its MEMORY "
                                              "resource request on a cluster whose workers declare MEMORY.",
                                       rerun=False)
    dashboard: str | None = setting(":0", "LocalCluster dashboard address (:0 any free port; null = off).",
                                    cli=False, rerun=False)
    retry_failed: bool = setting(False, "Rerun only the statues recorded as failed.", cli="flag", rerun=False)
    formats: list[str] = setting(list(DEFAULT_FORMATS), "Export formats, comma-separated.", option="format")
    pipeline: dict = setting({}, "Per-stage options for each statue: {reconstruct: {...}, segment: ..., fuse: "
                                 "..., export: ..., capture: ...} (--config only).")

    def check(self):
        for key in ("workers", "threads"):
            if getattr(self, key) is not None and getattr(self, key) < 1:
                raise InputError(f"{key} must be at least 1, got {getattr(self, key)}")
        if self.scheduler and (self.workers or self.memory_limit):
            raise InputError("scheduler: --workers and --memory-limit size a LocalCluster; "
                             "an existing cluster keeps its own")
        sections = self.sections()
        unknown = sorted(set(self.pipeline) - set(sections))
        if unknown:
            raise InputError(f"unknown pipeline stage conf(s) {', '.join(unknown)} (known: {', '.join(sections)})")
        for stage, sub in self.pipeline.items():  # misspelt stage options fail before any statue runs
            sections[stage].from_dict(sub, f"pipeline.{stage}")

    @staticmethod
    def sections() -> dict[str, type[Config]]:
        """The config class of each stage a ``pipeline`` entry may name."""
        return stage_configs(capture=True)

    def pipeline_outcome(self) -> dict:
        """Every stage's options that decide its output, defaults filled in (what reruns compare)."""
        return {stage: cls.outcome(cls.from_dict(self.pipeline.get(stage)).to_dict())
                for stage, cls in self.sections().items()}
