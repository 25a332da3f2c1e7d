"""``heritage3d adapt WS --model M --out RUN``: fine-tune the segmenter on one statue's
propagated labels (``WS/model/annotations.json``, :mod:`.propagate`).

The propagated COCO file is filtered into ``RUN/adapt_train.json``: the ``statue``
instance and every part instance are kept, except that a part whose 3D side is
low-confidence (part table ``side_low_confidence``) or whose mean vote confidence is
below ``min_score`` is marked ``iscrowd`` (the trainer leaves crowd instances out of
the targets: those pixels teach nothing rather than something wrong). Training
starts from the weights of ``M`` with its own recipe (architecture, image size), at
``lr_factor`` x its learning rate for ``epochs`` epochs, without mirror flips (``hflip``)
and with a share of head windows (``head_crop``), ``val_split`` of the views held out;
it is :func:`heritage3d.segment.train.main`. The fusion's statue frame is copied to
``RUN/frame.json``. Afterwards ``segment`` with ``RUN/model.pth`` and ``fuse --frame
RUN/frame.json`` on the same workspace (or ``heritage3d run`` anew).

``RUN/adapt.json`` is the stage's rerun record (options, the sha256 of the starting
model, the propagated labels, the part table and the photos, version): saved before
training (``complete`` false) and after it; a rerun with the same ones skips a finished
run and trains a killed one again, other ones are refused naming what changed.
"""
from __future__ import annotations

import shutil
from pathlib import Path


from .. import logger
from ..core.config import Config, setting
from ..core.errors import InputError
from ..core.io import read_json, write_json
from ..core.reruns import Rerun, file_record, files_record
from ..core.workspace import Workspace
from ..segment.config import TrainConfig


class AdaptConfig(Config, name="adapt"):
    """Options of ``heritage3d adapt``."""

    epochs: int = setting(12, "Fine-tuning epochs.")
    lr_factor: float = setting(1.0, "x the starting model's learning rate.")
    min_score: float = setting(
        0.1, "Part instances with a lower mean vote confidence are ignored (a fused part wins with fuse's "
             "part_share of the votes, so its confidence is well below 1).")
    hflip: float = setting(
        0.0, "Probability of a mirror flip while fine-tuning (off: one statue's left hand is where it is, and a "
             "mirrored photo shows a statue that does not exist).")
    head_crop: float = setting(
        0.25, "Share of the photos cropped to a window around a face, the view of segment's head pass (at most "
              "1 - the model's statue_crop).")
    val_split: float = setting(0.2, "Share of the photos held out for validation.")
    warmup_iters: int = setting(20, "Linear warm-up iterations.", cli=False)
    seed: int = setting(0, "Random seed.")
    device: str = setting("auto", "auto, cpu or cuda.", rerun=False)
    threads: int | None = setting(None, "Torch CPU threads.", rerun=False)
    overwrite: bool = setting(False, "Replace a run already in --out.", cli="flag", rerun=False)
    train: dict = setting({}, "Any other heritage3d train option, given as is (a mapping; --config only).")

    def check(self):
        if self.epochs < 1:
            raise InputError(f"epochs must be at least 1, got {self.epochs}")
        TrainConfig.from_dict(self.train, "train")  # misspelt train options fail here, not after a run


def training_set(coco: dict, parts_low: dict[str, bool], min_score: float) -> tuple[dict, int]:
    """The propagated COCO dict with unreliable part instances marked ``iscrowd``
    (parts_low: part name -> low-confidence side); returns (coco, instances ignored)."""
    out = {**coco, "annotations": []}
    ignored = 0
    for a in coco["annotations"]:
        a = dict(a)
        part = (a.get("attributes") or {}).get("part")
        if part is not None and (parts_low.get(part, False) or float(a.get("score", 1.0)) < min_score):
            a["iscrowd"] = 1
            ignored += 1
        out["annotations"].append(a)
    return out, ignored


