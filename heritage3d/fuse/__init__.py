"""``heritage3d fuse``: labelled 2D masks + depth maps -> one labelled 3D point cloud.

Two methods:

``naive`` (the seed's method, the measured baseline)
    per view, each hard label mask AND valid depth -> back-projected points of that
    label; the clouds of one label are united (voxel-merged per label).
``vote`` (default)
    one dense cloud from every view's (consistency-filtered) depth pixels that its
    own view thinks are statue, voxel-merged (each point keeps the views it came
    from); every point is projected into every view, and where it passes a depth
    test against that view's depth map (it is visible there) it adds that view's
    class probabilities, weighted by the cosine of the viewing angle. Label =
    argmax (background winners are dropped, so the room around the statue goes),
    except that a body winner takes its best part where that part has at least
    ``part_share`` (0.3) of the part + body votes (see :func:`decide`);
    confidence = the winner's share of the weighted votes, supporting views =
    the views whose own votes, by the same rule, give the winner. A mirror check then finds views
    whose left/right labels agree with the consensus far better when swapped (a
    typical segmenter confusion) and counts their votes mirrored.

Class probabilities come from ``--segments`` (the segment stage's ``probs/*.npz``)
or from COCO annotations / results (``--annotations``): part masks, plus an
optional whole-object ``statue`` mask that separates the statue from its
surroundings. The result goes to :mod:`heritage3d.index`, which writes ``WS/model``.

Anatomy (docs/anatomy.md): with ``sides`` 3d (the default when the schema has mirror
pairs) each pair's votes are summed for the part/body decision and the side is decided
in 3D by :mod:`heritage3d.anatomy.sides` (in index); masks without a statue class get
the statue found by :mod:`heritage3d.anatomy.statue`; ``views`` renders the model's
labels back into every photo (:mod:`heritage3d.anatomy.propagate`).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .. import logger
from ..core.cloud import popcount
from ..core.colmap_io import read_views
from ..core.errors import InputError
from ..index import build_model
from ..core.io import read_json
from ..core.labels import LabelSchema, load_schema
from ..core.reruns import differences, file_record, files_record, refuse
from ..core.views import photo_cameras
from ..core.workspace import Workspace
from .config import FuseConfig
from .geometry import ViewData, auto_voxel
from .sources import MaskSource, PriorSource, classes_of, mask_source
from .vote import decide, merge_pairs, mirror_permutation, pair_channels, sides_mode, swapped_views, unswap, vote
from .voxel import accumulate

default_conf = FuseConfig.defaults()  # derived, for reading only


def _checked(conf: dict | None) -> dict:
    """The full, checked configuration (:class:`FuseConfig`); a bad value is an InputError."""
    return FuseConfig.resolve(conf)


def fuse_cloud(conf: dict, workspace: Path, source: MaskSource, schema: LabelSchema) -> dict:
    """Labelled statue cloud of a workspace (no outlier removal / instances yet).

    Returns a dict of per-point arrays: xyz (N, 3) float64, normal (N, 3), rgb (N, 3)
    uint8, label (N,) uint8 label ids, confidence (N,) float32 in [0, 1], views (N,)
    supporting views and support (N, ceil(V/8)) uint8 their bit set, plus `view_names`, `voxel_size`, `missing` (views without
    masks), `depth_pixels` (input pixels) and `timings`."""
    conf = _checked(conf)
    ws = Workspace(workspace)
    ws.check_dense()
    t0 = time.perf_counter()
    grown = None
    cams = read_views(ws.sparse)
    views = [ViewData(ws, cams[n], conf) for n in sorted(cams) if ws.depth_map(n).exists()]
    if not views:
        raise InputError(f"{ws.stereo / 'depth_maps'}: no depth map matches a camera (run reconstruct first)")
    if len(views) < 3:  # the statue frame, sides and propagation need a baseline of views
        raise InputError(f"{ws.sparse}: {len(views)} registered views with depth maps; fusion needs at least 3")
    if len(views) < len(cams):
        logger.warning("fuse: %d of %d cameras have no depth map; fusing the rest",
                       len(cams) - len(views), len(cams))
    voxel = conf["voxel_size"] or auto_voxel(views, conf["voxel_factor"])
    source.photo_cameras = photo_cameras(ws)
    classes = classes_of(schema)
    naive = conf["method"] == "naive"
    sides = sides_mode(conf, schema)
    mirrored: list[str] = []
    timings = {"load": time.perf_counter() - t0}

    t = time.perf_counter()
    clouds, missing = accumulate(conf, views, source, voxel, naive)
    if len(missing) == len(views):
        raise InputError(f"{source.path}: no masks for any of the {len(views)} views "
                         "(image names must match the workspace's)")
    if missing:
        logger.warning("fuse: no masks for %d of %d views (%s%s); fusing the rest", len(missing),
                       len(views), ", ".join(missing[:5]), ", ..." if len(missing) > 5 else "")
    if sum(len(cl.keys) for cl in clouds.values()) == 0:
        raise InputError(f"{source.path}: every mask of the {len(views) - len(missing)} views is background "
                         "where there is depth; nothing to fuse (no statue found in any view)")
    parts = {c: cl.result() for c, cl in sorted(clouds.items())}
    res = {k: np.concatenate([r[k] for r in parts.values()]) for k in next(iter(parts.values()))}
    timings["backproject"] = time.perf_counter() - t
    t = time.perf_counter()
    if naive:
        cls = np.concatenate([np.full(len(r["xyz"]), c) for c, r in parts.items()])
        confidence = np.ones(len(cls), np.float32)
        support = res["sources"]
    else:
        pairs = pair_channels(schema) if sides == "3d" else []
        acc, view_class, view_pick = vote(res["xyz"], res["normal"], views, source, len(classes), conf, voxel,
                                          pairs)
        if conf["mirror_check"]:
            perm = mirror_permutation(schema)
            flipped = swapped_views(view_class, acc.argmax(1), perm)
            if flipped:
                mirrored = [views[i].view.name for i in flipped]
                logger.warning("fuse: left/right labels look swapped in %d views (%s); using them mirrored",
                               len(flipped), ", ".join(mirrored))
                unswap(acc, view_class, res["xyz"], res["normal"], views, source, perm, conf, voxel, flipped,
                       view_pick)
        merged = merge_pairs(acc, pairs)  # 3d: part vs body decided side-free, the side later in 3D
        cls = decide(merged, float(conf["part_share"]))
        total = acc.sum(1)
        if source.has_statue and conf["grow_statue"]:
            cls, grown = _grown(cls, total, merged, res["xyz"], classes, schema, views, voxel, conf)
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
            raise InputError(f"{source.path}: no point won a statue vote in the {len(views)} views; "
                             "nothing to fuse")
        res = {k: v[keep] for k, v in res.items()}
        cls, confidence, support = cls[keep], confidence[keep], support[keep]
    label = classes[cls]
    timings["label"] = time.perf_counter() - t
    statue = None
    if not source.has_statue and not conf["keep_surroundings"]:
        from ..anatomy.statue import find_statue

        t = time.perf_counter()
        keep, statue = find_statue(res["xyz"], res["normal"], label, [vd.view for vd in views],
                                   schema.part_ids, voxel)
        res = {k: v[keep] for k, v in res.items()}
        label, confidence, support = label[keep], confidence[keep], support[keep]
        timings["statue"] = time.perf_counter() - t
    logger.info("fuse: %d points (voxel %.4g) from %d views in %.1f s", len(label), voxel,
                len(views), sum(timings.values()))
    return {"xyz": res["xyz"], "normal": res["normal"].astype(np.float32), "rgb": res["rgb"],
            "label": label.astype(np.uint8), "confidence": confidence.astype(np.float32),
            "views": popcount(support).astype(np.uint16), "support": support, "view_names": [vd.view.name for vd in views],
            "voxel_size": voxel, "missing": missing, "mirrored": mirrored, "timings": timings,
            "sides_mode": sides, "statue": statue, "grown": grown, "cameras": [vd.view for vd in views],
            "depth_pixels": int(sum(vd.depth.size for vd in views))}


def _grown(cls, total, merged, xyz, classes, schema, views, voxel, conf) -> tuple[np.ndarray, dict]:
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
    cls[added] = np.maximum(decide(fg, float(conf["part_share"])), 1)
    return cls, info


def input_records(ws: Workspace, source: MaskSource) -> dict:
    """The fusion's inputs with the sha256 of each file: masks, depth maps, cameras."""
    prior = None
    if isinstance(source, PriorSource):
        prior = files_record(source.prior.path, source.prior.files(), kind="prior")
        source = source.other
    masks = (None if source is None else file_record(source.path, kind=source.kind) if source.kind == "annotations"
             else files_record(source.path, source.files(), kind=source.kind))
    depth = [ws.depth_map(n) for n in sorted(read_views(ws.sparse)) if ws.depth_map(n).exists()]
    return {"masks": masks, **({"prior": prior} if prior else {}), "depth_maps": files_record(ws.stereo / "depth_maps", depth),
            "cameras": files_record(ws.sparse, [p for p in ws.sparse.iterdir() if p.is_file()])}


