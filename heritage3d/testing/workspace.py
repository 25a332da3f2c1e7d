"""A fusion-ready workspace from synth ground truth: exact cameras and depth, for tests
and benchmarks that check fusion and what follows it apart from reconstruction."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .. import logger
from ..core.colmap_io import read_views, write_array
from ..core.errors import InputError
from ..core.io import atomic_dir
from ..core.workspace import Workspace
from ..synth import gt_depth_path


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:  # other file system, or links not allowed
        shutil.copy2(src, dst)


def workspace_from_gt(synth_out: Path, ws: Path, overwrite: bool = False) -> Path:
    """Build a fusion-ready workspace from ``heritage3d synth`` ground truth.

    GT cameras become ``WS/dense/sparse``, images are hard-linked (or copied) into
    ``WS/dense/images`` and GT z-depth (metres, inf = miss) is written as COLMAP
    arrays with 0 for inf. No normal or consistency maps: fusion then estimates
    normals from the depth maps and treats every depth pixel as consistent.
    Only ``WS/dense`` is written (atomically); returns ``ws``.
    """
    synth_out, ws = Path(synth_out), Workspace(ws)
    gt = synth_out / "gt"
    views = read_views(gt / "sparse")
    if not views:
        raise InputError(f"{gt / 'sparse'}: no registered images")
    logger.info("workspace_from_gt: %s -> %s (%d views)", synth_out, ws.root, len(views))
    ws.root.mkdir(parents=True, exist_ok=True)
    with atomic_dir(ws.dense, overwrite) as tmp:
        shutil.copytree(gt / "sparse", tmp / "sparse")
        (tmp / "images").mkdir()
        (tmp / "stereo" / "depth_maps").mkdir(parents=True)
        for name, v in tqdm(sorted(views.items()), desc="gt workspace", unit="view", leave=False):
            src = synth_out / "images" / name
            dpath = gt_depth_path(gt, name)
            if not src.exists() or not dpath.exists():
                raise InputError(f"{synth_out}: missing image or GT depth for {name}")
            _link_or_copy(src, tmp / "images" / name)
            depth = np.load(dpath).astype(np.float32)
            if depth.shape != (v.height, v.width):
                raise InputError(f"{dpath}: depth is {depth.shape[1]}x{depth.shape[0]}, "
                                 f"camera is {v.width}x{v.height}")
            depth[~np.isfinite(depth)] = 0.0
            write_array(depth, tmp / "stereo" / "depth_maps" / f"{name}.geometric.bin")
    return ws.root
