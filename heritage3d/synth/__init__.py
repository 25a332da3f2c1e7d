"""``heritage3d synth``: procedural statue scenes with exact ground truth.

Modes
- ``scene``: one statue seen from V views on rings around it (SfM/MVS/fusion GT).
- ``photos``: many statues, a few random views each, COCO train/val split
  ("museum photos" for training the segmenter).
- ``video``: a hand-held orbit with motion blur, out-of-frame and redundant
  frames (``synth/video.py``; per-frame truth in ``gt/frames.json``).

Domain randomisation (``dr_*`` fields, on by default in photos mode; ``synth/randomise.py``)
varies materials, lighting, surroundings, camera and occluders, each from its own random
stream.

Scanned statues (``meshes``: folders of PLY/OBJ scans with region files, see
``synth/meshes.py`` and docs/synth.md) replace a share ``scanned_fraction`` of the
procedural statues in photos mode; in scene and video mode the scan named by
``only_meshes`` (``--mesh NAME``) is the statue.

Output layout (``OUT``)::

    images/<name>.jpg
    gt/sparse/                 COLMAP binary model of the exact cameras (PINHOLE)
    gt/depth/<stem>.npy        float32 z-depth in metres, inf where nothing is hit
    gt/labels/<stem>.png       uint8 label map: part id, 0 body, 255 not statue
    gt/annotations.json        COCO instances (RLE), one per visible part per image + statue
    gt/points.ply              visible statue surface: x y z, red green blue, scalar_label
    gt/scene.json              the random parameters, and the rerun record (options, inputs, version)
    train.json, val.json       (photos mode) COCO split by statue
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .. import logger
from ..core.coco import coco_dataset
from ..core.colmap_io import View, write_model
from ..core.errors import InputError
from ..core.geometry import intrinsics, look_at
from ..core.io import atomic_dir, write_json, write_ply
from ..core.labels import LabelSchema, load_schema
from ..core.reruns import Rerun, file_record, file_sha256
from . import randomise as dr
from .config import SynthConfig
from .meshes import ScannedMesh, load_meshes
from .randomise import active
from .statue import STATUE_VERSION
from .scene import gt_depth_path, gt_labels_path, make_scene, render_views, visible_surface


def load_scans(conf: SynthConfig, schema: LabelSchema) -> list[ScannedMesh]:
    """The scanned meshes the config asks for ([] without ``meshes``)."""
    if not conf.meshes:
        return []
    return load_meshes(conf.meshes, schema, conf.regions, conf.only_meshes, conf.exclude_meshes)


def single_scan(conf: SynthConfig, scans: list[ScannedMesh]) -> ScannedMesh | None:
    """Scene/video mode: the one scan to render (None: a procedural statue)."""
    if not scans:
        return None
    if len(scans) > 1:
        raise InputError(f"--mode {conf.mode} renders one statue: choose it with --mesh NAME "
                         f"(found {', '.join(s.name for s in scans)})")
    return scans[0]


def ring_views(rng, conf: SynthConfig, top: float, bottom: float = 0.0) -> list[View]:
    """Views on 1-3 rings of elevations 5..40 degrees around the statue (heights
    ``bottom``..``top``, m), all with one camera."""
    n = conf.views
    rings = [8.0, 24.0, 40.0][: 1 if n < 8 else 2 if n < 20 else 3]
    vfov = np.radians(rng.uniform(42, 48))
    f = 0.5 * conf.height / np.tan(vfov / 2)
    K = intrinsics(f, f, conf.width / 2, conf.height / 2)
    target0 = np.array([0.0, 0.0, (top + bottom) * 0.5])
    views = []
    for i in range(n):
        ring = i % len(rings)
        k = i // len(rings)
        per_ring = int(np.ceil(n / len(rings)))
        az = 2 * np.pi * (k + 0.5 * ring / len(rings)) / per_ring + rng.normal(0, 0.03)
        el = np.radians(rings[ring] + rng.uniform(-3, 3))
        r = (top - bottom) * 1.4 * rng.uniform(0.94, 1.06)
        target = target0 + rng.normal(0, 0.03, 3)
        roll = 0.0
        if conf.handheld:
            r *= rng.uniform(0.93, 1.07)
            target += rng.normal(0, 0.08, 3)
            roll = rng.normal(0, 3.0)
        center = target0 + r * np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)])
        R, t = look_at(center, target)
        if roll:
            c, s = np.cos(np.radians(roll)), np.sin(np.radians(roll))
            Rr = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
            R, t = Rr @ R, Rr @ t
        views.append(View(f"view_{i:03d}.jpg", K, R, t, conf.width, conf.height))
    return views


def photo_views(rng, conf: SynthConfig, top: float, prefix: str, bottom: float = 0.0, head=None,
                bust_rng=None) -> list[View]:
    """Museum-photo-like views: any azimuth, varied distance, framing and focal length,
    framing heights ``bottom``..``top`` (m) of the statue, and bust photos of ``head``
    (``randomise.bust_framing``)."""
    views = []
    span = top - bottom
    for i in range(conf.views):
        vfov = np.radians(rng.uniform(35, 60))
        f = 0.5 * conf.height / np.tan(vfov / 2)
        K = intrinsics(f, f, conf.width / 2, conf.height / 2)
        az, el = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(-5, 35))
        close = rng.random() < 0.3  # a close-up of the upper or lower half
        target = np.array([0, 0, bottom + span * (rng.uniform(0.35, 0.85) if close else 0.55)]) \
            + rng.normal(0, 0.05 * span / 1.7 if bottom else 0.05, 3)
        need = (0.35 if close else 0.6) * span
        target, need = dr.bust_framing(bust_rng, conf, head, span) or (target, need)
        r = need / np.tan(vfov / 2) * rng.uniform(0.9, 1.4)
        center = target + r * np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)])
        R, t = look_at(center, target)
        views.append(View(f"{prefix}_{i:02d}.jpg", K, R, t, conf.width, conf.height))
    return views


def main(cfg: SynthConfig | dict | None, out: Path, overwrite: bool = False) -> Path:
    """Synthesize a dataset into ``out`` (see the module doc for the layout); returns ``out``."""
    conf = SynthConfig.from_dict(cfg)
    schema = load_schema(conf.labels)
    out = Path(out)
    t0 = time.perf_counter()
    # inputs are checked before anything is logged or written: a bad one is a one-line error
    scans = load_scans(conf, schema)
    scan = single_scan(conf, scans) if conf.mode != "photos" else None
    factors = active(conf)
    backdrops = dr.Backdrops(dr.list_backgrounds(conf.backgrounds)) if conf.backgrounds else None
    rerun = Rerun.of("synth", out / "gt" / "scene.json", out, conf, _inputs(conf, scans, backdrops))
    if rerun.plan(overwrite) == "same":
        logger.info("synth: %s was rendered with these options and inputs; nothing to do", out)
        return out
    logger.info("synth %s -> %s", conf, out)
    if scans:
        logger.info("synth: scanned meshes %s", ", ".join(f"{s.name} ({len(s.triangles)} triangles)" for s in scans))
    with atomic_dir(out, overwrite=True) as tmp:  # plan: out is absent, empty, or to be redone
        for d in ("images", "gt/depth", "gt/labels"):
            (tmp / d).mkdir(parents=True)
        images, anns = [], []
        if conf.mode == "scene":
            rng = np.random.default_rng([conf.seed, 0])
            scene, record = make_scene(rng, schema, scan, factors, (conf.seed, 0), backdrops)
            views = ring_views(rng, conf, record["top"], record["bottom"])
            view_recs = render_views(scene, views, tmp, schema, images, anns, "render", factors,
                                      (conf.seed, 0), record, backdrops)
            if any(factors.values()):
                record["views"] = view_recs
            write_model(tmp / "gt" / "sparse", views)
            write_ply(tmp / "gt" / "points.ply",
                      visible_surface(scene, views, conf.surface_points, rng))
            records = [record]
        elif conf.mode == "video":
            from .video import render_video  # hand-held trajectory with blur, see synth/video.py
            records = [render_video(conf, tmp, schema, images, anns, scan)]
        else:
            records = _render_photos(conf, tmp, schema, scans, factors, backdrops, images, anns)
        write_json(tmp / "gt" / "annotations.json", coco_dataset(images, anns, schema))
        rerun.save(tmp / "gt" / "scene.json", scenes=records, labels=schema.to_dict(), statue_version=STATUE_VERSION)
    logger.info("synth: %d images in %.1f s", len(images), time.perf_counter() - t0)
    return out


def _inputs(conf: SynthConfig, scans: list[ScannedMesh], backdrops) -> dict:
    """The rerun inputs: the procedural statues' version, and the sha256 of the label schema,
    the scans and their region files, and the background photos that are used."""
    inputs: dict = {"statues": STATUE_VERSION}
    if conf.labels:
        inputs["labels"] = file_record(Path(conf.labels))
    if scans:
        inputs["meshes"] = {s.name: {"mesh": file_sha256(s.path), "regions": file_sha256(s.regions.path)}
                            for s in scans}
    if backdrops is not None:
        inputs["backgrounds"] = {str(p): file_sha256(p) for p in backdrops.paths}
    return inputs


def _render_photos(conf: SynthConfig, tmp: Path, schema: LabelSchema, scans: list[ScannedMesh], factors: dict,
                   backdrops, images: list, anns: list) -> list[dict]:
    """Photos mode: every statue's few views into ``tmp``, the exact cameras and the COCO
    train/val split by statue; returns the statues' records."""
    records, split, all_views = [], {"train": [], "val": []}, []
    # at least one validation statue when any is asked for; val_fraction 0: none
    some_val = conf.statues > 1 and conf.val_fraction > 0
    n_val = max(1, round(conf.statues * conf.val_fraction)) if some_val else 0
    fraction = 0.5 if conf.scanned_fraction is None else conf.scanned_fraction
    for s in tqdm(range(conf.statues), desc="statues", unit="statue"):
        rng = np.random.default_rng([conf.seed, s])
        # its own stream, so procedural statues stay those of runs without scans
        pick = np.random.default_rng([conf.seed, s, 1])
        scan = scans[int(pick.integers(len(scans)))] if scans and pick.random() < fraction else None
        # its own stream too, so the statues and views of a dr_fraction run are the same
        randomised = np.random.default_rng([conf.seed, s, 2]).random() < conf.dr_fraction
        factors_s = factors if randomised else dict.fromkeys(factors, False)
        scene, record = make_scene(rng, schema, scan, factors_s, (conf.seed, s), backdrops)
        first = len(images)
        prefix = f"statue{s:04d}"
        busts = (np.random.default_rng([conf.seed, s, 3]), record.get("head"))
        if factors_s["camera"]:
            views = dr.photo_views(dr.factor_rng(conf.seed, s, "camera"), conf, record["top"],
                                   record["bottom"], prefix, record["max_dist"], *busts)
        else:
            views = photo_views(rng, conf, record["top"], prefix, record["bottom"], busts[1], busts[0])
        record["views"] = render_views(scene, views, tmp, schema, images, anns, f"statue {s}",
                                        factors_s, (conf.seed, s), record, backdrops)
        all_views += views
        # the last statues are validation, so the split is fixed for a seed
        split["val" if s >= conf.statues - n_val else "train"] += [im["id"] for im in images[first:]]
        records.append(record)
    write_model(tmp / "gt" / "sparse", all_views)  # the exact camera of every photo
    for name, ids in split.items():
        keep = set(ids)
        write_json(tmp / f"{name}.json", coco_dataset(
            [im for im in images if im["id"] in keep],
            [a for a in anns if a["image_id"] in keep], schema))
    return records


__all__ = ["STATUE_VERSION", "SynthConfig", "main", "gt_depth_path", "gt_labels_path"]
