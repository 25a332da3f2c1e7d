"""The fused cloud of a workspace: back-projection, voxel merge, the vote and the statue cut.

:func:`fuse_cloud` gives a :class:`FusedCloud`: the labelled points
(:class:`heritage3d.index.LabelledCloud`, what the index step takes) and what the
fusion found on the way (views without masks, mirrored views, the statue cut).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import logger
from ..core.colmap_io import View, read_views
from ..core.errors import InputError
from ..core.labels import LabelSchema
from ..core.views import photo_cameras
from ..core.workspace import Workspace
from ..index import LabelledCloud
from .config import FuseConfig
from .geometry import ViewData, auto_voxel
from .sources import MaskSource, classes_of
from .vote import decide, merge_pairs, mirror_permutation, pair_channels, sides_mode, swapped_views, unswap, vote
from .voxel import accumulate


@dataclass
class FusedCloud:
    """The result of :func:`fuse_cloud`.

    ``cloud``: the labelled points (no outlier removal, no part instances yet);
    ``cameras``: the fused views (their order is the bit order of ``cloud.support``);
    ``missing``: names of the views without masks; ``mirrored``: names of the views
    whose left/right labels were used mirrored; ``sides_mode``: ``3d`` or ``2d``;
    ``statue``: :func:`heritage3d.anatomy.statue.find_statue`'s figures when the
    statue was cut from part-only masks, ``grown``: :func:`~heritage3d.anatomy.statue.grow_statue`'s
    when the statue mask was grown (else None); ``depth_pixels``: the depth pixels
    read; ``timings``: seconds per step."""

    cloud: LabelledCloud
    cameras: list[View]
    missing: list[str]
    sides_mode: str
    mirrored: list[str] = field(default_factory=list)
    statue: dict | None = None
    grown: dict | None = None
    depth_pixels: int = 0
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def view_names(self) -> list[str]:
        return [v.name for v in self.cameras]


def load_views(ws: Workspace, cfg: FuseConfig) -> list[ViewData]:
    """The workspace's registered views that have a depth map (at least 3)."""
    cams = read_views(ws.sparse)
    photos = photo_cameras(ws)
    views = [ViewData(ws, cams[n], cfg.min_consistency, photos.get(n)) for n in sorted(cams)
             if ws.depth_map(n).exists()]
    if not views:
        raise InputError(f"{ws.stereo / 'depth_maps'}: no depth map matches a camera (run reconstruct first)")
    if len(views) < 3:  # the statue frame, sides and propagation need a baseline of views
        raise InputError(f"{ws.sparse}: {len(views)} registered views with depth maps; fusion needs at least 3")
    if len(views) < len(cams):
        logger.warning("fuse: %d of %d cameras have no depth map; fusing the rest",
                       len(cams) - len(views), len(cams))
    return views


def _backproject(cfg: FuseConfig, views: list[ViewData], source: MaskSource, voxel: float):
    """The voxel-merged candidate points: ({class: per-point arrays}, views without masks)."""
    clouds, missing = accumulate(cfg, views, source, voxel, cfg.method == "naive")
    if len(missing) == len(views):
        raise InputError(f"{source.path}: no masks for any of the {len(views)} views "
                         "(image names must match the workspace's)")
    if missing:
        logger.warning("fuse: no masks for %d of %d views (%s%s); fusing the rest", len(missing),
                       len(views), ", ".join(missing[:5]), ", ..." if len(missing) > 5 else "")
    if sum(len(cl.keys) for cl in clouds.values()) == 0:
        raise InputError(f"{source.path}: every mask of the {len(views) - len(missing)} views is background "
                         "where there is depth; nothing to fuse (no statue found in any view)")
    return {c: cl.result() for c, cl in sorted(clouds.items())}, missing


