"""Command ``batch``: a collection of statues on Dask distributed (``heritage3d.batch``)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import click

from ..batch import BatchConfig
from .options import configured


@click.command("batch", short_help="Run a whole collection of statues on Dask distributed (resumable).")
@click.argument("collection", type=click.Path(exists=True, path_type=Path))
@click.option("-o", "--out", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Output: statues/<id>/ workspaces, batch.parquet, catalogue/.")
@click.option("--no-dashboard", is_flag=True, help="Do not start the LocalCluster's dashboard.")
@click.option("--overwrite", is_flag=True, help="Redo every statue (needed when options changed).")
@configured(BatchConfig)
def batch(collection, out, no_dashboard, overwrite, conf):
    """Run every statue of COLLECTION (a folder of photo folders, or a CSV/Parquet
    manifest: statue_id, images, [video], [annotations], [model], [metadata...]) through
    `heritage3d run` into OUT/statues/<id>/, record each in OUT/batch.parquet and its
    parts in OUT/catalogue/. Rerunning skips finished statues and finished stages.
    Per-stage options: a pipeline: section of --config ({reconstruct: {...}, segment: ...,
    fuse: ..., export: ..., capture: ...})."""
    from ..batch import main

    cfg = BatchConfig.from_dict(conf)
    if no_dashboard:
        cfg = dataclasses.replace(cfg, dashboard=None)
    path = main(cfg, collection, out, echo=click.echo, overwrite=overwrite)
    click.echo(f"wrote {path}")


COMMANDS = [batch]
