"""The pose prior: statue parts from a pretrained human-body model (docs/prior.md).

``main`` runs MediaPipe's BlazePose (person mask and landmarks), BlazeFace and hand
landmarks (:mod:`.blaze`, weights from the mediapipe 0.10.21 wheel, :mod:`.models`) on
every photo and writes, in the segment stage's format (:mod:`heritage3d.segment.predict`)::

    probs/<stem>.npz     probs uint8 (K, H, W), label_ids (K,), weight uint8 (H, W): how much
                         the prior knows at each pixel (255 over a found figure)
    preview/<stem>.png   the labels over the photo
    segments.json        manifest: per image found / score / face / hands / rotation

A photo where no figure (or, for busts, no face) is found gets no probs file: the
prior says nothing there rather than guessing, and fusion takes the other masks alone.
"""
from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from .. import logger
from ..core.config import Config, digest, setting
from ..core.errors import InputError
from ..core.io import atomic_dir
from ..core.labels import LabelSchema, load_schema
from ..core.reruns import Rerun, files_record
from .blaze import Roi


class PriorConfig(Config, name="prior"):
    """Options of the pose prior (``segment --prior``, the prior of ``run``)."""

    min_score: float = setting(0.5, "BlazePose's figure presence needed to use a photo (0..1).")
    levels: int = setting(2, "Window levels of the figure search (0: whole photo only; each level halves "
                             "the window).")
    hands: bool = setting(True, "Refine the hands with the hand-landmark model.")
    faces_alone: bool = setting(True, "Where no figure is found, look for a face alone (busts, heads).")
    min_face_score: float = setting(0.75, "BlazeFace's score needed for a face found alone (0..1).")
    threads: int = setting(2, "LiteRT CPU threads.", rerun=False)
    labels: str | None = setting(None, "Label schema file (default: the bundled one).")

    def check(self):
        if not 0 < self.min_score <= 1:
            raise InputError(f"min_score must be in (0, 1], got {self.min_score}")
        if not 0 <= self.levels <= 4:
            raise InputError(f"levels must be 0..4, got {self.levels}")


def label_photo(rgb: np.ndarray, cfg: PriorConfig, schema: LabelSchema,
                hints: list[Roi] | None = None, faces: bool = True):
    """One (H, W, 3) uint8 photo -> probabilities (K, H, W) float32 over
    ``[background, body, *parts]``, the prior's weight (H, W) float32, what was found
    (a record) and the figure's pose without its mask (None where no figure was found);
    probabilities and weight are None where nothing was."""
    from .figure import find_face, find_figure
    from .parts import face_probs, part_probs

    fig = find_figure(rgb, hints, cfg.levels, cfg.threads, cfg.min_score, cfg.hands)
    if fig is not None:
        rec = {"found": "figure", "score": round(fig.pose.score, 3),
               "rotation_deg": round(float(np.degrees(fig.rotation)), 1),
               "face": None if fig.face is None else round(fig.face.score, 3), "facing": fig.facing,
               "hands": sorted(fig.hands), "hinted": bool(hints)}
        probs = part_probs(fig, rgb.shape[:2], schema)
        fig.pose.mask = None
        return probs, np.ones(rgb.shape[:2], np.float32), rec, fig.pose
    face = find_face(rgb, None, cfg.threads) if cfg.faces_alone and faces else None
    if face is not None and face.score >= cfg.min_face_score:
        p, w = face_probs(face, rgb.shape[:2], schema)
        return p, w, {"found": "face", "score": round(face.score, 3),
                      "rotation_deg": round(float(np.degrees(face.roi.rotation)), 1)}, None
    return None, None, {"found": None}, None


def _write(tmp: Path, name: str, rgb, probs, weight, ids, schema) -> dict:
    """The probs, weight and preview files of one photo; their record fields."""
    from ..segment.predict import label_map, preview

    stem = Path(name).stem
    for old in (tmp / "probs" / f"{stem}.npz", tmp / "preview" / f"{stem}.png"):
        old.unlink(missing_ok=True)
    if probs is None:
        return {}
    q = np.clip(np.rint(probs * 255), 0, 255).astype(np.uint8)
    np.savez_compressed(tmp / "probs" / f"{stem}.npz", probs=q, label_ids=ids,
                        weight=np.clip(np.rint(weight * 255), 0, 255).astype(np.uint8))
    cv2.imwrite(str(tmp / "preview" / f"{stem}.png"), preview(rgb, label_map(q, ids), schema)[..., ::-1])
    return {"probs": f"probs/{stem}.npz"}


