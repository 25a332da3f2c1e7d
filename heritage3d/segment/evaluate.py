"""COCO mAP (bbox and segm) of a segmentation model on a labelled image set (pycocotools COCOeval)."""
from __future__ import annotations

import contextlib
import io
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from .. import logger
from ..core.coco import encode_mask
from ..core.errors import InputError
from ..core.labels import BACKGROUND, BODY, LabelSchema, load_schema
from .config import EvaluateSegConfig
from .data import CocoSegmentation, coco_api, read_coco, read_image
from .model import class_names, load_model, resolve_device, zoom_labels
from .predict import full_mask, infer, label_map, probability_maps

SUMMARY = ("AP", "AP50", "AP75", "APs", "APm", "APl")


def detections(model, arch: dict, dataset: CocoSegmentation, device, batch_size: int = 4,
               mask_threshold: float = 0.5, progress: bool = True,
               zoom: tuple[int | None, int | None] = (None, None)) -> list[dict]:
    """COCO results for every image of ``dataset``, category ids from the dataset's own file
    (``zoom``: the model labels of the zoomed passes, see ``model.zoom_labels``)."""
    label_to_cat = {lab: cat for cat, lab in dataset.cat_to_label.items()}
    results = []
    model.eval()
    for start in tqdm(range(0, len(dataset), batch_size), desc="evaluate", unit="batch",
                      disable=not progress, leave=False):
        ims = dataset.images[start:start + batch_size]
        rgbs = [read_image(dataset.root / im["file_name"]) for im in ims]
        for im, det in zip(ims, infer(model, rgbs, device, arch, *zoom)):
            for m, lab, s, b in zip(det["masks"], det["labels"], det["scores"], det["boxes"]):
                if int(lab) not in label_to_cat:  # a class this file has no category for
                    continue
                rle = encode_mask(full_mask(m, det["size"]) >= mask_threshold)
                results.append({"image_id": int(im["id"]), "category_id": label_to_cat[int(lab)],
                                "segmentation": rle, "score": float(s),
                                "bbox": [float(b[0]), float(b[1]), float(b[2] - b[0]), float(b[3] - b[1])]})
    return results


def coco_metrics(gt_data: dict, results: list[dict], image_ids: list[int]) -> dict:
    """COCOeval for bbox and segm -> {"bbox_AP": .., "bbox_AP50": .., "segm_AP_face": .., ...}.
    Per-class AP is the mean precision over IoU 0.5:0.95 (area all, 100 detections); NaN
    where the class has no ground truth in these images."""
    from pycocotools.cocoeval import COCOeval

    gt = coco_api(gt_data)
    cats = {c["id"]: c["name"] for c in gt_data["categories"]}
    out: dict[str, float] = {}
    for kind in ("bbox", "segm"):
        if not results:
            out.update({f"{kind}_{k}": 0.0 for k in SUMMARY})
            out.update({f"{kind}_AP{t}_{n}": 0.0 for n in cats.values() for t in ("", "50")})
            continue
        with contextlib.redirect_stdout(io.StringIO()):
            dt = gt.loadRes([dict(r) for r in results])
            ev = COCOeval(gt, dt, kind)
            ev.params.imgIds = sorted(image_ids)
            ev.evaluate()
            ev.accumulate()
            ev.summarize()
        out.update({f"{kind}_{k}": float(v) for k, v in zip(SUMMARY, ev.stats[:6])})
        prec = ev.eval["precision"]  # (T, R, K, A, M)
        for k, cat in enumerate(ev.params.catIds):
            for key, p in ((f"{kind}_AP_{cats[cat]}", prec[:, :, k, 0, -1]),
                           (f"{kind}_AP50_{cats[cat]}", prec[0, :, k, 0, -1])):  # T index 0: IoU 0.5
                p = p[p > -1]
                out[key] = float(p.mean()) if p.size else float("nan")
    return out


def evaluate_model(model, arch: dict, dataset: CocoSegmentation, device, batch_size: int = 4,
                   mask_threshold: float = 0.5, progress: bool = True,
                   zoom: tuple[int | None, int | None] = (None, None)) -> dict:
    results = detections(model, arch, dataset, device, batch_size, mask_threshold, progress, zoom)
    keep = set(dataset.ids)
    gt = {**dataset.data, "images": [im for im in dataset.data["images"] if int(im["id"]) in keep],
          "annotations": [a for a in dataset.data["annotations"] if int(a["image_id"]) in keep]}
    return coco_metrics(gt, results, dataset.ids)


