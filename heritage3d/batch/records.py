"""What ``heritage3d batch`` keeps in ``OUT``: ``batch.json`` (the collection this OUT
belongs to, and the batch's rerun record) and ``batch.parquet`` (one row per statue)."""
from __future__ import annotations

import shutil
import time
from pathlib import Path

from ..core.errors import InputError
from ..core.io import atomic_file, read_json
from ..core.reruns import Rerun, file_record
from .catalogue import catalogue_dir
from .config import BatchConfig
from .tasks import ORDER

RECORD = "batch.json"
RECORD_COLUMNS = ["statue_id", "status", "stage", "error", "duration_s", "cpu_s", "peak_rss_mb", "worker",
                  "attempts", "updated_at", *(f"seconds_{s}" for s in ORDER), *(f"cpu_{s}" for s in ORDER)]


class Records:
    """``OUT/batch.parquet``: one row per statue, rewritten whole (atomically) by the
    driver, its only writer."""

    def __init__(self, out: Path):
        import pandas as pd
        self.path = Path(out) / "batch.parquet"
        self.rows: dict[str, dict] = {}
        if self.path.exists():
            try:
                table = pd.read_parquet(self.path)
            except Exception as exc:
                raise InputError(f"{self.path}: unreadable batch record ({str(exc).splitlines()[0]})") from None
            self.rows = {r["statue_id"]: {k: (None if v != v else v) for k, v in r.items()}  # NaN -> None
                         for r in table.astype(object).to_dict("records")}

    def status(self, sid: str) -> str | None:
        return self.rows.get(sid, {}).get("status")

    def update(self, sid: str, **values) -> None:
        row = self.rows.setdefault(sid, {"statue_id": sid, "attempts": 0})
        row.update(values, updated_at=time.strftime("%Y-%m-%dT%H:%M:%S"))

    def save(self) -> Path:
        import pandas as pd
        table = pd.DataFrame(list(self.rows.values())).reindex(columns=RECORD_COLUMNS)
        with atomic_file(self.path) as tmp:
            table.to_parquet(tmp, index=False)
        return self.path

    def summary(self, statues: list) -> str:
        """The final table: one line per statue of the collection, then the counts."""
        import pandas as pd

        ids = [s.statue_id for s in statues]
        table = pd.DataFrame([self.rows.get(i, {"statue_id": i, "status": "pending"}) for i in ids])
        table = table.reindex(columns=["statue_id", "status", "stage", "duration_s", "error"])
        table["error"] = table["error"].fillna("").astype(str).str.slice(0, 80)
        counts = table["status"].value_counts().to_dict()
        return (table.to_string(index=False, float_format=lambda v: f"{v:.1f}") + "\n"
                + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())))


def claim(out: Path, collection: Path) -> None:
    """Refuse an OUT that holds another collection's catalogue, or a catalogue that no
    ``batch.json`` claims."""
    out, collection = Path(out), Path(collection).resolve()
    mark = out / RECORD
    if mark.exists():
        theirs = read_json(mark).get("collection")
        if theirs != str(collection):
            raise InputError(f"{out}: holds the catalogue of another collection ({theirs}); use another -o")
    elif catalogue_dir(out).exists() or (out / "batch.parquet").exists():
        raise InputError(f"{out}: holds a catalogue without batch.json (another collection?); use another -o")


def batch_rerun(out: Path, collection: Path, cfg: BatchConfig, model: Path | None) -> Rerun:
    """The batch's record, ``OUT/batch.json``: the options that decide the statues'
    outputs (every stage's, defaults filled in), the default segmenter's digest and the
    collection's path. Statues added to the collection later are no change: they run."""
    options = {**BatchConfig.outcome(cfg.to_dict()), "pipeline": cfg.pipeline_outcome()}
    inputs = {"collection": {"path": str(Path(collection).resolve())}}
    if model is not None:
        inputs["model"] = file_record(model)
    return Rerun("batch", Path(out) / RECORD, Path(out), options, inputs)


def start(out: Path, collection: Path, cfg: BatchConfig, model: Path | None, overwrite: bool) -> None:
    """Claim ``out`` for the collection and check the batch's record (one line naming
    the changed options otherwise); ``overwrite`` clears the statues, their catalogue
    and records first, so that every statue is redone."""
    claim(out, collection)
    rerun = batch_rerun(out, collection, cfg, model)
    made = catalogue_dir(out).exists() or (Path(out) / "batch.parquet").exists()
    if rerun.plan(overwrite, output_exists=made) == "run" and overwrite:
        for d in ("statues", "catalogue"):
            shutil.rmtree(Path(out) / d, ignore_errors=True)
        (Path(out) / "batch.parquet").unlink(missing_ok=True)
    old = rerun.saved() or {}
    rerun.save(collection=rerun.inputs["collection"]["path"],
               created=old.get("created") or time.strftime("%Y-%m-%dT%H:%M:%S"))
