"""``heritage3d train``: fine-tune (or train from scratch) Mask R-CNN on COCO-labelled photos.

Writes into the run folder ``RUN``::

    checkpoint.pth        latest full checkpoint (model, optimizer, scheduler, scaler, args,
                          epoch, label schema, architecture) - what ``--resume`` reads
    epoch_<NNN>.pth       the same, kept for the last ``keep_checkpoints`` epochs
    metrics.csv           per epoch: lr, train/val losses, COCO bbox/segm AP (+ per class)
    curves.png            training vs validation loss per epoch, and mAP
    model.pth             final weights + architecture + schema (what ``segment`` loads)
"""
from __future__ import annotations

import csv
import math
import random
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from .. import logger
from ..core.errors import InputError
from ..core.io import atomic_file
from ..core.labels import load_schema
from .config import TrainConfig
from .data import AspectRatioBatchSampler, CocoSegmentation, collate, read_coco, split_ids
from .evaluate import evaluate_model
from .model import (COCO_ARCH, build_model, check_arch, check_same_arch, check_schema, class_ids, class_names,
                    default_arch, face_label, load_checkpoint, load_coco_weights, load_state, model_file,
                    resolve_device, statue_label, zoom_labels)
from .transforms import build_transforms

LOSSES = ("loss_classifier", "loss_box_reg", "loss_mask", "loss_objectness", "loss_rpn_box_reg")

def model_arch(cfg: TrainConfig) -> dict:
    """The model architecture of a training config (what ``model.pth`` records)."""
    arch = {k: getattr(cfg, k) for k in default_arch if hasattr(cfg, k)}
    arch["min_size"] = cfg.image_size
    arch["max_size"] = cfg.max_size or math.ceil(cfg.image_size * 5 / 3)
    if cfg.weights == "coco":
        for k, v in COCO_ARCH.items():
            if k in ("backbone",) and arch[k] != v:
                raise InputError(f"--weights coco: torchvision has COCO Mask R-CNN weights for resnet50 only, "
                                 f"not {arch[k]} (use --weights imagenet for its ImageNet backbone)")
            arch[k] = v
    return check_arch(arch)


