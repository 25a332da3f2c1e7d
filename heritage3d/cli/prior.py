"""Commands of the pose prior: ``prior``, ``annotate``, ``install-models``."""
from __future__ import annotations

from pathlib import Path

import click

from ..prior import PriorConfig
from .options import configured

_PATH = click.Path(path_type=Path)


@click.command("prior", short_help="Part probabilities from a pretrained human-body model (no training).")
@click.argument("images", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--out", type=_PATH, required=True, help="Folder to write (the segment stage's format).")
@click.option("--overwrite", is_flag=True, help="Replace a non-empty OUT.")
@configured(PriorConfig)
def prior(images, out, overwrite, conf):
    """Find the human figure in every photo of IMAGES (BlazePose, BlazeFace, hand landmarks)
    and write per-pixel part probabilities, previews and segments.json into OUT; fuse
    reads it with --segments OUT (docs/prior.md)."""
    from ..prior import main

    click.echo(f"wrote {main(conf, images, out, overwrite=overwrite)}")


@click.command("annotate", short_help="A starting COCO training set from unlabelled photos, for CVAT.")
@click.argument("images", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--out", type=_PATH, required=True, help="COCO instances JSON to write (polygons).")
@configured(PriorConfig)
def annotate(images, out, conf):
    """Label the photos of IMAGES with the pose prior and write COCO instances (one polygon
    annotation per part region, plus the statue) that CVAT imports as "COCO 1.0", for a
    person to correct and `heritage3d train` to learn from."""
    from ..prior.annotate import main

    n = main(conf, images, out)
    click.echo(f"wrote {out} ({n} annotations)")


@click.command("install-models", short_help="Put the pose prior's model files in place (from PyPI, once).")
@click.option("--wheel", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="A mediapipe-0.10.21 wheel already downloaded (default: pip downloads it).")
@click.option("--dest", type=_PATH, default=None, help="Folder for the models (default: $HERITAGE3D_MODELS or "
                                                      "~/.cache/heritage3d/models).")
def install_models(wheel, dest):
    """Copy BlazePose, BlazeFace and the hand-landmark model out of the mediapipe 0.10.21
    wheel (Apache-2.0), checked by sha256. Nothing is installed and nothing is
    downloaded at run time; `make install` runs this once."""
    from ..prior.models import install

    click.echo(f"models in {install(dest, wheel)}")


COMMANDS = [prior, annotate, install_models]
