"""Command ``frames``: select the frames of a video (or a large photo set) worth reconstructing."""
from __future__ import annotations

from pathlib import Path

import click

from ..capture import CaptureConfig
from .options import configured


@click.command("frames", short_help="Select sharp, diverse frames of a video or a large photo set.")
@click.argument("source", type=click.Path(path_type=Path))
@click.option("-o", "--out", "out", type=click.Path(path_type=Path), required=True,
              help="Folder for the selected frames (video frames as frame_0000.jpg... by decode index).")
@click.option("--masks", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="Statue masks: a segment folder (probs/) or a folder of label/binary PNGs named after "
              "the frames. Gives the sharpness ROI and rejects frames where the statue leaves the frame.")
@click.option("--report", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Write per-frame scores and the selection to this JSON file.")
@click.option("--overwrite", is_flag=True, help="Replace a non-empty output folder.")
@configured(CaptureConfig)
def frames(source, out, masks, report, overwrite, conf):
    """Select frames of SOURCE (a video file or a folder of photos) into the --out folder,
    scoring sharpness as the variance of a Laplacian of Gaussian on the statue's region."""
    from ..capture import main
    from ..core.io import image_names

    path = main(conf, source, out, masks=masks, overwrite=overwrite, report=report)
    click.echo(f"wrote {len(image_names(path))} frames to {path}")


COMMANDS = [frames]
