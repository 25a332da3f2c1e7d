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


default_conf = CaptureConfig.defaults()  # derived, for reading only


def check_conf(conf: dict | None) -> dict:
    """The full, checked configuration (see :class:`CaptureConfig`)."""
    return CaptureConfig.resolve(conf)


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


def choose(scores: list[FrameScore], conf: dict) -> tuple[list[int], dict]:
    """Positions (into ``scores``) of the selected frames and facts about the choice."""
    conf = check_conf(conf)
    n, count = len(scores), int(conf["count"])
    ok = usable(scores, conf["max_border_contact"], conf["min_area_ratio"])
    info = {"frames": n, "rejected_out_of_frame": int((~ok).sum())}
    if conf["strategy"] == "nth":
        chosen = select_nth(n, count)
    elif conf["strategy"] == "best-of-n":
        chosen = select_best_of_n(scores, count, ok, conf["duplicate_ratio"])
    else:
        chosen, Y = select_diverse(scores, count, ok, conf["embedding"], conf["dims"],
                                   conf["min_relative_sharpness"], conf["cell_sharpness_ratio"])
        info["embedding"] = np.round(Y, 4).tolist()
    return chosen, info


def main(conf: dict | None, source: Path, out: Path, masks: Path | None = None,
         overwrite: bool = False, report: Path | None = None) -> Path:
    """Select frames of ``source`` (video file or image folder) into ``out``; returns ``out``."""
    conf = check_conf(conf)
    logger.info("capture %s -> %s masks=%s conf=%s", source, out, masks, conf)
    t0 = time.perf_counter()
    src = FrameSource(source)
    mask_src = MaskSource(masks, conf["mask_kind"]) if masks is not None else None
    if mask_src is None:
        logger.info("capture: no statue masks: sharpness on the whole frame, out-of-frame frames not detected")
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise InputError(f"{out}: exists and is not empty (use --overwrite)")
    scores = score_frames(src, mask_src)
    chosen, info = choose(scores, conf)
    wanted = {scores[k].index for k in chosen}
    with atomic_dir(out, overwrite) as tmp:
        if src.is_video:
            for _, name, frame in tqdm(src.frames(wanted), desc="write frames", total=len(wanted), leave=False):
                cv2.imwrite(str(tmp / name), frame, [cv2.IMWRITE_JPEG_QUALITY, int(conf["jpeg_quality"])])
        else:
            for k in chosen:
                shutil.copy2(src.path / scores[k].name, tmp / scores[k].name)
    names = [scores[k].name for k in chosen]
    logger.info("capture: %d of %d frames selected (%s), %d rejected out of frame, %.1f s",
                len(names), len(scores), conf["strategy"], info["rejected_out_of_frame"],
                time.perf_counter() - t0)
    if report is not None:
        write_json(Path(report), {"source": str(source), "masks": None if masks is None else str(masks),
                                  "conf": conf, "selected": names, **info,
                                  "scores": [s.to_dict() for s in scores]})
    return out


__all__ = ["CaptureConfig", "default_conf", "main", "score_frames", "choose", "sharpness", "statue_masks",
           "FrameSource", "MaskSource"]
