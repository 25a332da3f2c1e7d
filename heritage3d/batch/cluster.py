"""The Dask side of ``heritage3d batch``: a client on an existing scheduler or a
LocalCluster sized to this machine, and the resources a stage's task asks for."""
from __future__ import annotations

import contextlib
import os

from .. import logger
from ..core.errors import InputError
from .config import BatchConfig
from .tasks import THREAD_VARS


def parse_bytes(value) -> int:
    from dask.utils import parse_bytes as parse
    try:
        return int(parse(value)) if isinstance(value, str) else int(value)
    except (ValueError, TypeError):
        raise InputError(f"--memory-limit: expected bytes or a size like 4GB, got {value!r}") from None


def plan_cluster(cfg: BatchConfig, cores: int | None = None, memory: int | None = None) -> dict:
    """Workers x threads for a LocalCluster on this machine: as many one-statue workers
    as both the cores and the memory allow (whole statues in parallel scale better than
    more threads inside one statue's SfM and plane sweep), each with the machine's
    cores / workers threads, so torch/pycolmap/OMP threads add up to the cores."""
    import psutil

    cores = cores or len(os.sched_getaffinity(0)) or 1
    memory = memory or psutil.virtual_memory().total
    need = parse_bytes(cfg.statue_memory)
    workers = cfg.workers or max(1, min(cores, memory // max(need, 1)))
    threads = cfg.threads or max(1, cores // workers)
    limit = parse_bytes(cfg.memory_limit) if cfg.memory_limit else memory // workers
    return {"workers": workers, "threads": threads, "memory_limit": limit}


@contextlib.contextmanager
def open_client(cfg: BatchConfig):
    """A distributed Client: on ``cfg.scheduler`` (one-line error naming it when it
    does not answer within ``scheduler_timeout``), else on a LocalCluster sized by
    :func:`plan_cluster`. Yields (client, plan); plan["threads"] None = the workers'
    fair share."""
    import logging

    from distributed import Client

    if logger.getEffectiveLevel() > logging.DEBUG:  # the scheduler's INFO lines drown the progress bar
        logging.getLogger("distributed").setLevel(logging.WARNING)
    if not cfg.scheduler:
        with _local_cluster(cfg) as (client, plan):
            yield client, plan
        return
    addr, timeout = cfg.scheduler, cfg.scheduler_timeout
    try:
        client = Client(addr, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as exc:
        why = "no Dask scheduler answered" if not isinstance(exc, ValueError) else str(exc).splitlines()[0]
        raise InputError(f"--scheduler {addr}: {why} within {timeout:g} s") from None
    with client:
        yield client, {"workers": len(client.scheduler_info()["workers"]), "threads": cfg.threads,
                       "memory_limit": None}


@contextlib.contextmanager
def _local_cluster(cfg: BatchConfig):
    import logging

    import dask
    from distributed import Client, LocalCluster

    plan = plan_cluster(cfg)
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
                               memory_limit=plan["memory_limit"], dashboard_address=cfg.dashboard,
                               resources={"MEMORY": plan["memory_limit"]})
        with cluster, Client(cluster) as client:
            yield client, plan


def resources(client, stage: str, cfg: BatchConfig) -> dict | None:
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
        need["MEMORY"] = min(parse_bytes(cfg.statue_memory), offered["MEMORY"])
    return need or None
