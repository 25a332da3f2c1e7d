"""``heritage3d batch``: a whole collection of statues on Dask distributed.

Every statue of the collection (:mod:`.manifest`) becomes the single-statue pipeline
(``heritage3d.pipeline.run``) into ``OUT/statues/<statue_id>/``, one Dask task per
stage (:mod:`.tasks`): ``[capture] -> reconstruct -> [segment] -> fuse -> export ->
catalogue``. The driver (this module) submits a statue's next stage when the previous
one returns, so statues overlap freely across workers and a failing statue stops only
itself.

``OUT`` layout::

    OUT/batch.json                     which collection this OUT belongs to
    OUT/batch.parquet                  one row per statue: status, stage, error, durations
    OUT/statues/<statue_id>/           the statue's workspace (+ batch.log, frames/ for videos)
    OUT/catalogue/{statues,parts,views}/<statue_id>.parquet   (:mod:`.catalogue`)

Resumable: a statue in the catalogue is skipped; any other statue is rerun through
``pipeline.run``, whose stages skip what is already complete in the workspace (SfM,
undistortion, dense and filter of reconstruct separately; segments; model; exports),
so a killed batch loses at most the stages that were running. Failed statues are
skipped until ``retry_failed``, which reruns only them.
"""
from __future__ import annotations

import contextlib
import os
import signal
import time
from pathlib import Path


from .. import __version__, logger
from ..core.config import Config, setting
from ..core.errors import InputError
from ..core.io import atomic_file, read_json, write_json
from ..pipeline import DEFAULT_FORMATS
from .catalogue import catalogue_dir, catalogued
from .manifest import Statue, check_inputs, read_collection
from .tasks import ORDER, THREAD_VARS, run_stage, stages_of, warm_up


class BatchConfig(Config, name="batch"):
    """Options of ``heritage3d batch``."""

    model: str | None = setting(None, "Segmenter for every statue whose manifest row names no model and no "
                                      "annotations.")
    scheduler: str | None = setting(None, "Address of an existing Dask scheduler (tcp://host:8786); default: a "
                                          "LocalCluster.")
    scheduler_timeout: float = setting(10.0, "Seconds to wait for --scheduler to answer.")
    workers: int | None = setting(None, "LocalCluster workers (default: sized to cores and memory).")
    threads: int | None = setting(None, "Threads of one statue's stage: torch, OpenCV, pycolmap, OMP "
                                        "(default: cores / workers).")
    memory_limit: str | int | None = setting(None, "Per LocalCluster worker, bytes or e.g. 4GB "
                                                   "(default: memory / workers).")
    statue_memory: str | int = setting("2GB", "Memory one statue's stage may need: sizes the workers; its MEMORY "
                                              "resource request on a cluster whose workers declare MEMORY.")
    dashboard: str | None = setting(":0", "LocalCluster dashboard address (:0 any free port; null = off).",
                                    cli=False)
    retry_failed: bool = setting(False, "Rerun only the statues recorded as failed.", cli="flag")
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
        from ..pipeline import stage_configs

        sections = stage_configs(capture=True)
        unknown = sorted(set(self.pipeline) - set(sections))
        if unknown:
            raise InputError(f"unknown pipeline stage conf(s) {', '.join(unknown)} (known: {', '.join(sections)})")
        for stage, sub in self.pipeline.items():  # misspelt stage options fail before any statue runs
            sections[stage].from_dict(sub, f"pipeline.{stage}")


default_conf = BatchConfig.defaults()  # derived, for reading only


def check_conf(conf: dict | None) -> dict:
    """The full, checked configuration (:class:`BatchConfig`)."""
    return BatchConfig.resolve(conf)


RECORD_COLUMNS = ["statue_id", "status", "stage", "error", "duration_s", "cpu_s", "peak_rss_mb", "worker",
                  "attempts", "updated_at", *(f"seconds_{s}" for s in ORDER), *(f"cpu_{s}" for s in ORDER)]


