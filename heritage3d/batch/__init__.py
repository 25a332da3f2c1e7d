"""``heritage3d batch``: a whole collection of statues on Dask distributed.

Every statue of the collection (:mod:`.manifest`) becomes the single-statue pipeline
(``heritage3d.pipeline.run``) into ``OUT/statues/<statue_id>/``, one Dask task per
stage (:mod:`.tasks`): ``[capture] -> reconstruct -> [segment] -> fuse -> export ->
catalogue``. The driver (:mod:`.driver`) submits a statue's next stage when the previous
one returns, so statues overlap freely across workers and a failing statue stops only
itself; :mod:`.cluster` sets up the Dask client, :mod:`.records` keeps ``batch.json``
and ``batch.parquet``, :mod:`.catalogue` the catalogue tables.

``OUT`` layout::

    OUT/batch.json                     which collection this OUT belongs to; the batch's options
    OUT/batch.parquet                  one row per statue: status, stage, error, durations
    OUT/statues/<statue_id>/           the statue's workspace (+ batch.log, frames/ for videos)
    OUT/catalogue/{statues,parts,views}/<statue_id>.parquet   (:mod:`.catalogue`)

Resumable: a statue in the catalogue is skipped; any other statue is rerun through
``pipeline.run``, whose stages skip what is already complete in the workspace (SfM,
undistortion, dense and filter of reconstruct separately; segments; model; exports),
so a killed batch loses at most the stages that were running. Failed statues are
skipped until ``retry_failed``, which reruns only them. Other options than the
recorded ones are refused, naming them; ``overwrite`` redoes every statue.
"""
from __future__ import annotations

from .config import BatchConfig
from .driver import main

__all__ = ["BatchConfig", "main"]