def format_table(metrics: dict, schema: LabelSchema) -> str:
    """The mAP table ``evaluate-seg`` prints."""
    lines = [f"{'':10s}" + "".join(f"{k:>8s}" for k in SUMMARY)]
    for kind in ("bbox", "segm"):
        lines.append(f"{kind:10s}" + "".join(f"{metrics[f'{kind}_{k}']:8.3f}" for k in SUMMARY))
    lines.append("")
    lines.append(f"{'class':14s}{'bbox AP':>9s}{'AP50':>8s}{'segm AP':>9s}{'AP50':>8s}")
    nan = float("nan")
    for name in class_names(schema)[1:]:
        vals = [metrics.get(f"{kind}_AP{t}_{name}", nan) for kind in ("bbox", "segm") for t in ("", "50")]
        lines.append(f"{name:14s}{vals[0]:9.3f}{vals[1]:8.3f}{vals[2]:9.3f}{vals[3]:8.3f}")
    return "\n".join(lines)


def main(cfg: EvaluateSegConfig | dict | None, model: Path, images: Path, annotations: Path) -> dict:
    """COCO mAP of ``model`` on the images of ``annotations`` (found in ``images``)."""
    cfg = EvaluateSegConfig.from_dict(cfg)
    logger.info("evaluate-seg %s on %s / %s, conf %s", model, images, annotations, cfg)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    schema = load_schema(cfg.labels) if cfg.labels else None
    net, schema, arch = load_model(Path(model), schema, device)
    data = read_coco(Path(annotations))
    ds = CocoSegmentation(Path(images), data, schema, source=str(annotations))
    if not data["annotations"]:
        raise InputError(f"{annotations}: no annotations to evaluate against")
    metrics = evaluate_model(net, arch, ds, device, cfg.batch_size, cfg.mask_threshold,
                             zoom=zoom_labels(net.train_args, schema, cfg.zoom, cfg.head_zoom))
    metrics["images"] = len(ds)
    return {k: (round(v, 4) if isinstance(v, float) and np.isfinite(v) else v) for k, v in metrics.items()}


def predicted_statue(det: dict, schema: LabelSchema, prob_threshold: float = 0.05) -> np.ndarray:
    """One image's detections -> (H, W) bool statue mask at full size: pixels whose most likely
    class is the statue or one of its parts (background and parts outside the statue,
    such as a plinth, excluded)."""
    n = len(schema.parts)
    probs = probability_maps(det, n, n + 1, prob_threshold)
    ids = np.array([BACKGROUND, BODY, *schema.part_ids])
    mask = schema.statue_mask(label_map(probs, ids)).astype(np.uint8)
    h, w = det["size"]
    return cv2.resize(mask, (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)


def statue_iou(cfg: EvaluateSegConfig | dict | None, model: Path, images: Path, masks: Path) -> dict:
    """Statue IoU of ``model`` against binary statue masks (``masks/<image stem>.<ext>``,
    non-zero = statue; the plinth is not statue): a check of real photos that needs no
    part labels. -> {"images": n, "statue_IoU": mean over images, "per_image": {name: IoU}}."""
    from ..core.io import image_names

    cfg = EvaluateSegConfig.from_dict(cfg)
    images, masks = Path(images), Path(masks)
    if not masks.is_dir():
        raise InputError(f"{masks}: masks folder not found")
    by_stem = {Path(n).stem: n for n in image_names(masks)}
    names = [n for n in image_names(images) if Path(n).stem in by_stem] if images.is_dir() else []
    if not names:
        raise InputError(f"{masks}: no mask named like an image of {images}")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    net, schema, arch = load_model(Path(model), load_schema(cfg.labels) if cfg.labels else None, device)
    zoom = zoom_labels(net.train_args, schema, cfg.zoom, cfg.head_zoom)
    per_image = {}
    for name in tqdm(names, desc="statue IoU", unit="image"):
        gt_path = masks / by_stem[Path(name).stem]
        gt = cv2.imread(str(gt_path), cv2.IMREAD_GRAYSCALE)
        if gt is None:
            raise InputError(f"{gt_path}: cannot decode mask")
        rgb = read_image(images / name)
        if gt.shape != rgb.shape[:2]:
            raise InputError(f"{gt_path}: mask is {gt.shape[1]}x{gt.shape[0]} but {name} is "
                             f"{rgb.shape[1]}x{rgb.shape[0]}")
        pred = predicted_statue(infer(net, [rgb], device, arch, *zoom)[0], schema)
        gt = gt > 0
        union = (pred | gt).sum()
        per_image[name] = round(float((pred & gt).sum() / union), 4) if union else 1.0
    return {"images": len(names), "statue_IoU": round(float(np.mean(list(per_image.values()))), 4),
            "per_image": per_image}
