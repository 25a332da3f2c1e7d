"""``heritage3d segment``: per-view part instances and per-pixel class probabilities.

Output folder ``SEG`` (the contract the fusion stage reads; see docs/segment.md)::

    instances.json        COCO results list: file_name, image_id, category_id (schema id),
                          segmentation (RLE, counts str), score, bbox [x, y, w, h]
    images.json           [{id, file_name, width, height}] (pair with instances.json in pycocotools)
    probs/<stem>.npz      probs uint8 (K, H, W) = probability x 255 at full image size;
                          label_ids int32 (K,): 255 background, 0 body, then the part ids
    preview/<stem>.png    colour preview (schema palette over the photo)
    contact_sheet.png     (``sheet``) all previews on one page, with their file names
    segments.json         manifest: model, schema, thresholds, label_ids, images, skipped
                          (photos that could not be decoded, with why)
"""
from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from .. import logger
from ..core.coco import encode_mask
from ..core.errors import InputError
from ..core.io import atomic_dir, write_json
from ..core.labels import BACKGROUND, BODY, LabelSchema, load_schema
from ..core.reruns import Rerun, file_record, files_record
from .config import PredictConfig
from .data import list_images, read_image
from .model import class_ids, load_model, resolve_device, zoom_labels

SHEET_THUMB = 320  # contact-sheet cell size, px


def working_scale(h: int, w: int, min_size: int, max_size: int) -> float:
    """The factor torchvision's transform would resize an (h, w) image by, capped at 1:
    larger photos are shrunk before inference so that masks stay small in memory."""
    return min(1.0, min_size / min(h, w), max_size / max(h, w))


@torch.inference_mode()
def forward(model, images: list[np.ndarray], device, arch: dict) -> list[dict]:
    """One pass of the model over RGB uint8 images (H, W, 3) -> per image ``boxes`` (N, 4)
    x1 y1 x2 y2 in full-size pixels, ``labels`` (N,) model labels, ``scores`` (N,),
    ``masks`` (N, h, w) float32 soft masks at the working size, ``size`` (H, W),
    ``scale`` (working / full, x and y)."""
    tensors, metas = [], []
    for im in images:
        h, w = im.shape[:2]
        s = working_scale(h, w, int(arch["min_size"]), int(arch["max_size"]))
        small = im if s == 1.0 else cv2.resize(im, (max(1, round(w * s)), max(1, round(h * s))),
                                               interpolation=cv2.INTER_AREA)
        tensors.append(torch.from_numpy(np.ascontiguousarray(small)).permute(2, 0, 1).float().div_(255).to(device))
        metas.append(((h, w), small.shape[1] / w, small.shape[0] / h))
    outs = model(tensors)
    res = []
    for o, ((h, w), sx, sy) in zip(outs, metas):
        boxes = o["boxes"].float().cpu().numpy() / np.array([sx, sy, sx, sy], np.float32)
        res.append({"boxes": boxes, "labels": o["labels"].cpu().numpy(), "scores": o["scores"].float().cpu().numpy(),
                    "masks": o["masks"][:, 0].float().cpu().numpy(), "size": (h, w), "scale": (sx, sy)})
    return res