def lr_factor(cfg: TrainConfig, iters_per_epoch: int):
    """Per-iteration lr multiplier: linear warm-up, then the schedule."""
    total = max(1, cfg.epochs * iters_per_epoch)
    warm = min(cfg.warmup_iters, total // 2)
    steps = [e * iters_per_epoch for e in cfg.lr_steps]

    def f(it: int) -> float:
        w = 1.0 if it >= warm else 0.001 + 0.999 * it / max(1, warm)
        if cfg.schedule == "cosine":
            return w * 0.5 * (1 + math.cos(math.pi * min(1.0, max(0, it - warm) / max(1, total - warm))))
        if cfg.schedule == "step":
            return w * 0.1 ** sum(it >= s for s in steps)
        return w
    return f


def _seed_all(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _worker_init(worker_id: int) -> None:
    s = torch.initial_seed() % 2**31
    random.seed(s)
    np.random.seed(s)


def _unwrap(exc: InputError) -> InputError:
    """A DataLoader worker re-raises InputError with the worker's traceback in the message."""
    line = str(exc).strip().splitlines()[-1]
    return InputError(line.split("InputError: ", 1)[-1])


def train_one_epoch(model, optimizer, scheduler, scaler, loader, device, cfg: TrainConfig, epoch: int) -> dict:
    model.train()
    sums = {k: 0.0 for k in (*LOSSES, "loss")}
    n = 0
    use_amp = scaler is not None
    bar = tqdm(loader, desc=f"epoch {epoch}", unit="it", disable=not cfg.progress, leave=False)
    for images, targets in bar:
        images = [im.to(device) for im in images]
        targets = [{k: (v.to(device) if torch.is_tensor(v) else v) for k, v in t.items()} for t in targets]
        with torch.autocast(device.type, enabled=use_amp):
            losses = model(images, targets)
            loss = sum(losses.values())
        if not torch.isfinite(loss):
            raise InputError(f"training diverged at epoch {epoch} (loss {loss.item()}); lower --lr")
        optimizer.zero_grad(set_to_none=True)
        if use_amp:
            scaler.scale(loss).backward()
            scaler.unscale_(optimizer)
        else:
            loss.backward()
        if cfg.clip_grad:
            torch.nn.utils.clip_grad_norm_([p for p in model.parameters() if p.requires_grad], cfg.clip_grad)
        if use_amp:
            scaler.step(optimizer)
            scaler.update()
        else:
            optimizer.step()
        scheduler.step()
        for k in LOSSES:
            sums[k] += losses[k].detach().item()
        sums["loss"] += loss.detach().item()
        n += 1
        bar.set_postfix(loss=f"{sums['loss'] / n:.3f}", lr=f"{optimizer.param_groups[0]['lr']:.2g}")
    return {k: v / max(n, 1) for k, v in sums.items()}


@torch.no_grad()
def validation_losses(model, loader, device) -> dict:
    """Mean losses on the validation set (model in training mode for the losses; our norm
    layers keep no running statistics, so nothing changes)."""
    model.train()
    sums = {k: 0.0 for k in (*LOSSES, "loss")}
    n = 0
    for images, targets in loader:
        images = [im.to(device) for im in images]
        targets = [{k: (v.to(device) if torch.is_tensor(v) else v) for k, v in t.items()} for t in targets]
        losses = model(images, targets)
        for k in LOSSES:
            sums[k] += float(losses[k])
        sums["loss"] += float(sum(losses.values()))
        n += 1
    return {k: v / max(n, 1) for k, v in sums.items()}


def _write_metrics(path: Path, rows: list[dict]) -> None:
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    with atomic_file(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def read_metrics(path: Path) -> list[dict]:
    """``metrics.csv`` -> rows with numbers as float (epoch as int)."""
    if not Path(path).is_file():
        return []
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        out.append({k: (int(v) if k == "epoch" else float(v) if v not in ("", None) else float("nan"))
                    for k, v in r.items()})
    return out


def plot_curves(rows: list[dict], path: Path) -> None:
    """Training vs validation loss per epoch (left) and COCO AP per epoch (right)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [r["epoch"] for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    a.plot(ep, [r["train_loss"] for r in rows], "o-", label="training loss")
    if any("val_loss" in r for r in rows):
        a.plot(ep, [r.get("val_loss", float("nan")) for r in rows], "s-", label="validation loss")
    for k, style in (("loss_mask", ":"), ("loss_classifier", "--")):
        a.plot(ep, [r[f"train_{k}"] for r in rows], style, alpha=0.6, label=f"train {k}")
    a.set_xlabel("epoch")
    a.set_ylabel("loss")
    a.set_title("L = L_cls + L_box + L_mask + L_rpn")
    a.legend(fontsize=8)
    for k in ("segm_AP", "segm_AP50", "bbox_AP", "bbox_AP50"):
        pts = [(r["epoch"], r[k]) for r in rows if k in r and not math.isnan(r[k])]
        if pts:
            b.plot(*zip(*pts), "o-", label=k)
    b.set_xlabel("epoch")
    b.set_ylabel("COCO AP (validation)")
    b.set_ylim(0, 1)
    if b.lines:
        b.legend(fontsize=8)
    fig.tight_layout()
    with atomic_file(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def _save(obj: dict, path: Path) -> None:
    with atomic_file(path) as tmp:
        torch.save(obj, tmp)


def main(cfg: TrainConfig | dict | None, images: Path, annotations: Path, out: Path,
         val_annotations: Path | None = None) -> Path:
    """Train on the COCO file ``annotations`` (images in ``images``) into the run folder
    ``out``; returns ``out/model.pth``."""
    cfg = TrainConfig.from_dict(cfg)
    if cfg.weights == "default":  # the default segmenter itself trains through this function
        raise InputError("train: weights 'default' must be resolved first "
                         "(heritage3d.segment.default.fine_tune_conf; the train command does it)")
    images, annotations, out = Path(images), Path(annotations), Path(out)
    logger.info("train on %s / %s -> %s, conf %s", images, annotations, out, cfg)
    schema = load_schema(cfg.labels)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    _seed_all(cfg.seed)
    data = _Data(cfg, schema, images, annotations, val_annotations)
    arch = model_arch(cfg)
    model = _start_model(cfg, arch, schema).to(device)
    params = [p for p in model.parameters() if p.requires_grad]
    if cfg.optimizer == "sgd":
        optimizer = torch.optim.SGD(params, lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
    else:
        optimizer = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lr_factor(cfg, len(data.sampler)))
    scaler = torch.amp.GradScaler("cuda") if cfg.amp and device.type == "cuda" else None
    start_epoch, rows = _resume(cfg, out, arch, schema, model, optimizer, scheduler, scaler)
    t0 = time.perf_counter()
    for epoch in range(start_epoch, cfg.epochs + 1):
        rows.append(_epoch(cfg, data, model, arch, device, optimizer, scheduler, scaler, epoch))
        state = {"format": "heritage3d-maskrcnn-1", "model": model.state_dict(),
                 "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
                 "scaler": scaler.state_dict() if scaler is not None else {},
                 "args": cfg.to_dict(), "epoch": epoch, "arch": arch, "schema": schema.to_dict(),
                 "class_names": class_names(schema), "rng": torch.get_rng_state()}
        _save(state, out / f"epoch_{epoch:03d}.pth")
        _save(state, out / "checkpoint.pth")
        for old in sorted(out.glob("epoch_*.pth"))[:-max(1, cfg.keep_checkpoints)]:
            old.unlink()
        _write_metrics(out / "metrics.csv", rows)
        plot_curves(rows, out / "curves.png")
    model_path = out / "model.pth"
    _save(model_file(model, arch, schema, {"args": cfg.to_dict(), "epoch": cfg.epochs}), model_path)
    logger.info("train: %s written (%.0f s)", model_path, time.perf_counter() - t0)
    return model_path


class _Data:
    """The training and validation sets and loaders of a run."""

    def __init__(self, cfg: TrainConfig, schema, images: Path, annotations: Path, val_annotations: Path | None):
        data = read_coco(annotations)
        if val_annotations is not None:
            train_ids, val_data, val_ids = None, read_coco(Path(val_annotations)), None
            val_source = str(val_annotations)
        elif cfg.val_split and len(data["images"]) > 1:
            train_ids, val_ids = split_ids(data, cfg.val_split, cfg.seed)
            val_data, val_source = data, f"{annotations} (val split)"
        else:
            train_ids, val_data, val_ids, val_source = None, None, None, None
        # a flip turns a left hand into a right hand: the mirror map in model labels
        label_of_id = {cid: i for i, cid in enumerate(class_ids(schema)) if i > 0}
        mirror = {label_of_id[a]: label_of_id[b] for a, b in schema.mirror_map().items() if a in label_of_id}
        transforms = build_transforms(cfg, mirror, statue_label(schema), face_label(schema))
        self.train = CocoSegmentation(images, data, schema, transforms, train_ids, source=str(annotations))
        # validated as segment will run it: zoomed when trained on statue crops
        self.zoom = zoom_labels({"statue_crop": cfg.statue_crop}, schema, None)
        if len(self.train) == 0:
            raise InputError(f"{annotations}: no training images")
        val = CocoSegmentation(images, val_data, schema, None, val_ids, source=val_source) \
            if val_data is not None else None
        self.val = val if val is not None and len(val) else None
        gen = torch.Generator().manual_seed(cfg.seed)
        self.sampler = AspectRatioBatchSampler(self.train.aspect_ratios(), cfg.batch_size, True, cfg.seed)
        self.loader = torch.utils.data.DataLoader(self.train, batch_sampler=self.sampler, collate_fn=collate,
                                                  num_workers=cfg.workers, worker_init_fn=_worker_init,
                                                  generator=gen)
        self.val_loader = torch.utils.data.DataLoader(
            self.val, batch_size=cfg.batch_size, shuffle=False, collate_fn=collate,
            num_workers=cfg.workers) if self.val is not None else None


def _start_model(cfg: TrainConfig, arch: dict, schema):
    """The model to train: ``cfg.weights``' starting point (none, imagenet, coco or a checkpoint)."""
    weights = cfg.weights
    model = build_model(arch, len(class_names(schema)), "imagenet" if weights == "imagenet" else None)
    if weights == "coco":
        load_coco_weights(model)
    elif weights not in ("none", "imagenet"):
        ckpt, ckpt_schema = load_checkpoint(Path(weights))
        check_schema(ckpt_schema, schema, Path(weights))
        check_same_arch(ckpt["arch"], arch, Path(weights))
        load_state(model, ckpt["model"], Path(weights))
    return model


def _resume(cfg: TrainConfig, out: Path, arch: dict, schema, model, optimizer, scheduler, scaler):
    """(first epoch, metrics rows so far): a resumed checkpoint's state loaded, or a fresh run
    folder (an existing run is refused without ``overwrite``)."""
    if not cfg.resume:
        if out.exists() and any((out / n).exists() for n in ("checkpoint.pth", "model.pth", "metrics.csv")) \
                and not cfg.overwrite:
            raise InputError(f"{out}: already holds a training run (use --resume or --overwrite)")
        out.mkdir(parents=True, exist_ok=True)
        for old in (out / "model.pth", out / "metrics.csv", *out.glob("epoch_*.pth")):
            old.unlink(missing_ok=True)
        return 1, []
    rpath = out / "checkpoint.pth" if cfg.resume is True else Path(cfg.resume)
    if not rpath.is_file():
        raise InputError(f"--resume: {rpath} not found")
    ckpt, ckpt_schema = load_checkpoint(rpath)
    check_schema(ckpt_schema, schema, rpath)
    check_same_arch(ckpt["arch"], arch, rpath)
    for k in ("optimizer", "scheduler", "epoch"):
        if k not in ckpt:
            raise InputError(f"--resume: {rpath} is a model file, not a training checkpoint")
    load_state(model, ckpt["model"], rpath)
    optimizer.load_state_dict(ckpt["optimizer"])
    scheduler.load_state_dict(ckpt["scheduler"])
    if scaler is not None and ckpt.get("scaler"):
        scaler.load_state_dict(ckpt["scaler"])
    start_epoch = int(ckpt["epoch"]) + 1
    rows = [r for r in read_metrics(out / "metrics.csv") if r["epoch"] < start_epoch]
    if "rng" in ckpt:
        torch.set_rng_state(ckpt["rng"])
    logger.info("resuming from %s at epoch %d", rpath, start_epoch)
    out.mkdir(parents=True, exist_ok=True)
    return start_epoch, rows


def _epoch(cfg: TrainConfig, data: _Data, model, arch, device, optimizer, scheduler, scaler, epoch: int) -> dict:
    """One epoch of training (and validation): its metrics row."""
    data.sampler.set_epoch(epoch)
    te = time.perf_counter()
    try:
        tr = train_one_epoch(model, optimizer, scheduler, scaler, data.loader, device, cfg, epoch)
        row = {"epoch": epoch, "lr": optimizer.param_groups[0]["lr"], **{f"train_{k}": v for k, v in tr.items()}}
        if data.val_loader is not None:
            row.update({f"val_{k}": v for k, v in validation_losses(model, data.val_loader, device).items()})
            if epoch % max(1, cfg.eval_every) == 0 or epoch == cfg.epochs:
                row.update(evaluate_model(model, arch, data.val, device, cfg.batch_size,
                                          progress=cfg.progress, zoom=data.zoom))
    except InputError as exc:
        raise _unwrap(exc) from None
    row["seconds"] = time.perf_counter() - te
    logger.info("epoch %d: loss %.3f%s%s (%.0f s)", epoch, row["train_loss"],
                f", val loss {row['val_loss']:.3f}" if "val_loss" in row else "",
                f", segm AP50 {row['segm_AP50']:.3f}, bbox AP50 {row['bbox_AP50']:.3f}"
                if "segm_AP50" in row else "", row["seconds"])
    return row