def prior_folder(segments: Path | None, prior: Path | None, use: bool) -> Path | None:
    """The pose prior to combine: ``prior``, else ``SEG/prior`` when the segments have one."""
    if not use:
        return None
    if prior is not None:
        return Path(prior)
    if segments is not None and (Path(segments) / "prior" / "probs").is_dir():
        return Path(segments) / "prior"
    return None


def main(conf: dict | None, workspace: Path, segments: Path | None = None,
         annotations: Path | None = None, overwrite: bool = False, prior: Path | None = None) -> Path:
    """Fuse the masks (``segments`` folder or COCO ``annotations``, with the pose prior of
    ``prior`` or ``SEG/prior`` unless ``conf.prior`` is off) of a reconstructed
    workspace into the indexed model ``WS/model``; returns its path. A model made with
    the same options and inputs (its manifest says) is reused; one made otherwise is
    refused, naming what changed, unless ``overwrite``."""
    conf = _checked(conf)
    ws = Workspace(workspace)
    schema = load_schema(conf["labels"])
    source = mask_source(segments, annotations, schema, prior_folder(segments, prior, conf["prior"]),
                         conf["prior_weight"])
    ws.check_dense()
    inputs = input_records(ws, source)
    manifest = ws.model / "manifest.json"
    if manifest.exists() and not overwrite:  # reuse only a model made the same way
        old = read_json(manifest)
        changed = differences({"config": FuseConfig.outcome(old.get("parameters") or {}), "inputs": old.get("inputs")},
                              FuseConfig.outcome(conf), inputs)
        if changed:
            raise refuse("fuse", ws.model, changed)
        logger.info("fuse: %s was made with these options and inputs, reused (overwrite to redo)", ws.model)
        _propagate(conf, ws, resume=True)
        return ws.model
    logger.info("fuse %s: %s", ws.root, conf)
    fused = fuse_cloud(conf, ws.root, source, schema)
    out = build_model(conf, fused, schema, ws.model, inputs, overwrite=True)
    _propagate(conf, ws)
    return out


def _propagate(conf: dict, ws: Workspace, resume: bool = False) -> None:
    """The model's labels rendered into the views (``views``); with ``resume``, only when a
    killed run left them unwritten (``WS/model/annotations.json`` is written last)."""
    if not conf["views"] or (resume and (ws.model / "annotations.json").exists()):
        return
    from ..anatomy.propagate import main as propagate

    if resume:
        logger.info("fuse: %s has no propagated labels yet (interrupted?); writing them", ws.model)
    propagate({"labels": conf["labels"]}, ws.root)
