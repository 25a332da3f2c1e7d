"""``heritage3d frames``: choose the frames of a statue video (or an oversized photo set)
worth reconstructing, following Matuzevičius & Serackis 2022.

Strategies: ``nth`` (every n-th frame, the baseline), ``best-of-n`` (the sharpest of
each run of n consecutive frames), ``diverse`` (a grid over a 2-3 D embedding of the
frames, the sharpest frame per cell; for unordered photos too). With statue masks
(``masks=``: a segment folder or a mask folder, see ``masks.py``) sharpness and
descriptors are taken on the statue's region of interest, and ``best-of-n`` and
``diverse`` reject frames where the statue leaves the frame; both also reject
near-duplicates. ``nth`` is left plain on purpose: it is the baseline.

Output: ``out/<frame name>`` (video frames as ``frame_0000.jpg``... by decode index,
photos under their own names), and with ``report=`` a JSON file with the
configuration, every frame's scores and the selection.
"""
from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from tqdm import tqdm

from .. import logger
from ..core.config import Config, setting
from ..core.errors import InputError
from ..core.io import atomic_dir, write_json
from ..core.reruns import Rerun, file_record, files_record
from .masks import MaskSource, statue_masks
from .select import (FrameScore, score_frame, select_best_of_n, select_diverse,
                     select_nth, usable)
from .sharpness import sharpness
from .video import FrameSource


class CaptureConfig(Config, name="frames"):
    """Options of ``heritage3d frames``."""

    count: int = setting(100, "Frames to select.")
    strategy: Literal["nth", "best-of-n", "diverse"] = setting(
        "diverse", "nth: every n-th frame; best-of-n: sharpest of each n consecutive; diverse: sharpest per cell "
                   "of a grid over an embedding (unordered photos too).")
    embedding: Literal["isomap", "tsne", "pca"] = setting(
        "isomap", "diverse: dimensionality reduction of the frame descriptors.")
    cell_sharpness_ratio: float = setting(
        1.0, "diverse: per cell, the frame nearest the centroid among those this x as sharp as the sharpest.")
    dims: int = setting(2, "diverse: embedding dimensions (2 or 3).")
    min_relative_sharpness: float = setting(
        0.5, "diverse: a frame is eligible when at least this x as sharp as its sharp neighbours (75th pct).")
    duplicate_ratio: float = setting(
        0.3, "best-of-n: near-duplicate when closer than this x the median descriptor gap.")
    max_border_contact: float = setting(
        0.15, "Reject a frame when the image border cuts more than this share of the statue box side.")
    min_area_ratio: float = setting(
        0.4, "Reject a frame when the statue is smaller than this x the median statue area.")
    mask_kind: Literal["auto", "seg", "labels", "binary"] = setting("auto", "How to read --masks.")
    jpeg_quality: int = setting(95, "JPEG quality of the video frames written.")

    def check(self):
        if self.count < 1:
            raise InputError(f"count must be positive, got {self.count}")
        if self.dims not in (2, 3):
            raise InputError(f"dims must be 2 or 3, got {self.dims}")


def score_frames(source: FrameSource, masks: MaskSource | None) -> list[FrameScore]:
    """One pass over the source: a FrameScore per readable frame, in order."""
    scores, missing = [], 0
    for i, name, frame in tqdm(source.frames(), desc="score frames", unit="frame", leave=False):
        mask = masks.get(name, frame.shape[:2]) if masks else None
        missing += masks is not None and mask is None
        scores.append(score_frame(i, name, frame, mask))
    if not scores:
        raise InputError(f"{source.path}: no readable frames")
    if missing:
        logger.warning("capture: %d of %d frames have no statue mask in %s", missing, len(scores), masks.path)
    return scores


def choose(scores: list[FrameScore], cfg: CaptureConfig | dict | None) -> tuple[list[int], dict]:
    """Positions (into ``scores``) of the selected frames and facts about the choice."""
    cfg = CaptureConfig.from_dict(cfg)
    n = len(scores)
    ok = usable(scores, cfg.max_border_contact, cfg.min_area_ratio)
    info = {"frames": n, "rejected_out_of_frame": int((~ok).sum())}
    if cfg.strategy == "nth":
        chosen = select_nth(n, cfg.count)
    elif cfg.strategy == "best-of-n":
        chosen = select_best_of_n(scores, cfg.count, ok, cfg.duplicate_ratio)
    else:
        chosen, Y = select_diverse(scores, cfg.count, ok, cfg.embedding, cfg.dims, cfg.min_relative_sharpness,
                                   cfg.cell_sharpness_ratio)
        info["embedding"] = np.round(Y, 4).tolist()
    return chosen, info


RECORD = ".frames.json"  # hidden, so the frames folder stays a plain photo folder for reconstruct


def main(cfg: CaptureConfig | dict | None, source: Path, out: Path, masks: Path | None = None,
         overwrite: bool = False, report: Path | None = None) -> Path:
    """Select frames of ``source`` (video file or image folder) into ``out``; returns ``out``.
    ``out/.frames.json`` is the rerun record (options, the source's and masks' sha256,
    version): the same rerun skips, a changed one is refused naming what changed."""
    cfg = CaptureConfig.from_dict(cfg)
    logger.info("capture %s -> %s masks=%s conf=%s", source, out, masks, cfg)
    t0 = time.perf_counter()
    src = FrameSource(source)
    mask_src = MaskSource(masks, cfg.mask_kind) if masks is not None else None
    if mask_src is None:
        logger.info("capture: no statue masks: sharpness on the whole frame, out-of-frame frames not detected")
    out = Path(out)
    rerun = Rerun.of("frames", out / RECORD, out, cfg, _inputs(src, masks))
    if rerun.plan(overwrite) == "same":
        logger.info("capture: %s was made with these options and inputs; nothing to do", out)
        return out
    scores = score_frames(src, mask_src)
    chosen, info = choose(scores, cfg)
    wanted = {scores[k].index for k in chosen}
    with atomic_dir(out, overwrite=True) as tmp:  # plan: out is absent, empty, or to be redone
        if src.is_video:
            for _, name, frame in tqdm(src.frames(wanted), desc="write frames", total=len(wanted), leave=False):
                cv2.imwrite(str(tmp / name), frame, [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
        else:
            for k in chosen:
                shutil.copy2(src.path / scores[k].name, tmp / scores[k].name)
        names = [scores[k].name for k in chosen]
        rerun.save(tmp / RECORD, selected=names)
    logger.info("capture: %d of %d frames selected (%s), %d rejected out of frame, %.1f s",
                len(names), len(scores), cfg.strategy, info["rejected_out_of_frame"],
                time.perf_counter() - t0)
    if report is not None:
        write_json(Path(report), {"source": str(source), "masks": None if masks is None else str(masks),
                                  "conf": cfg.to_dict(), "selected": names, **info,
                                  "scores": [s.to_dict() for s in scores]})
    return out


def _inputs(src: FrameSource, masks: Path | None) -> dict:
    """The rerun inputs: the video's (or the photos') sha256, and the masks' when given."""
    if src.is_video:
        inputs = {"source": file_record(src.path)}
    else:
        inputs = {"source": files_record(src.path, [src.path / n for n in src.names])}
    if masks is not None:
        masks = Path(masks)
        files = [p for p in masks.rglob("*") if p.is_file()] if masks.is_dir() else []
        inputs["masks"] = files_record(masks, files)
    return inputs


__all__ = ["CaptureConfig", "main", "score_frames", "choose", "sharpness", "statue_masks",
           "FrameSource", "MaskSource"]