def _voted(cfg: FuseConfig, res: dict, views: list[ViewData], source: MaskSource, schema: LabelSchema,
           voxel: float, sides: str):
    """Vote labels of the merged points ``res``: (keep (N,) bool, class index (N,),
    confidence (N,), support (N, ceil(V/8)), mirrored view names, grow_statue's figures)."""
    classes = classes_of(schema)
    pairs = pair_channels(schema) if sides == "3d" else []
    acc, view_class, view_pick = vote(res["xyz"], res["normal"], views, source, len(classes), cfg, voxel, pairs)
    mirrored, grown = [], None
    if cfg.mirror_check:
        perm = mirror_permutation(schema)
        flipped = swapped_views(view_class, acc.argmax(1), perm)
        if flipped:
            mirrored = [views[i].view.name for i in flipped]
            logger.warning("fuse: left/right labels look swapped in %d views (%s); using them mirrored",
                           len(flipped), ", ".join(mirrored))
            unswap(acc, view_class, res["xyz"], res["normal"], views, source, perm, cfg, voxel, flipped, view_pick)
    merged = merge_pairs(acc, pairs)  # 3d: part vs body decided side-free, the side later in 3D
    cls = decide(merged, cfg.part_share)
    total = acc.sum(1)
    if source.has_statue and cfg.grow_statue:
        cls, grown = _grown(cls, total, merged, res["xyz"], classes, schema, views, voxel, cfg.part_share)
    confidence = np.where(total > 0, merged[np.arange(len(cls)), cls] / np.maximum(total, 1e-12), 0)
    fold = np.arange(256, dtype=np.uint8)
    for a, b in pairs:
        fold[b] = a
    # a view supports a point when its own votes, by the fused rule, give the point's class
    support = np.packbits(fold[view_pick] == cls[:, None], axis=1)
    for a, b in pairs:  # the 2D-voted side, kept for the report
        cls[(cls == a) & (acc[:, b] > acc[:, a])] = b
    keep = (cls != 0) & (total > 0)
    if not keep.any():
        raise InputError(f"{source.path}: no point won a statue vote in the {len(views)} views; nothing to fuse")
    return keep, cls, confidence, support, mirrored, grown


def _grown(cls, total, merged, xyz, classes, schema, views, voxel, part_share: float) -> tuple[np.ndarray, dict]:
    """``cls`` with the points :func:`..anatomy.statue.grow_statue` joins to the statue
    (seen ones only) given the best of their votes other than background (body where
    they had none), and grow_statue's figures."""
    from ..anatomy.statue import grow_statue

    statue = (cls != 0) & (total > 0)
    plinth = schema.by_name["plinth"].id if "plinth" in schema.by_name else -1
    added, info = grow_statue(xyz, statue, statue & (classes[cls] != plinth), [vd.view for vd in views], voxel)
    added &= total > 0
    info["added"] = int(added.sum())
    fg = merged[added].copy()
    fg[:, 0] = 0
    cls = cls.copy()
    cls[added] = np.maximum(decide(fg, part_share), 1)
    return cls, info


def fuse_cloud(cfg: FuseConfig | dict | None, workspace: Path, source: MaskSource,
               schema: LabelSchema) -> FusedCloud:
    """The labelled statue cloud of a reconstructed workspace from the masks of ``source``
    (see the package doc for the rules); nothing is written."""
    cfg = FuseConfig.from_dict(cfg)
    ws = Workspace(workspace)
    ws.check_dense()
    t = time.perf_counter()
    views = load_views(ws, cfg)
    voxel = cfg.voxel_size or auto_voxel(views, cfg.voxel_factor)
    sides = sides_mode(cfg, schema)
    classes = classes_of(schema)
    timings = {"load": time.perf_counter() - t}
    t = time.perf_counter()
    parts, missing = _backproject(cfg, views, source, voxel)
    res = {k: np.concatenate([r[k] for r in parts.values()]) for k in next(iter(parts.values()))}
    timings["backproject"] = time.perf_counter() - t
    t = time.perf_counter()
    mirrored, grown = [], None
    if cfg.method == "naive":
        cls = np.concatenate([np.full(len(r["xyz"]), c) for c, r in parts.items()])
        confidence, support = np.ones(len(cls), np.float32), res["sources"]
    else:
        keep, cls, confidence, support, mirrored, grown = _voted(cfg, res, views, source, schema, voxel, sides)
        res = {k: v[keep] for k, v in res.items()}
        cls, confidence, support = cls[keep], confidence[keep], support[keep]
    cloud = LabelledCloud(res["xyz"], res["normal"].astype(np.float32), res["rgb"], classes[cls].astype(np.uint8),
                          confidence.astype(np.float32), support, voxel)
    timings["label"] = time.perf_counter() - t
    statue = None
    if not source.has_statue and not cfg.keep_surroundings:
        from ..anatomy.statue import find_statue

        t = time.perf_counter()
        keep, statue = find_statue(cloud.xyz, res["normal"], cloud.label, [vd.view for vd in views],
                                   schema.part_ids, voxel)
        cloud = cloud.select(keep)
        timings["statue"] = time.perf_counter() - t
    logger.info("fuse: %d points (voxel %.4g) from %d views in %.1f s", len(cloud), voxel,
                len(views), sum(timings.values()))
    return FusedCloud(cloud, [vd.view for vd in views], missing, sides, mirrored, statue, grown,
                      int(sum(vd.depth.size for vd in views)), timings)
