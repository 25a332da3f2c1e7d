"""The loop of ``heritage3d batch``: which statues to run, and their stages submitted
one after the other as tasks on the cluster (a statue's next stage when its previous
one returns), with the records kept up to date."""
from __future__ import annotations

import contextlib
import signal
import time
from pathlib import Path

from .. import logger
from ..core.errors import InputError
from .catalogue import catalogued
from .cluster import open_client, resources
from .config import BatchConfig
from .manifest import Statue, check_inputs, read_collection
from .records import Records, start
from .tasks import ORDER, Job, error_line, run_stage, stages_of, warm_up


@contextlib.contextmanager
def _sigterm_exits():
    """SIGTERM -> SystemExit in the driver, so the cluster is closed (its workers are
    stopped, not orphaned) and the batch record is saved before the process ends."""
    def handler(signum, frame):
        raise SystemExit(128 + signum)
    try:
        old = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _todo(statues: list[Statue], records: Records, out: Path, cfg: BatchConfig, model: Path | None) -> list[Statue]:
    """The statues to run now: not in the catalogue, not failed (or only the failed ones
    with ``retry_failed``), with usable inputs (the others are recorded as failed)."""
    done, todo = catalogued(out), []
    for st in statues:
        status = records.status(st.statue_id)
        if st.statue_id in done:
            if status != "ok":
                records.update(st.statue_id, status="ok", stage="catalogue", error=None)
        elif (status == "failed") != cfg.retry_failed:
            continue  # failed ones wait for --retry-failed, which runs only them
        elif (why := check_inputs(st, model)) is not None:
            records.update(st.statue_id, status="failed", stage="inputs", error=why, duration_s=0.0)
        else:
            todo.append(st)
    return todo


class _Driver:
    """The statues of one batch in flight on a client: submits their stages in order and
    records each result."""

    def __init__(self, client, out: Path, cfg: BatchConfig, job: Job, records: Records, todo: list[Statue]):
        from distributed import as_completed

        self.client, self.out, self.cfg, self.job, self.records = client, out, cfg, job, records
        self.plans = {st.statue_id: stages_of(st, job) for st in todo}
        self.seconds: dict[str, dict] = {st.statue_id: {} for st in todo}
        self.cpu: dict[str, dict] = {st.statue_id: {} for st in todo}
        self.running = {s: 0 for s in ORDER}
        self.pending: dict = {}
        self.futures = as_completed()
        self.waiting = list(reversed(todo))

    def submit(self, st: Statue, stage: str) -> None:
        sid = st.statue_id
        fut = self.client.submit(run_stage, st, str(self.out), stage, self.job,
                                 self.seconds[sid] if stage == "catalogue" else None,
                                 key=f"{stage}-{sid}-{time.time_ns()}", pure=False,
                                 resources=resources(self.client, stage, self.cfg),
                                 priority=self.plans[sid].index(stage))  # finish statues first
        self.pending[fut.key] = (st, stage)
        self.running[stage] += 1
        self.futures.add(fut)

    def start_next(self) -> None:
        """Start statues while fewer are in flight than the cluster has task slots: a
        worker that finishes a stage then finds that statue's next stage, not another
        statue's reconstruct queued ahead of it, so started statues finish first."""
        slots = max(1, sum(self.client.nthreads().values()))
        while self.waiting and len(self.pending) < slots:
            st = self.waiting.pop()
            self.records.update(st.statue_id, status="running",
                                attempts=int(self.records.rows[st.statue_id].get("attempts") or 0) + 1)
            self.submit(st, self.plans[st.statue_id][0])

    def returned(self, fut) -> bool:
        """Record a stage's result and submit the statue's next stage; True when the
        statue is finished (done or failed)."""
        st, stage = self.pending.pop(fut.key)
        self.running[stage] -= 1
        sid = st.statue_id
        try:
            rec = fut.result()
        except Exception as exc:  # the worker died (memory limit) or the task was lost
            rec = {"ok": False, "stage": stage, "error": f"worker lost: {error_line(exc)}", "seconds": 0.0}
        self.seconds[sid][stage], self.cpu[sid][stage] = rec["seconds"], rec.get("cpu_s")
        row = self.records.rows[sid]
        fields = dict(stage=stage, duration_s=sum(self.seconds[sid].values()),
                      cpu_s=sum(v or 0.0 for v in self.cpu[sid].values()),
                      peak_rss_mb=max(rec.get("peak_rss_mb") or 0, row.get("peak_rss_mb") or 0),
                      worker=rec.get("worker"), **{f"seconds_{k}": v for k, v in self.seconds[sid].items()},
                      **{f"cpu_{k}": v for k, v in self.cpu[sid].items()})
        nxt = self.plans[sid].index(stage) + 1
        if not rec["ok"]:
            self.records.update(sid, status="failed", error=rec["error"], **fields)
            logger.warning("batch: %s failed in %s: %s", sid, stage, rec["error"])
            return True
        if nxt == len(self.plans[sid]):
            self.records.update(sid, status="ok", error=None, **fields)
            return True
        self.records.update(sid, **fields)
        self.submit(st, self.plans[sid][nxt])
        return False

    def run(self, total: int) -> None:
        from tqdm import tqdm

        self.start_next()
        bar = tqdm(total=total, desc="batch", unit="statue")
        try:
            for fut in self.futures:
                if self.returned(fut):
                    bar.update(1)
                    self.records.save()
                    self.start_next()
                counts = {s: n for s, n in self.running.items() if n}  # stage tasks submitted, not yet back
                failed = sum(r.get("status") == "failed" for r in self.records.rows.values())
                bar.set_postfix_str(" ".join(f"{s} {n}" for s, n in counts.items()) + f" failed {failed}")
        finally:
            bar.close()
            for row in self.records.rows.values():  # interrupted: what ran is recorded, rest is pending
                if row.get("status") == "running":
                    row["status"] = "pending"
            self.records.save()


