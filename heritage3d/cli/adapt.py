"""Command ``adapt``: fine-tune the segmenter on a statue's propagated labels."""
from __future__ import annotations

from pathlib import Path

import click

from ..anatomy.adapt import AdaptConfig
from .options import configured, workspace_option

_dir = click.Path(exists=True, file_okay=False, path_type=Path)


@click.command("adapt", short_help="Fine-tune the segmenter on one statue's propagated 3D labels.")
@workspace_option("Workspace with the indexed model and its propagated labels (from fuse). [required]")
@click.option("--model", type=click.Path(exists=True, dir_okay=False, path_type=Path), required=True,
              help="The segmenter checkpoint to start from (model.pth).")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Run folder (RUN/model.pth, metrics, adapt_train.json).")
@click.option("--images", type=_dir, default=None,
              help="The original photos (default: WS/dense/images when they have the photos' size).")
@configured(AdaptConfig)
def adapt(workspace, model, out, images, conf):
    """Fine-tune MODEL on the workspace's propagated labels (WS/model/annotations.json, written by
    fuse), ignoring low-confidence instances; then `heritage3d segment` with OUT/model.pth and
    `heritage3d fuse --frame OUT/frame.json` on the same workspace (the front found before)."""
    from ..anatomy.adapt import main

    path = main(conf, workspace, model, out, images=images)
    click.echo(f"wrote {path}")


COMMANDS = [adapt]
