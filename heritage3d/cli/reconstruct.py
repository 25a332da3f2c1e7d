"""Command ``reconstruct``: photos -> calibrated cameras and filtered depth maps."""
from __future__ import annotations

from pathlib import Path

import click

from ..reconstruct.config import ReconstructConfig
from .options import configured, workspace_option


@click.command("reconstruct", short_help="Photos -> calibrated cameras and filtered depth maps.")
@click.argument("images", type=click.Path(path_type=Path))
@workspace_option("Workspace folder (database.db, sparse/, dense/, report/). [required]", exists=False)
@click.option("--overwrite", is_flag=True, help="Redo every step.")
@configured(ReconstructConfig)
def reconstruct(images, workspace, overwrite, conf):
    """Structure from motion (pycolmap), undistortion and per-view dense depth maps of the
    photos in IMAGES, written into a COLMAP-compatible workspace; steps done with the same
    options and photos are skipped on a rerun, other ones are refused (--overwrite redoes).
    Prints the SfM/depth diagnostics at the end."""
    from ..core.io import read_json
    from ..core.workspace import Workspace
    from ..reconstruct import main
    from ..reconstruct.report import table

    ws = Workspace(main(conf, images, workspace, overwrite=overwrite))
    click.echo(table(read_json(ws.sfm_report)))
    click.echo(f"wrote {ws.root}")


COMMANDS = [reconstruct]