def parse_bytes(value) -> int:
    from dask.utils import parse_bytes as parse
    try:
        return int(parse(value)) if isinstance(value, str) else int(value)
    except (ValueError, TypeError):
        raise InputError(f"--memory-limit: expected bytes or a size like 4GB, got {value!r}") from None


def plan_cluster(conf: dict, cores: int | None = None, memory: int | None = None) -> dict:
    """Workers x threads for a LocalCluster on this machine: as many one-statue workers
    as both the cores and the memory allow (whole statues in parallel scale better than
    more threads inside one statue's SfM and plane sweep), each with the machine's
    cores / workers threads, so torch/pycolmap/OMP threads add up to the cores."""
    import psutil

    cores = cores or len(os.sched_getaffinity(0)) or 1
    memory = memory or psutil.virtual_memory().total
    need = parse_bytes(conf["statue_memory"])
    workers = int(conf["workers"] or max(1, min(cores, memory // max(need, 1))))
    threads = int(conf["threads"] or max(1, cores // workers))
    limit = parse_bytes(conf["memory_limit"]) if conf["memory_limit"] else memory // workers
    return {"workers": workers, "threads": threads, "memory_limit": limit}


@contextlib.contextmanager
def open_client(conf: dict):
    """A distributed Client: on ``conf["scheduler"]`` (one-line error naming it when it
    does not answer within ``scheduler_timeout``), else on a LocalCluster sized by
    :func:`plan_cluster`. Yields (client, plan); plan["threads"] None = the workers'
    fair share."""
    import logging

    import dask
    from distributed import Client, LocalCluster

    if logger.getEffectiveLevel() > logging.DEBUG:  # the scheduler's INFO lines drown the progress bar
        logging.getLogger("distributed").setLevel(logging.WARNING)
    if conf["scheduler"]:
        addr, timeout = conf["scheduler"], float(conf["scheduler_timeout"])
        try:
            client = Client(addr, timeout=timeout)
        except (OSError, TimeoutError, ValueError) as exc:
            why = "no Dask scheduler answered" if not isinstance(exc, ValueError) else str(exc).splitlines()[0]
            raise InputError(f"--scheduler {addr}: {why} within {timeout:g} s") from None
        with client:
            yield client, {"workers": len(client.scheduler_info()["workers"]), "threads": conf["threads"],
                           "memory_limit": None}
        return
    plan = plan_cluster(conf)
    threads = str(plan["threads"])
    # the nanny sets these before it spawns a worker (its defaults pin them to 1); a task
    # sets torch/OpenCV again at run time for libraries that ignore the environment
    quiet = {"TQDM_DISABLE": "1", "GLOG_minloglevel": "1"} if logger.getEffectiveLevel() > logging.DEBUG else {}
    settings = {"distributed.nanny.pre-spawn-environ": {**dask.config.get("distributed.nanny.pre-spawn-environ"),
                                                        **{v: threads for v in THREAD_VARS},
                                                        # the workers' own progress bars and pycolmap's
                                                        # INFO lines would garble the batch's bar
                                                        **quiet},
                # a worker that dies (memory limit) fails its statue after one retry instead of three
                "distributed.scheduler.allowed-failures": 1}
    with dask.config.set(settings):
        cluster = LocalCluster(n_workers=plan["workers"], threads_per_worker=1, processes=True,
                               memory_limit=plan["memory_limit"], dashboard_address=conf["dashboard"],
                               resources={"MEMORY": plan["memory_limit"]})
        with cluster, Client(cluster) as client:
            yield client, plan


def _resources(client, stage: str, conf: dict) -> dict | None:
    """Dask resource annotations of a stage, only for resources the cluster declares
    (a task asking for one that no worker has would wait forever)."""
    offered: dict[str, float] = {}
    for w in client.scheduler_info()["workers"].values():
        for k, v in (w.get("resources") or {}).items():
            offered[k] = max(offered.get(k, 0), v)
    need = {}
    if stage == "segment" and "GPU" in offered:
        need["GPU"] = 1
    if stage in ("reconstruct", "fuse") and "MEMORY" in offered:
        need["MEMORY"] = min(parse_bytes(conf["statue_memory"]), offered["MEMORY"])
    return need or None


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


def claim(out: Path, collection: Path) -> None:
    """Refuse an OUT that holds another collection's catalogue; else mark it as ours."""
    out, collection = Path(out), Path(collection).resolve()
    mark = out / "batch.json"
    if mark.exists():
        theirs = read_json(mark).get("collection")
        if theirs != str(collection):
            raise InputError(f"{out}: holds the catalogue of another collection ({theirs}); "
                             "use another -o")
        return
    if catalogue_dir(out).exists() or (out / "batch.parquet").exists():
        raise InputError(f"{out}: holds a catalogue without batch.json (another collection?); use another -o")
    write_json(mark, {"collection": str(collection), "heritage3d": __version__,
                      "created": time.strftime("%Y-%m-%dT%H:%M:%S")})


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


def main(conf: dict | None, collection: Path, out: Path, echo=print) -> Path:
    """Run the collection into ``out`` (layout in the module doc); returns
    ``OUT/batch.parquet``. ``echo`` receives the dashboard link and the summary."""
    from distributed import as_completed
    from tqdm import tqdm

    conf = check_conf(conf)
    statues = read_collection(collection)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    claim(out, collection)
    records, done = Records(out), catalogued(out)
    model = Path(conf["model"]).expanduser() if conf["model"] else None
    if model is not None and not model.exists():
        raise InputError(f"--model {model}: no such file")
    job = {"model": model, "conf": conf["pipeline"], "formats": list(conf["formats"]), "threads": None}

    todo: list[Statue] = []
    for st in statues:
        status = records.status(st.statue_id)
        if st.statue_id in done:
            if status != "ok":
                records.update(st.statue_id, status="ok", stage="catalogue", error=None)
        elif (status == "failed") != bool(conf["retry_failed"]):
            continue  # failed ones wait for --retry-failed, which runs only them
        elif (why := check_inputs(st, model)) is not None:
            records.update(st.statue_id, status="failed", stage="inputs", error=why, duration_s=0.0)
        else:
            todo.append(st)
    skipped = len(statues) - len(todo)
    logger.info("batch: %d statue(s), %d to run, %d complete or waiting", len(statues), len(todo), skipped)
    for st in todo:
        records.update(st.statue_id, status="pending", error=None)
    records.save()
    if not todo:
        echo(summary_text(records, statues))
        return records.path

    t_start = time.perf_counter()
    with _sigterm_exits(), open_client(conf) as (client, plan):
        job["threads"] = plan["threads"]
        t = time.perf_counter()
        client.run(warm_up)  # imports out of the first statue's stage times
        logger.info("batch: workers ready in %.1f s", time.perf_counter() - t)
        if client.dashboard_link:
            echo(f"dashboard: {client.dashboard_link}")
        echo(f"workers: {plan['workers']} x {plan['threads'] or 'fair share of'} thread(s)"
             + (f", memory limit {plan['memory_limit'] / 2**30:.1f} GiB each" if plan["memory_limit"] else ""))
        plans = {st.statue_id: stages_of(st, job) for st in todo}
        seconds: dict[str, dict] = {st.statue_id: {} for st in todo}
        cpu: dict[str, dict] = {st.statue_id: {} for st in todo}
        running = {s: 0 for s in ORDER}
        pending: dict = {}
        futures = as_completed()

        def submit(st: Statue, stage: str) -> None:
            i = plans[st.statue_id].index(stage)
            fut = client.submit(run_stage, st, str(out), stage, job,
                                seconds[st.statue_id] if stage == "catalogue" else None,
                                key=f"{stage}-{st.statue_id}-{time.time_ns()}", pure=False,
                                resources=_resources(client, stage, conf), priority=i)  # finish statues first
            pending[fut.key] = (st, stage)
            running[stage] += 1
            futures.add(fut)

        waiting = list(reversed(todo))

        def start_next() -> None:
            """Start statues while fewer are in flight than the cluster has task slots: a
            worker that finishes a stage then finds that statue's next stage, not another
            statue's reconstruct queued ahead of it, so started statues finish first."""
            slots = max(1, sum(client.nthreads().values()))
            while waiting and len(pending) < slots:
                st = waiting.pop()
                records.update(st.statue_id, status="running",
                               attempts=int(records.rows[st.statue_id].get("attempts") or 0) + 1)
                submit(st, plans[st.statue_id][0])

        start_next()
        bar = tqdm(total=len(todo), desc="batch", unit="statue")
        try:
            for fut in futures:
                st, stage = pending.pop(fut.key)
                running[stage] -= 1
                sid = st.statue_id
                try:
                    rec = fut.result()
                except Exception as exc:  # the worker died (memory limit) or the task was lost
                    from .tasks import error_line
                    rec = {"ok": False, "stage": stage, "error": f"worker lost: {error_line(exc)}",
                           "seconds": 0.0}
                seconds[sid][stage], cpu[sid][stage] = rec["seconds"], rec.get("cpu_s")
                stage_cols = {**{f"seconds_{k}": v for k, v in seconds[sid].items()},
                              **{f"cpu_{k}": v for k, v in cpu[sid].items()}}
                fields = dict(stage=stage, duration_s=sum(seconds[sid].values()),
                              cpu_s=sum(v or 0.0 for v in cpu[sid].values()),
                              peak_rss_mb=max(rec.get("peak_rss_mb") or 0,
                                              records.rows[sid].get("peak_rss_mb") or 0),
                              worker=rec.get("worker"), **stage_cols)
                nxt = plans[sid].index(stage) + 1
                if not rec["ok"]:
                    records.update(sid, status="failed", error=rec["error"], **fields)
                    bar.update(1)
                    logger.warning("batch: %s failed in %s: %s", sid, stage, rec["error"])
                elif nxt == len(plans[sid]):
                    records.update(sid, status="ok", error=None, **fields)
                    bar.update(1)
                else:
                    records.update(sid, **fields)
                    submit(st, plans[sid][nxt])
                if not rec["ok"] or nxt == len(plans[sid]):
                    records.save()
                    start_next()
                counts = {s: n for s, n in running.items() if n}  # stage tasks submitted, not yet back
                bar.set_postfix_str(" ".join(f"{s} {n}" for s, n in counts.items())
                                    + f" failed {sum(r.get('status') == 'failed' for r in records.rows.values())}")
        finally:
            bar.close()
            for sid, row in records.rows.items():  # interrupted: what ran is recorded, rest is pending
                if row.get("status") == "running":
                    row["status"] = "pending"
            records.save()
    logger.info("batch: %d statue(s) in %.1f s", len(todo), time.perf_counter() - t_start)
    echo(summary_text(records, statues))
    return records.path


def summary_text(records: Records, statues: list[Statue]) -> str:
    """The final table: one line per statue of the collection, then the counts."""
    import pandas as pd

    ids = [s.statue_id for s in statues]
    table = pd.DataFrame([records.rows.get(i, {"statue_id": i, "status": "pending"}) for i in ids])
    table = table.reindex(columns=["statue_id", "status", "stage", "duration_s", "error"])
    table["error"] = table["error"].fillna("").astype(str).str.slice(0, 80)
    counts = table["status"].value_counts().to_dict()
    return (table.to_string(index=False, float_format=lambda v: f"{v:.1f}") + "\n"
            + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())))
