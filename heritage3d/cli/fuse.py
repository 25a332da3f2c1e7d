"""Commands ``fuse``, ``export``, ``evaluate`` and ``run``."""
from __future__ import annotations

from pathlib import Path

import click

from ..evaluate import EvaluateConfig
from ..export import ExportConfig
from ..fuse.config import FuseConfig
from ..pipeline import RunConfig
from .options import configured, workspace_option

_dir = click.Path(exists=True, file_okay=False, path_type=Path)
_file = click.Path(exists=True, dir_okay=False, path_type=Path)


@click.command("fuse", short_help="Fuse labelled masks and depth maps into the indexed 3D model.")
@workspace_option("Workspace with dense/ (from reconstruct). [required]")
@click.option("--segments", type=_dir, default=None, help="Segment stage output (probs/*.npz).")
@click.option("--annotations", type=_file, default=None, help="COCO annotations or results of the views.")
@click.option("--prior-dir", type=_dir, default=None,
              help="A pose prior's output (`heritage3d prior`), combined with the masks; default SEG/prior.")
@click.option("--overwrite", is_flag=True, help="Replace an existing WS/model (needed when options changed).")
@configured(FuseConfig)
def fuse(workspace, segments, annotations, prior_dir, overwrite, conf):
    """Label every 3D point of WORKSPACE from the masks of all views and write the
    indexed model WS/model (points.ply, labels.json, parts.csv/.parquet, clouds/, manifest.json)."""
    from ..fuse import main
    from ..index import read_model
    from ..pipeline import summary

    path = main(conf, workspace, segments=segments, annotations=annotations, overwrite=overwrite, prior=prior_dir)
    model = read_model(path)
    click.echo(summary(model.parts))
    frame, sides = model.manifest.get("frame"), model.manifest.get("sides") or {}
    if frame:
        click.echo(f"frame: up from {frame['up_source']}, front from {frame['front_source']}")
    if sides.get("mode") == "3d":
        click.echo(f"sides (3D): {len(sides.get('instances', []))} hand/leg instances, "
                   f"{sides.get('disagreements', 0)} differ from the 2D votes, "
                   f"{sides.get('low_confidence', 0)} low-confidence")
    if sides.get("fallback"):
        click.echo(f"sides fallback: {sides['fallback']}")
    click.echo(f"wrote {path}")


@click.command("export", short_help="Export the indexed model: PLY, LAS/LAZ, E57, STL/3MF, GLB, IIIF, deposit.")
@workspace_option("Workspace with the indexed model (from fuse). [required]")
@click.option("--overwrite", is_flag=True, help="Replace what an earlier export with other options wrote.")
@configured(ExportConfig)
def export(workspace, overwrite, conf):
    """Write WS/exports/: points.ply, points.las|.laz|.e57, parts/<part>.stl|.3mf, model.glb,
    iiif/manifest.json (the parts on every photo), deposit/ + deposit.zip (a BagIt archive
    deposit), and export.json: the options and model they were made from."""
    from ..export import main

    folders: dict[Path, int] = {}  # iiif/ and deposit/ hold many files: one line each
    exports = Path(workspace) / "exports"
    for p in main(conf, workspace, overwrite=overwrite):
        top = next((d for d in (exports / "iiif", exports / "deposit") if p.is_relative_to(d)), None)
        if top is None:
            click.echo(f"wrote {p}")
        else:
            folders[top] = folders.get(top, 0) + 1
    for d, n in folders.items():
        click.echo(f"wrote {d}/ ({n} files)")


@click.command("evaluate", short_help="Compare the model with synth ground truth.")
@workspace_option("Workspace with the indexed model (from fuse). [required]")
@click.option("--gt", type=_dir, required=True, help="A `heritage3d synth` output folder (or its gt/).")
@click.option("--json", "json_out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Report path (default WS/report/evaluate.json).")
@configured(EvaluateConfig)
def evaluate(workspace, gt, json_out, conf):
    """Camera errors, cloud accuracy/completeness/F-score, 3D part IoU and 2D mask IoU."""
    from ..evaluate import format_report, main

    click.echo(format_report(main(conf, workspace, gt, json_out)))


@click.command("run", short_help="Photos -> indexed model and exports in one command (resumable).")
@click.argument("images", type=_dir)
@workspace_option("Workspace folder to write (created). [required]", exists=False)
@click.option("--model", type=_file, default=None,
              help="Segmenter checkpoint (from `heritage3d train`); default: the default segmenter once "
                   "trained (`heritage3d train-default`), until then the pose prior alone.")
@click.option("--annotations", type=_file, default=None, help="COCO masks of the photos instead of a model.")
@click.option("--overwrite", is_flag=True, help="Redo every stage (needed when options changed).")
@configured(RunConfig, exclude=("export.formats", "fuse.prior"))
def run(images, workspace, model, annotations, overwrite, conf):
    """reconstruct -> segment -> fuse -> index -> export; prints the part table. Options of
    a stage are --STAGE.OPTION (or a STAGE: section of --config); all are checked, and the
    checkpoint too, before the first stage starts."""
    from ..pipeline import run as run_pipeline
    from ..pipeline import summary

    parts = run_pipeline(images, workspace, model=model, annotations=annotations, conf=conf, overwrite=overwrite)
    click.echo(summary(parts))


COMMANDS = [fuse, export, evaluate, run]
