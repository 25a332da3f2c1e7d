"""From a fused cloud to ``WS/model``: outliers, the anatomy step (statue frame, sides in
3D), then the index step (:func:`heritage3d.index.build_model`). Fuse calls anatomy and
index; neither calls the other."""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from .. import logger
from ..core.labels import LabelSchema
from ..core.reruns import Rerun
from ..index import IndexConfig, LabelledCloud, build_model, remove_outliers
from .cloud import FusedCloud
from .config import FuseConfig


def anatomy(cfg: FuseConfig, fused: FusedCloud, cloud: LabelledCloud, schema: LabelSchema):
    """The statue frame (read from ``cfg.frame``, else estimated) and, with 3D sides, the
    cloud with each mirror-pair instance given its anatomical side: (cloud, frame,
    the sides report or None)."""
    from ..anatomy.frame import estimate_frame, read_frame
    from ..anatomy.sides import assign_sides

    centres = {v.name: v.center for v in fused.cameras}
    if cfg.frame:
        frame = read_frame(Path(cfg.frame), cloud.xyz, centres)
    else:
        frame = estimate_frame(cloud.xyz, cloud.normal, cloud.label, fused.cameras, schema, cloud.voxel_size)
        # what fuse --frame checks: the frame holds for these cameras' coordinates only
        frame.info["camera_centres"] = {n: [float(x) for x in c] for n, c in centres.items()}
    sides = None
    if fused.sides_mode == "3d":
        label, arrays, sides = assign_sides(cloud.xyz, cloud.label, frame, schema,
                                            cfg.index.instance_radius * cloud.voxel_size, cfg.index.min_part_points)
        cloud = dataclasses.replace(cloud, label=label, **arrays)
    return cloud, frame, sides


def one_statue(cloud: LabelledCloud, cfg: IndexConfig) -> tuple[LabelledCloud, list[dict], int]:
    """The cloud of its largest statue without loose specks, a record of every statue seen
    (points, centre, kept), and the specks' point count: a model is one statue, so another
    one in the photos is left out with a warning (its frame, sides and parts would mix
    with the first's)."""
    from ..anatomy.statue import loose_specks, separate_statues, statue_components

    comp = statue_components(cloud.xyz, cloud.voxel_size)
    masks = separate_statues(cloud.xyz, comp)
    seen = [{"points": int(m.sum()), "centre": [round(float(x), 4) for x in cloud.xyz[m].mean(0)], "kept": i == 0}
            for i, m in enumerate(masks) if m.any()]
    if len(masks) > 1:
        logger.warning("fuse: %d statues in the photos; the largest (%d points) is indexed, the other(s) "
                       "(%s points) left out: fuse each statue's photos on their own", len(masks),
                       seen[0]["points"], ", ".join(str(s["points"]) for s in seen[1:]))
    cloud, comp = cloud.select(masks[0]), comp[masks[0]]  # one statue's components are its own
    specks = loose_specks(cloud.xyz, comp, cfg.min_part_share, cfg.loose_gap)
    return cloud.select(~specks), seen, int(specks.sum())


def write_model(cfg: FuseConfig, fused: FusedCloud, schema: LabelSchema, record: Rerun) -> Path:
    """The model folder ``record.output`` of ``fused``, with ``record`` as its manifest."""
    timings = dict(fused.timings)
    t = time.perf_counter()
    cloud, removed = remove_outliers(fused.cloud, cfg.index)
    cloud, statues, specks = one_statue(cloud, cfg.index)
    timings["outliers"] = time.perf_counter() - t
    t = time.perf_counter()
    cloud, frame, sides = anatomy(cfg, fused, cloud, schema)
    timings["anatomy"] = time.perf_counter() - t
    manifest = {"frame": frame.to_dict(), "sides": {"mode": fused.sides_mode, **(sides or {})},
                "statue": fused.statue, "statues": statues, "grown_statue": fused.grown, "parameters": cfg.to_dict(),
                "views": fused.view_names, "views_without_masks": fused.missing,
                "views_mirrored": fused.mirrored, "depth_pixels": fused.depth_pixels,
                "outliers_removed": removed, "loose_points_removed": specks, "timings_s": timings}
    return build_model(cfg.index, cloud, schema, record.output, record, manifest,
                       files={"frame.json": frame.to_dict()}, overwrite=True)
