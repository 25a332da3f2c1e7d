from __future__ import annotations

from pathlib import Path

import click


@click.command("frames", short_help="Select sharp, diverse frames of a video or a large photo set.")
@click.argument("source", type=click.Path(path_type=Path))
@click.option("-o", "--out", "out", type=click.Path(path_type=Path), required=True,
              help="Folder for the selected frames (video frames as frame_0000.jpg... by decode index).")
@click.option("--count", type=int, default=100, show_default=True, help="Frames to select.")
@click.option("--strategy", type=click.Choice(["nth", "best-of-n", "diverse"]), default="diverse",
              show_default=True, help="nth: every n-th frame; best-of-n: sharpest of each n consecutive; "
              "diverse: sharpest per cell of a grid over an embedding (unordered photos too).")
@click.option("--masks", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="Statue masks: a segment folder (probs/) or a folder of label/binary PNGs named after "
              "the frames. Gives the sharpness ROI and rejects frames where the statue leaves the frame.")
@click.option("--mask-kind", type=click.Choice(["auto", "seg", "labels", "binary"]), default="auto",
              show_default=True, help="How to read --masks.")
@click.option("--embedding", type=click.Choice(["isomap", "tsne", "pca"]), default="isomap", show_default=True,
              help="diverse: dimensionality reduction of the frame descriptors.")
@click.option("--dims", type=click.IntRange(2, 3), default=2, show_default=True,
              help="diverse: embedding dimensions.")
@click.option("--report", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Write per-frame scores and the selection to this JSON file.")
@click.option("--overwrite", is_flag=True, help="Replace a non-empty output folder.")
def frames(source, out, count, strategy, masks, mask_kind, embedding, dims, report, overwrite):
    """Select frames of SOURCE (a video file or a folder of photos) into the --out folder,
    scoring sharpness as the variance of a Laplacian of Gaussian on the statue's region."""
    from ..capture import main

    conf = {"count": count, "strategy": strategy, "mask_kind": mask_kind, "embedding": embedding, "dims": dims}
    path = main(conf, source, out, masks=masks, overwrite=overwrite, report=report)
    n = sum(1 for p in path.iterdir() if p.is_file())
    click.echo(f"wrote {n} frames to {path}")


COMMANDS = [frames]