def statue_window(det: dict, statue_label: int, min_score: float = 0.5, margin: float = 0.15,
                  max_area: float = 0.5, max_zoom: float = 3.0) -> tuple[int, int, int, int] | None:
    """The window (x0, y0, x1, y1) full-size pixels worth a second, zoomed pass: the most
    confident statue box, grown by the confident detections that touch it and by
    ``margin`` of its size on each side, at least 1 / ``max_zoom`` of the photo's width
    and height (which bounds the zoomed masks' memory), clipped to the photo. None when
    no statue is found with ``min_score`` or the window covers more than ``max_area`` of
    the photo (too little zoom to gain)."""
    h, w = det["size"]
    ok = det["scores"] >= min_score
    statue = np.flatnonzero(ok & (det["labels"] == statue_label))
    if not len(statue):
        return None
    x0, y0, x1, y1 = det["boxes"][statue[np.argmax(det["scores"][statue])]]
    for bx0, by0, bx1, by1 in det["boxes"][ok]:
        if bx0 <= x1 and bx1 >= x0 and by0 <= y1 and by1 >= y0:  # overlapping or touching
            x0, y0, x1, y1 = min(x0, bx0), min(y0, by0), max(x1, bx1), max(y1, by1)

    def span(a, b, full):  # grown by the margin, at least full / max_zoom, inside [0, full]
        half = max((b - a) * (0.5 + margin), full / (2 * max_zoom))
        c = min(max((a + b) / 2, half), full - half)
        return max(0, int(c - half)), min(full, int(np.ceil(c + half)))

    (wx0, wx1), (wy0, wy1) = span(x0, x1, w), span(y0, y1, h)
    if (wx1 - wx0) * (wy1 - wy0) > max_area * h * w:
        return None
    return wx0, wy0, wx1, wy1


def paste_window(det: dict, window: tuple[int, int, int, int], size: tuple[int, int],
                 scale: tuple[float, float] | None = None) -> dict:
    """Detections of the crop ``window`` (x0, y0, x1, y1) of a photo of ``size`` (H, W) ->
    the same detections in the whole photo: boxes shifted, masks (N, h, w) zero-padded to
    the whole photo at the crop's (finer) working scale, or at ``scale`` (x, y: working /
    full pixels) where given (masks resized)."""
    x0, y0, x1, y1 = window
    sx, sy = scale or det["scale"]
    h, w = size
    ch, cw = max(1, round(h * sy)), max(1, round(w * sx))
    oy, ox = min(round(y0 * sy), ch - 1), min(round(x0 * sx), cw - 1)
    wh, ww = max(1, min(round((y1 - y0) * sy), ch - oy)), max(1, min(round((x1 - x0) * sx), cw - ox))
    masks = np.zeros((len(det["masks"]), ch, cw), np.float32)
    for k, m in enumerate(det["masks"]):
        masks[k, oy:oy + wh, ox:ox + ww] = m[:wh, :ww] if scale is None else \
            cv2.resize(m, (ww, wh), interpolation=cv2.INTER_AREA)
    return {**det, "boxes": det["boxes"] + np.array([x0, y0, x0, y0], np.float32), "masks": masks, "size": (h, w),
            "scale": (cw / w, ch / h), "window": window}


def head_window(det: dict, face_label: int, min_score: float = 0.3, grow: float = 2.5,
                max_zoom: float = 8.0) -> tuple[int, int, int, int] | None:
    """The window (x0, y0, x1, y1) full-size pixels of the head-sized pass: centred on the
    most confident face box, ``grow`` x its larger side tall (at least 1 / ``max_zoom`` of
    the photo, which bounds the masks' memory) with the photo's aspect ratio, shifted
    inside the photo. None without a face of ``min_score`` or when the window would not
    be smaller than the photo."""
    h, w = det["size"]
    faces = np.flatnonzero((det["labels"] == face_label) & (det["scores"] >= min_score))
    if not len(faces):
        return None
    x0, y0, x1, y1 = det["boxes"][faces[np.argmax(det["scores"][faces])]]
    wh = max(grow * max(x1 - x0, y1 - y0), h / max_zoom)
    ww = wh * w / h
    if wh >= h or ww >= w:
        return None
    cx = min(max((x0 + x1) / 2, ww / 2), w - ww / 2)
    cy = min(max((y0 + y1) / 2, wh / 2), h - wh / 2)
    return int(cx - ww / 2), int(cy - wh / 2), min(w, int(np.ceil(cx + ww / 2))), min(h, int(np.ceil(cy + wh / 2)))


def _with_head(det: dict, head: dict, face_label: int) -> dict:
    """``det`` with its face detections centred in ``head``'s window replaced by ``head``'s
    own (pasted at ``det``'s scale): the close look decides whether a face is there."""
    x0, y0, x1, y1 = head["window"]
    cx, cy = (det["boxes"][:, 0] + det["boxes"][:, 2]) / 2, (det["boxes"][:, 1] + det["boxes"][:, 3]) / 2
    inside = (det["labels"] == face_label) & (cx >= x0) & (cx <= x1) & (cy >= y0) & (cy <= y1)
    new = head["labels"] == face_label
    keys = ("boxes", "labels", "scores", "masks")
    return {**det, **{k: np.concatenate([det[k][~inside], head[k][new]]) for k in keys}}


