"""``heritage3d fuse``: labelled 2D masks + depth maps -> one labelled 3D point cloud.

Two methods:

``naive`` (the baseline)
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
    ``part_share`` of the part + body votes (see :func:`.vote.decide`);
    confidence = the winner's share of the weighted votes, supporting views =
    the views whose own votes, by the same rule, give the winner. A mirror check then finds views
    whose left/right labels agree with the consensus far better when swapped (a
    typical segmenter confusion) and counts their votes mirrored.

Class probabilities come from ``--segments`` (the segment stage's ``probs/*.npz``)
or from COCO annotations / results (``--annotations``): part masks, plus an
optional whole-object ``statue`` mask that separates the statue from its
surroundings. :func:`fuse_cloud` gives the labelled cloud (:class:`FusedCloud`);
:mod:`.model` removes outliers, runs the anatomy step and hands the cloud to
:mod:`heritage3d.index`, which writes ``WS/model``.

Anatomy (docs/anatomy.md): with ``sides`` 3d (the default when the schema has mirror
pairs) each pair's votes are summed for the part/body decision and the side is decided
in 3D by :mod:`heritage3d.anatomy.sides`; masks without a statue class get the statue
found by :mod:`heritage3d.anatomy.statue`; ``views`` renders the model's labels back
into every photo (:mod:`heritage3d.anatomy.propagate`).

Reruns: ``WS/model/manifest.json`` is the stage's :class:`~heritage3d.core.reruns.Rerun`
record (options, the inputs' sha256, version) besides its archive fields.
"""
from __future__ import annotations

from pathlib import Path

from .. import logger
from ..core.colmap_io import read_views
from ..core.labels import load_schema
from ..core.reruns import Rerun, file_record, files_record
from ..core.workspace import Workspace
from .cloud import FusedCloud, fuse_cloud
from .config import FuseConfig
from .model import write_model
from .sources import MaskSource, PriorSource, mask_source

__all__ = ["FuseConfig", "FusedCloud", "fuse_cloud", "main"]


def input_records(ws: Workspace, source: MaskSource, cfg: FuseConfig) -> dict:
    """The fusion's inputs with the sha256 of each file: masks, depth maps, cameras, frame."""
    prior = None
    if isinstance(source, PriorSource):
        prior = files_record(source.prior.path, source.prior.files(), kind="prior")
        source = source.other
    masks = (None if source is None else file_record(source.path, kind=source.kind) if source.kind == "annotations"
             else files_record(source.path, source.files(), kind=source.kind))
    depth = [ws.depth_map(n) for n in sorted(read_views(ws.sparse)) if ws.depth_map(n).exists()]
    return {"masks": masks, **({"prior": prior} if prior else {}),
            **({"frame": file_record(Path(cfg.frame))} if cfg.frame else {}),
            "depth_maps": files_record(ws.stereo / "depth_maps", depth),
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


def main(cfg: FuseConfig | dict | None, workspace: Path, segments: Path | None = None,
         annotations: Path | None = None, overwrite: bool = False, prior: Path | None = None) -> Path:
    """Fuse the masks (``segments`` folder or COCO ``annotations``, with the pose prior of
    ``prior`` or ``SEG/prior`` unless ``cfg.prior`` is off) of a reconstructed
    workspace into the indexed model ``WS/model``; returns its path. A model made with
    the same options and inputs (its manifest says) is reused; one made otherwise is
    refused, naming what changed, unless ``overwrite``."""
    cfg = FuseConfig.from_dict(cfg)
    ws = Workspace(workspace)
    schema = load_schema(cfg.labels)
    source = mask_source(segments, annotations, schema, prior_folder(segments, prior, cfg.prior), cfg.prior_weight)
    ws.check_dense()
    record = Rerun.of("fuse", ws.model / "manifest.json", ws.model, cfg, input_records(ws, source, cfg))
    if record.plan(overwrite) == "same":
        logger.info("fuse: %s was made with these options and inputs, reused (overwrite to redo)", ws.model)
        _propagate(cfg, ws, resume=True)
        return ws.model
    logger.info("fuse %s: %s", ws.root, cfg)
    out = write_model(cfg, fuse_cloud(cfg, ws.root, source, schema), schema, record)
    _propagate(cfg, ws)
    return out


def _propagate(cfg: FuseConfig, ws: Workspace, resume: bool = False) -> None:
    """The model's labels rendered into the views (``views``); with ``resume``, only when a
    killed run left them unwritten (``WS/model/annotations.json`` is written last)."""
    if not cfg.views or (resume and (ws.model / "annotations.json").exists()):
        return
    from ..anatomy.propagate import PropagateConfig
    from ..anatomy.propagate import main as propagate

    if resume:
        logger.info("fuse: %s has no propagated labels yet (interrupted?); writing them", ws.model)
    propagate(PropagateConfig(labels=cfg.labels), ws.root)