def _second_pass(tmp, images, names, records, poses, views, cfg, schema, ids) -> int:
    """Search again, inside the crop SfM predicts, the views whose figure is missing or
    disagrees with the others; returns how many views were searched again."""
    from ..segment.data import read_image
    from .hints import agrees, figure_frame, hint

    frame = figure_frame(views, poses)
    if frame is None:
        return 0
    redo = 0
    for name, rec in zip(names, records):
        roi = hint(views[name], frame) if name in views else None
        if roi is None or (name in poses and agrees(poses[name], roi)):
            continue
        rgb = read_image(images / name)
        crops = [roi, Roi(roi.cx, roi.cy, 0.75 * roi.size, roi.rotation)]  # the frame's height is rough
        probs, weight, found, _ = label_photo(rgb, cfg, schema, crops, faces=False)
        if probs is None:
            continue
        redo += 1
        keep = {k: rec[k] for k in ("id", "file_name", "width", "height")}
        rec.clear()
        rec.update({**keep, **found, **_write(tmp, name, rgb, probs, weight, ids, schema)})
    return redo


def main(cfg: PriorConfig | dict | None, images: Path, out: Path, image_names: list[str] | None = None,
         views: dict | None = None, overwrite: bool = False) -> Path:
    """Run the prior on every photo of ``images`` (or ``image_names`` in it) into ``out``.
    With ``views`` (the SfM cameras by image name, :func:`heritage3d.core.colmap_io.read_views`
    of the undistorted model) the views where the figure is missing or disagrees are
    searched again where SfM puts it (:mod:`.hints`). ``out/segments.json`` is also the
    rerun record: the same rerun skips, a changed one is refused naming what changed.
    Returns ``out``."""
    from ..segment.data import list_images, read_image
    from .parts import label_ids

    cfg = PriorConfig.from_dict(cfg)
    schema = load_schema(cfg.labels)
    ids = label_ids(schema)
    images, out = Path(images), Path(out)
    names = list_images(images, image_names)
    rerun = Rerun.of("prior", out / "segments.json", out, cfg, _inputs(images, names, views))
    if rerun.plan(overwrite) == "same":
        logger.info("prior: %s was made with these options and inputs; nothing to do", out)
        return out
    t0 = time.perf_counter()
    records, poses = [], {}
    with atomic_dir(out, overwrite=True) as tmp:  # plan: out is absent, empty, or to be redone
        (tmp / "probs").mkdir()
        (tmp / "preview").mkdir()
        for i, name in enumerate(tqdm(names, desc="prior", unit="photo")):
            rgb = read_image(images / name)
            probs, weight, rec, pose = label_photo(rgb, cfg, schema)
            if pose is not None:
                poses[name] = pose
            h, w = rgb.shape[:2]
            records.append({"id": i + 1, "file_name": name, "width": w, "height": h, **rec,
                            **_write(tmp, name, rgb, probs, weight, ids, schema)})
        redo = _second_pass(tmp, images, names, records, poses, views, cfg, schema, ids) if views else 0
        found = sum(r["found"] is not None for r in records)
        elapsed = time.perf_counter() - t0
        rerun.save(tmp / "segments.json", model=MODEL, schema=schema.to_dict(), label_ids=ids.tolist(),
                   images=records, found=found, searched_again=redo, seconds=round(elapsed, 2))
    logger.info("prior: a figure or face in %d of %d photos (%d searched again where SfM puts the figure) "
                "in %.1f s", found, len(names), redo, elapsed)
    if found == 0:
        logger.warning("prior: no human figure or face in any of the %d photos of %s (it knows human "
                       "figures only; the segmenter's masks are used alone)", len(names), images)
    return out


MODEL = "heritage3d pose prior (MediaPipe BlazePose GHUM, BlazeFace, hand landmarks; mediapipe 0.10.21)"


def _inputs(images: Path, names: list[str], views: dict | None) -> dict:
    """The prior's rerun inputs: the photos' and model files' sha256, and the SfM views' digest."""
    from .models import MODELS

    inputs = {"photos": files_record(images, [images / n for n in names]),
              "models": {name: sha for name, (_, sha) in MODELS.items()}}
    if views:
        inputs["views"] = digest({n: [np.asarray(v.K).tolist(), np.asarray(v.R).tolist(), np.asarray(v.t).tolist()]
                                  for n, v in sorted(views.items())})
    return inputs
