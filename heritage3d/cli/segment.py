"""Commands of the segmentation stage: ``train``, ``segment``, ``evaluate-seg``."""
from __future__ import annotations

from pathlib import Path


import click

from ..core.config import Config, setting
from ..core.errors import InputError
from ..segment.config import EvaluateSegConfig, PredictConfig, TrainConfig
from .options import configured

_PATH = click.Path(path_type=Path)


class TrainJob(Config, name="train"):
    """``train``'s options (its ``train`` section, spelt beside the paths) plus its paths,
    so that a --config file can hold a whole run."""

    train: TrainConfig = setting(TrainConfig, "Training options.", cli="flat")
    images: str | None = setting(None, "Folder of the photos named in the annotations (required).")
    annotations: str | None = setting(None, "COCO instances JSON for training: CVAT, Labelme, synth (required).")
    val_annotations: str | None = setting(None, "COCO JSON for validation (default: --val-split of the "
                                                "training images).")
    out: str | None = setting(None, "Run folder: checkpoints, metrics.csv, curves.png, model.pth (required).")


@click.command("train", short_help="Train the part segmenter (Mask R-CNN) on COCO-labelled photos.")
@configured(TrainJob)
def train(conf):
    """Fine-tune (or train from scratch) Mask R-CNN on COCO-labelled statue photos.
    Every option may come from --config; see training/README.md for recipes."""
    from ..segment import train as stage
    from ..segment.default import fine_tune_conf

    for k in ("images", "annotations", "out"):
        if not getattr(conf, k):
            raise InputError(f"train: --{k} is required (on the command line or in --config)")
    model = stage.main(fine_tune_conf(conf.train), Path(conf.images), Path(conf.annotations), Path(conf.out),
                       Path(conf.val_annotations) if conf.val_annotations else None)
    click.echo(f"wrote {model}")


@click.command("segment", short_help="Per-view part masks and class probabilities with a trained model.")
@click.argument("images", type=_PATH)
@click.option("--model", type=_PATH, default=None,
              help="RUN/model.pth (or a checkpoint.pth); default: the default segmenter.")
@click.option("--out", type=_PATH, required=True, help="Segments folder to write.")
@click.option("--prior/--no-prior", default=True,
              help="Also run the pose prior into OUT/prior (fuse combines it). [default: prior]")
@configured(PredictConfig)
def segment(images, model, out, prior, conf):
    """Segment every photo in IMAGES: COCO instances (RLE), per-pixel class probabilities
    (probs/<stem>.npz) and colour previews, into OUT (format: docs/segment.md); with the
    pose prior, its probabilities in OUT/prior (docs/prior.md)."""
    from ..segment import predict

    out = predict.main(conf, _model_or_default(model), images, out)
    if prior:
        from ..prior import main as run_prior
        run_prior(None, images, out / "prior")
    click.echo(f"wrote {out}")


@click.command("train-default", short_help="Train the default segmenter once (cached), for run and segment.")
def train_default():
    """Train the default segmenter on synthetic statue photos (minutes on a CPU), cached
    under ~/.cache/heritage3d; `run` uses it with the pose prior from then on."""
    from ..segment.default import segmenter

    click.echo(f"default segmenter: {segmenter()}")


@click.command("evaluate-seg", short_help="COCO mAP, or statue IoU against binary masks, of a segmenter.")
@click.option("--model", type=_PATH, default=None, help="RUN/model.pth (default: the default segmenter).")
@click.option("--images", type=_PATH, required=True, help="Folder of the photos.")
@click.option("--annotations", type=_PATH, help="COCO instances JSON (ground truth): COCO mAP.")
@click.option("--masks", type=_PATH, help="Folder of binary statue masks named like the photos (non-zero = "
                                         "statue, plinth excluded): statue IoU, no part labels needed.")
@click.option("--json", "json_out", type=_PATH, help="Also write the metrics to this JSON file.")
@configured(EvaluateSegConfig)
def evaluate_seg(model, images, annotations, masks, json_out, conf):
    """Print the COCO mAP table (AP, AP50, AP75, small/medium/large; per-class AP) against
    --annotations, or the statue IoU per photo against --masks."""
    from ..core.io import write_json
    from ..segment import evaluate
    from ..segment.model import load_checkpoint

    if (annotations is None) == (masks is None):
        raise InputError("evaluate-seg: give exactly one of --annotations or --masks")
    model = _model_or_default(model)
    if masks is not None:
        metrics = evaluate.statue_iou(conf, model, images, masks)
        for name, iou in metrics["per_image"].items():
            click.echo(f"{name:40s} statue IoU {iou:.3f}")
        click.echo(f"{metrics['images']} images, mean statue IoU {metrics['statue_IoU']:.3f}")
    else:
        metrics = evaluate.main(conf, model, images, annotations)
        _, schema = load_checkpoint(model)
        click.echo(f"{metrics['images']} images, {annotations}")
        click.echo(evaluate.format_table(metrics, schema))
    if json_out:
        write_json(json_out, metrics)


def _model_or_default(model: Path | None) -> Path:
    """--model, or the default segmenter (trained on first use; its path is printed)."""
    if model is not None:
        return model
    from ..segment.default import segmenter
    path = segmenter()
    click.echo(f"segmenter: {path} (the default; --model to use another)", err=True)
    return path


COMMANDS = [train, train_default, segment, evaluate_seg]
