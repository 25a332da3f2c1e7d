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
"""
from __future__ import annotations

import shutil
from pathlib import Path


from .. import logger
from ..core.config import Config, setting
from ..core.errors import InputError
from ..core.io import read_json, write_json
from ..segment.config import TrainConfig
from ..core.workspace import Workspace


class AdaptConfig(Config, name="adapt"):
    """Options of ``heritage3d adapt``."""

    epochs: int = setting(12, "Fine-tuning epochs.")
    lr_factor: float = setting(1.0, "x the starting model's learning rate.")
    min_score: float = setting(
        0.1, "Part instances with a lower mean vote confidence are ignored (a fused part wins with fuse's "
             "part_share of the votes, so most parts score 0.15-0.4).")
    hflip: float = setting(
        0.0, "Probability of a mirror flip while fine-tuning (off: one statue's left hand is where it is, and a "
             "mirrored photo shows a statue that does not exist).")
    head_crop: float = setting(
        0.25, "Share of the photos cropped to a window around a face, the view of segment's head pass (at most "
              "1 - the model's statue_crop).")
    val_split: float = setting(0.2, "Share of the photos held out for validation.")
    warmup_iters: int = setting(20, "Linear warm-up iterations.", cli=False)
    device: str = setting("auto", "auto, cpu or cuda.")
    threads: int | None = setting(None, "Torch CPU threads.")
    seed: int = setting(0, "Random seed.")
    overwrite: bool = setting(False, "Replace a run already in --out.", cli="flag")
    train: dict = setting({}, "Any other heritage3d train option, given as is (a mapping; --config only).")

    def check(self):
        if self.epochs < 1:
            raise InputError(f"epochs must be at least 1, got {self.epochs}")
        TrainConfig.from_dict(self.train, "train")  # misspelt train options fail here, not after a run


default_conf = AdaptConfig.defaults()  # derived, for reading only


def _checked(conf: dict | None) -> dict:
    return AdaptConfig.resolve(conf)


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


def main(conf: dict | None, workspace: Path, model: Path, out: Path, images: Path | None = None) -> Path:
    """Fine-tune segmenter checkpoint ``model`` on the propagated labels of ``workspace``
    into the run folder ``out``; returns ``out/model.pth``."""
    from ..segment.model import load_checkpoint
    from ..segment.train import main as train

    train_defaults = TrainConfig.defaults()

    conf = _checked(conf)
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
    coco, ignored = training_set(read_json(ann), low, float(conf["min_score"]))
    if not coco["annotations"]:
        raise InputError(f"{ann}: no instances to train on")
    folder = _images_for(coco, ws, images)
    ckpt, _ = load_checkpoint(model)
    recipe = {k: v for k, v in (ckpt.get("args") or {}).items() if k in train_defaults}
    recipe.update({"weights": str(model.resolve()), "epochs": int(conf["epochs"]),
                   "lr": float(recipe.get("lr", train_defaults["lr"])) * float(conf["lr_factor"]),
                   "hflip": float(conf["hflip"]),
                   "head_crop": min(float(conf["head_crop"]), 1 - float(recipe.get("statue_crop") or 0)),
                   "val_split": float(conf["val_split"]), "warmup_iters": int(conf["warmup_iters"]),
                   "device": conf["device"], "threads": conf["threads"], "seed": int(conf["seed"]),
                   "overwrite": bool(conf["overwrite"]), "resume": False, **conf["train"]})
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    train_file = write_json(out / "adapt_train.json", coco)
    # the front this fusion found stays right for the statue; the adapted model's faces may not find it
    frame = ws.model / "frame.json"
    if frame.exists():
        shutil.copyfile(frame, out / "frame.json")
    write_json(out / "adapt.json", {"workspace": str(ws.root.resolve()), "start_model": str(model.resolve()),
                                    "images": str(folder.resolve()), "instances": len(coco["annotations"]),
                                    "ignored_instances": ignored, "conf": conf, "train_conf": recipe})
    logger.info("adapt: %d instances (%d ignored) on %d photos, from %s", len(coco["annotations"]), ignored,
                len(coco["images"]), model)
    return train(recipe, folder, train_file, out)