def infer(model, images: list[np.ndarray], device, arch: dict, statue_label: int | None = None,
          face_label: int | None = None) -> list[dict]:
    """:func:`forward`, then, with ``statue_label`` (the model label of the statue class),
    a second pass over each photo's :func:`statue_window`, whose detections replace the
    first pass's (parts are a few pixels across in a whole photo at the working size;
    zoomed, several times more), then, with ``face_label``, a third over each
    :func:`head_window`, whose faces replace those found there (from behind, a head a few
    pixels across looks like a face). -> as :func:`forward`, plus ``window`` where zoomed
    and ``head_window`` where the head pass ran."""
    dets = forward(model, images, device, arch)
    if statue_label is None:
        return dets
    windows = {i: win for i, d in enumerate(dets) if (win := statue_window(d, statue_label)) is not None}
    for i, det in _crop_pass(model, images, windows, device, arch):
        dets[i] = paste_window(det, windows[i], dets[i]["size"])
    if face_label is None:
        return dets
    heads = {i: win for i, d in enumerate(dets) if (win := head_window(d, face_label)) is not None}
    for i, det in _crop_pass(model, images, heads, device, arch):
        head = paste_window(det, heads[i], dets[i]["size"], dets[i]["scale"])
        dets[i] = {**_with_head(dets[i], head, face_label), "head_window": heads[i]}
    return dets


def _crop_pass(model, images, windows: dict, device, arch):
    """(photo index, detections of the crop) for each ``windows`` (index -> x0, y0, x1, y1)."""
    crops = [images[i][y0:y1, x0:x1] for i, (x0, y0, x1, y1) in windows.items()]
    return zip(windows, forward(model, crops, device, arch) if crops else [])