def _images_for(coco: dict, ws: Workspace, images: Path | None) -> Path:
    """The folder holding the photos the COCO file describes (their sizes checked)."""
    import cv2

    folder = Path(images) if images else ws.images
    for im in coco["images"][:3]:
        img = cv2.imread(str(folder / im["file_name"]), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(f"{folder}: no image {im['file_name']} (give the photos with --images)")
        if img.shape[:2] != (im["height"], im["width"]):
            raise InputError(f"{folder / im['file_name']}: {img.shape[1]}x{img.shape[0]}, the propagated "
                             f"labels are {im['width']}x{im['height']} (give the original photos with --images)")
    return folder


def recipe(cfg: AdaptConfig, ckpt: dict, model: Path) -> dict:
    """The training options: the starting checkpoint's own recipe (architecture, image
    size, ...) with adapt's fine-tuning settings over it, then ``cfg.train``."""
    known, defaults = TrainConfig.option_names(), TrainConfig()
    out = {k: v for k, v in (ckpt.get("args") or {}).items() if k in known}
    out.update({"weights": str(model.resolve()), "epochs": cfg.epochs,
                "lr": float(out.get("lr", defaults.lr)) * cfg.lr_factor, "hflip": cfg.hflip,
                "head_crop": min(cfg.head_crop, 1 - float(out.get("statue_crop") or 0)),
                "val_split": cfg.val_split, "warmup_iters": cfg.warmup_iters, "device": cfg.device,
                "threads": cfg.threads, "seed": cfg.seed, "overwrite": True, "resume": False, **cfg.train})
    return out


def _inputs(ws: Workspace, model: Path, folder: Path, coco: dict) -> dict:
    """What the run is made from, with sha256: the starting model, labels, part table, photos."""
    photos = [folder / im["file_name"] for im in coco["images"] if (folder / im["file_name"]).is_file()]
    return {"model": file_record(model), "labels": file_record(ws.model / "annotations.json"),
            "parts": file_record(ws.model / "parts.csv"), "photos": files_record(folder, photos)}


def main(cfg: AdaptConfig | dict | None, workspace: Path, model: Path, out: Path, images: Path | None = None) -> Path:
    """Fine-tune segmenter checkpoint ``model`` on the propagated labels of ``workspace``
    into the run folder ``out``; returns ``out/model.pth``."""
    from ..segment.model import load_checkpoint
    from ..segment.train import main as train

    cfg = AdaptConfig.from_dict(cfg)
    ws = Workspace(workspace)
    if not (ws.model / "manifest.json").exists():
        raise InputError(f"{ws.model}: no indexed model (run fuse first)")
    ann = ws.model / "annotations.json"
    if not ann.exists():
        raise InputError(f"{ann}: no propagated labels (run fuse without --no-views)")
    model = Path(model)
    if not model.is_file():
        raise InputError(f"{model}: no segmenter checkpoint")
    import pandas as pd

    parts = pd.read_csv(ws.model / "parts.csv")
    low = {str(r["name"]): str(r.get("side_low_confidence")) == "True" for _, r in parts.iterrows()}
    coco, ignored = training_set(read_json(ann), low, cfg.min_score)
    if not coco["annotations"]:
        raise InputError(f"{ann}: no instances to train on")
    folder = _images_for(coco, ws, images)
    out = Path(out)
    record = Rerun.of("adapt", out / "adapt.json", out, cfg, _inputs(ws, model, folder, coco))
    if record.plan(cfg.overwrite) == "same" and record.saved().get("complete") and (out / "model.pth").exists():
        logger.info("adapt: %s was made with these options and inputs, reused (--overwrite to redo)", out)
        return out / "model.pth"
    train_conf = recipe(cfg, load_checkpoint(model)[0], model)
    out.mkdir(parents=True, exist_ok=True)
    train_file = write_json(out / "adapt_train.json", coco)
    # the front this fusion found stays right for the statue; the adapted model's faces may not find it
    frame = ws.model / "frame.json"
    if frame.exists():
        shutil.copyfile(frame, out / "frame.json")
    facts = {"workspace": str(ws.root.resolve()), "start_model": str(model.resolve()),
             "images": str(folder.resolve()), "instances": len(coco["annotations"]),
             "ignored_instances": ignored, "train_conf": train_conf}
    record.save(**facts, complete=False)
    logger.info("adapt: %d instances (%d ignored) on %d photos, from %s", len(coco["annotations"]), ignored,
                len(coco["images"]), model)
    path = train(train_conf, folder, train_file, out)
    record.save(**facts, complete=True)
    return path