def main(cfg: BatchConfig | dict | None, collection: Path, out: Path, echo=print, overwrite: bool = False) -> Path:
    """Run the collection into ``out`` (layout in the package doc); returns
    ``OUT/batch.parquet``. ``echo`` receives the dashboard link and the summary. A
    rerun with the same options runs what is not finished; other options are refused
    unless ``overwrite``, which redoes every statue."""
    cfg = BatchConfig.from_dict(cfg)
    statues = read_collection(collection)
    out = Path(out)
    model = Path(cfg.model).expanduser() if cfg.model else None
    if model is not None and not model.exists():
        raise InputError(f"--model {model}: no such file")
    out.mkdir(parents=True, exist_ok=True)
    start(out, collection, cfg, model, overwrite)
    records = Records(out)
    todo = _todo(statues, records, out, cfg, model)
    logger.info("batch: %d statue(s), %d to run, %d complete or waiting", len(statues), len(todo),
                len(statues) - len(todo))
    for st in todo:
        records.update(st.statue_id, status="pending", error=None)
    records.save()
    if todo:
        t_start = time.perf_counter()
        with _sigterm_exits(), open_client(cfg) as (client, plan):
            job = Job(model, cfg.pipeline, list(cfg.formats), plan["threads"])
            _ready(client, plan, echo)
            _Driver(client, out, cfg, job, records, todo).run(len(todo))
        logger.info("batch: %d statue(s) in %.1f s", len(todo), time.perf_counter() - t_start)
    echo(records.summary(statues))
    return records.path


def _ready(client, plan: dict, echo) -> None:
    """Warm the workers up (imports out of the first statue's stage times) and say what runs."""
    t = time.perf_counter()
    client.run(warm_up)
    logger.info("batch: workers ready in %.1f s", time.perf_counter() - t)
    if client.dashboard_link:
        echo(f"dashboard: {client.dashboard_link}")
    echo(f"workers: {plan['workers']} x {plan['threads'] or 'fair share of'} thread(s)"
         + (f", memory limit {plan['memory_limit'] / 2**30:.1f} GiB each" if plan["memory_limit"] else ""))
