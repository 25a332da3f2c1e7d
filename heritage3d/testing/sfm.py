"""SfM fixtures for benchmarks and tests (not used by the stages): each attempt's model
as the mapper left it, and a rerun record for a workspace made without reconstruct."""
from __future__ import annotations

import contextlib
from pathlib import Path

from ..core.workspace import Workspace

# reconstruct's options for the small ring scenes of the tests (fewer features, neighbours
# and dense pixels): seconds instead of minutes, still the full pipeline
FAST_CLI = ["--max-num-features", "1024", "--neighbors", "5", "--best-k", "3", "--filter-neighbors", "6",
            "--dense-max-size", "280"]


@contextlib.contextmanager
def mapped_models(models: dict):
    """While open, ``reconstruct.sfm.mapper.run_sfm`` puts each attempt's model into
    ``models`` (label -> a copy of the Reconstruction, or None), as mapped: before the
    last views and the refinement."""
    import pycolmap

    from ..reconstruct.sfm import mapper
    real = mapper._map

    def keep(cfg, db, folder, out):
        rec = real(cfg, db, folder, out)
        models[Path(out).parent.name] = pycolmap.Reconstruction(rec) if rec is not None else None
        return rec

    mapper._map = keep
    try:
        yield models
    finally:
        mapper._map = real


def record_reconstruct(ws: Path, images: Path, cfg=None) -> Path:
    """Write reconstruct's rerun record into ``ws`` (whose cameras and depth maps came from
    elsewhere, e.g. :func:`.workspace.workspace_from_gt`) as if ``reconstruct`` had made
    them from ``images`` with ``cfg``: a later reconstruct with those skips."""
    from ..core.reruns import Rerun
    from ..reconstruct import STAGES, _inputs, _mask_source
    from ..reconstruct.config import ReconstructConfig
    from ..reconstruct.images import list_images

    cfg, ws, images = ReconstructConfig.from_dict(cfg), Workspace(ws), Path(images)
    names, _ = list_images(images, cfg.mask_dir)
    rerun = Rerun.of("reconstruct", ws.reconstruct_record, ws.root, cfg, _inputs(images, names, _mask_source(cfg, ws)))
    rerun.save(**{s: {"seconds": 0.0, "from": "elsewhere"} for s in STAGES}, complete=True)
    return ws.reconstruct_record
