"""Commands of the synthetic data: ``synth``, ``synth-preview``."""
from __future__ import annotations

from pathlib import Path

import click

from ..synth.config import SynthConfig
from .common import parse_size
from .options import configured


@click.command("synth", short_help="Render procedural statue scenes with exact ground truth.")
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--size", default=None, metavar="WxH",
              help="Image size, the config's width and height (default 800x600 scene and video, 640x480 photos).")
@click.option("--overwrite", is_flag=True, help="Replace a non-empty OUT.")
@configured(SynthConfig)
def synth(out, size, overwrite, conf):
    """Render a synthetic statue dataset into OUT: images/ and gt/ (cameras as a COLMAP
    model, z-depth, label maps, COCO annotations, labelled visible surface)."""
    from ..synth import main

    if size is not None:
        w, h = parse_size(size)
        conf = SynthConfig.from_dict({**conf.to_dict(), "width": w, "height": h})
    path = main(conf, out, overwrite=overwrite)
    click.echo(f"wrote {path}")


@click.command("synth-preview", short_help="Check a scanned mesh's region file: a picture in part colours.")
@click.argument("region_file", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--mesh", type=click.Path(exists=True, path_type=Path), default=None,
              help="The mesh file, or the folder holding it (default: the region file's folder).")
@click.option("-o", "--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="PNG to write (default: beside the region file, <stem>.png).")
@click.option("--size", type=click.IntRange(64, 2048), default=360, show_default=True,
              help="Side of each of the four panels (front, left side, back, right side), pixels.")
@click.option("--labels", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Label schema file (default: the bundled heritage3d/core/labels.yaml).")
def synth_preview(region_file, mesh, out, size, labels):
    """Render REGION_FILE's mesh from the front, the statue's left side, the back and its
    right side, coloured by the label schema's palette (anatomical sides are the statue's own)."""
    from ..synth.preview import write_preview

    path = write_preview(region_file, mesh, out or region_file.with_suffix(".png"), labels, size)
    click.echo(f"wrote {path}")


COMMANDS = [synth, synth_preview]