def full_mask(soft: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Soft mask (h, w) at the working size -> (H, W) float32 at full size."""
    h, w = size
    if soft.shape == (h, w):
        return soft
    return cv2.resize(soft, (w, h), interpolation=cv2.INTER_LINEAR)


def probability_maps(det: dict, n_parts: int, statue_label: int, prob_threshold: float) -> np.ndarray:
    """Detections -> (K, h, w) float32 per-pixel probabilities at the working size, K = parts + 2:
    channel 0 background, 1 body, 2.. parts (model labels 1..n_parts). Each class is the
    max over its detections of score x soft mask; a part implies the statue; parts that
    sum over the statue probability are scaled down so the channels sum to 1."""
    masks = det["masks"]
    h, w = masks.shape[1:] if len(masks) else _working_size(det)
    parts = np.zeros((n_parts, h, w), np.float32)
    statue = np.zeros((h, w), np.float32)
    for m, lab, s in zip(masks, det["labels"], det["scores"]):
        if s < prob_threshold:
            continue
        target = statue if lab == statue_label else parts[lab - 1]
        np.maximum(target, s * m, out=target)
    total = parts.sum(0)
    statue = np.maximum(statue, parts.max(0) if n_parts else statue)
    over = total > statue
    if over.any():
        parts[:, over] *= statue[over] / total[over]
        total = parts.sum(0)
    body = np.clip(statue - total, 0, 1)
    return np.concatenate([(1 - statue)[None], body[None], parts])


def _working_size(det: dict) -> tuple[int, int]:
    (h, w), (sx, sy) = det["size"], det["scale"]
    return max(1, round(h * sy)), max(1, round(w * sx))


def quantize_probs(p: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(K, h, w) float probabilities -> (K, H, W) uint8 x 255 at full size."""
    h, w = size
    if p.shape[1:] != (h, w):
        p = cv2.resize(np.ascontiguousarray(p.transpose(1, 2, 0)), (w, h), interpolation=cv2.INTER_LINEAR)
        p = p.reshape(h, w, -1).transpose(2, 0, 1)
    return np.clip(np.rint(p * 255), 0, 255).astype(np.uint8)


def label_map(probs: np.ndarray, label_ids: np.ndarray) -> np.ndarray:
    """(K, H, W) probabilities -> (H, W) uint8 label map (argmax channel's label id)."""
    return label_ids.astype(np.uint8)[np.argmax(probs, axis=0)]


def preview(rgb: np.ndarray, labels: np.ndarray, schema: LabelSchema) -> np.ndarray:
    """Photo (H, W, 3) uint8 and label map (H, W) -> RGB preview: palette colours blended
    over the statue, background darkened."""
    col = schema.palette()[labels]
    statue = (labels != BACKGROUND)[..., None]
    out = np.where(statue, 0.45 * rgb + 0.55 * col, 0.5 * rgb)
    return np.clip(out, 0, 255).astype(np.uint8)


def thumbnail(im: np.ndarray, size: int) -> np.ndarray:
    """(H, W, 3) image shrunk (area interpolation) to ``size`` px on its longer side."""
    s = size / max(im.shape[:2])
    return cv2.resize(im, (max(1, round(im.shape[1] * s)), max(1, round(im.shape[0] * s))),
                      interpolation=cv2.INTER_AREA)


def contact_sheet(previews: list[tuple[str, np.ndarray]], thumb: int = SHEET_THUMB, columns: int = 5) -> np.ndarray:
    """(name, RGB preview) pairs -> one RGB page: thumbnails ``thumb`` px on their longer side
    in a grid, each captioned with its file name, so a person can judge a folder at a glance."""
    cols = max(1, min(columns, len(previews)))
    rows = -(-len(previews) // cols)
    cap = 18
    page = np.full((rows * (thumb + cap), cols * thumb, 3), 255, np.uint8)
    for i, (name, im) in enumerate(previews):
        small = thumbnail(im, thumb)
        y, x = (i // cols) * (thumb + cap), (i % cols) * thumb
        oy, ox = (thumb - small.shape[0]) // 2, (thumb - small.shape[1]) // 2
        page[y + oy:y + oy + small.shape[0], x + ox:x + ox + small.shape[1]] = small
        cv2.putText(page, name[:40], (x + 4, y + thumb + 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                    cv2.LINE_AA)
    return page


def _readable(images: Path, batch: list[str], skipped: list[dict]) -> tuple[list[str], list[np.ndarray]]:
    """The names and (H, W, 3) RGB pixels of the photos of ``batch`` that decode; each one
    that does not is warned about and added to ``skipped`` (a bad file among many photos
    should not cost the whole folder)."""
    names, rgbs = [], []
    for n in batch:
        try:
            rgbs.append(read_image(images / n))
            names.append(n)
        except InputError as exc:
            logger.warning("segment: skipping %s", exc)
            skipped.append({"file_name": n, "why": str(exc).split(": ", 1)[-1]})
    return names, rgbs


def main(cfg: PredictConfig | dict | None, model: Path, images: Path, out: Path,
         image_names: list[str] | None = None) -> Path:
    """Segment every image of ``images`` (or ``image_names`` in it) into ``out``; returns ``out``.
    ``out/segments.json`` is also the rerun record (options, photos' and model's sha256,
    version): the same rerun skips, a changed one is refused naming what changed."""
    cfg = PredictConfig.from_dict(cfg)
    images, out, model_path = Path(images), Path(out), Path(model)
    logger.info("segment %s with %s -> %s, conf %s", images, model_path, out, cfg)
    names = list_images(images, image_names)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    net, schema, arch = load_model(model_path, load_schema(cfg.labels) if cfg.labels else None, device)
    rerun = Rerun.of("segment", out / "segments.json", out, cfg,
                     {"photos": files_record(images, [images / n for n in names]), "model": file_record(model_path)})
    if rerun.plan(cfg.overwrite) == "same":
        logger.info("segment: %s was made with these options and inputs; nothing to do", out)
        return out
    zoom = zoom_labels(net.train_args, schema, cfg.zoom, cfg.head_zoom)
    label_ids = np.array([BACKGROUND, BODY, *schema.part_ids], np.int32)
    t0 = time.perf_counter()
    with atomic_dir(out, overwrite=True) as tmp:  # plan: out is absent, empty, or to be redone
        (tmp / "probs").mkdir()
        (tmp / "preview").mkdir()
        results, records, thumbs, skipped = _segment_all(cfg, net, schema, arch, device, zoom, images, names, tmp)
        elapsed = time.perf_counter() - t0
        if len(skipped) == len(names):
            raise InputError(f"{images}: none of the {len(names)} images can be decoded (e.g. "
                             f"{skipped[0]['file_name']}: {skipped[0]['why']})")
        if thumbs:
            cv2.imwrite(str(tmp / "contact_sheet.png"), contact_sheet(thumbs)[..., ::-1])
        write_json(tmp / "instances.json", results)
        write_json(tmp / "images.json", records)
        rerun.save(
            tmp / "segments.json", model=str(model_path.resolve()), arch=arch, schema=schema.to_dict(),
            label_ids=label_ids.tolist(),
            score_threshold=cfg.score_threshold, prob_threshold=cfg.prob_threshold,
            mask_threshold=cfg.mask_threshold, zoom=zoom[0] is not None, head_zoom=zoom[1] is not None,
            device=str(device), images=[{**r, "probs": f"probs/{Path(r['file_name']).stem}.npz",
                                         "preview": f"preview/{Path(r['file_name']).stem}.png"} for r in records],
            skipped=skipped, instances=len(results), seconds=round(elapsed, 2))
    logger.info("segment: %d images, %d instances in %.1f s (%.2f images/s)", len(names), len(results),
                elapsed, len(names) / max(elapsed, 1e-9))
    return out


def _segment_all(cfg: PredictConfig, net, schema: LabelSchema, arch: dict, device, zoom, images: Path,
                 names: list[str], tmp: Path):
    """Every photo's probabilities and preview into ``tmp``: (COCO results, image records,
    contact-sheet thumbnails, skipped photos)."""
    ids, n_parts = class_ids(schema), len(schema.parts)
    label_ids = np.array([BACKGROUND, BODY, *schema.part_ids], np.int32)
    results, records, thumbs, skipped = [], [], [], []
    bs = cfg.batch_size
    for start in tqdm(range(0, len(names), bs), desc="segment", unit="batch"):
        batch, rgbs = _readable(images, names[start:start + bs], skipped)
        if not batch:
            continue
        for k, (name, rgb, det) in enumerate(zip(batch, rgbs, infer(net, rgbs, device, arch, *zoom))):
            image_id = start + k + 1
            h, w = det["size"]
            for m, lab, s, b in zip(det["masks"], det["labels"], det["scores"], det["boxes"]):
                if s < cfg.score_threshold:
                    continue
                mask = full_mask(m, (h, w)) >= cfg.mask_threshold
                results.append({"file_name": name, "image_id": image_id, "category_id": ids[int(lab)],
                                "segmentation": encode_mask(mask), "score": round(float(s), 5),
                                "bbox": [round(float(b[0]), 2), round(float(b[1]), 2),
                                         round(float(b[2] - b[0]), 2), round(float(b[3] - b[1]), 2)]})
            probs = quantize_probs(probability_maps(det, n_parts, n_parts + 1, cfg.prob_threshold), (h, w))
            stem = Path(name).stem
            np.savez_compressed(tmp / "probs" / f"{stem}.npz", probs=probs, label_ids=label_ids)
            pv = preview(rgb, label_map(probs, label_ids), schema)
            cv2.imwrite(str(tmp / "preview" / f"{stem}.png"), pv[..., ::-1])
            if cfg.sheet:  # thumbnails now, so the full-size previews are not kept
                thumbs.append((name, thumbnail(pv, SHEET_THUMB)))
            records.append({"id": image_id, "file_name": name, "width": w, "height": h})
    return results, records, thumbs, skipped
