"""Workspace paths (fixed names, see docs/formats.md) and a ground-truth workspace builder.

``WS/dense/sparse/``                                   undistorted PINHOLE COLMAP model
``WS/dense/images/<name>``                             the views
``WS/dense/stereo/depth_maps/<name>.geometric.bin``    float32 z-depth, 0 = invalid
``WS/dense/stereo/normal_maps/<name>.geometric.bin``   (H, W, 3) camera-frame normals
``WS/dense/stereo/consistency_maps/<name>.geometric.bin`` confirming neighbour views
``WS/segments/``                                        the segment stage's output
``WS/prior/``                                           the pose prior's (segment format)
``WS/keypoint_masks/<name>.png``                        SfM keypoint masks (--mask-background)
``WS/model/``                                           the indexed model (fuse)
``WS/exports/``                                         export
``WS/report/``                                          diagnostics
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from . import logger
from .colmap_io import read_views, write_array
from .errors import InputError
from .io import atomic_dir


@dataclass(frozen=True)
class Workspace:
    root: Path

    def __post_init__(self):
        object.__setattr__(self, "root", Path(self.root))

    # the fixed sub-folders (docs/formats.md): WS/<name>, or WS/dense/<name>
    dense = property(lambda self: self.root / "dense")
    sparse = property(lambda self: self.dense / "sparse")
    images = property(lambda self: self.dense / "images")
    stereo = property(lambda self: self.dense / "stereo")
    segments = property(lambda self: self.root / "segments")
    prior = property(lambda self: self.root / "prior")
    keypoint_masks = property(lambda self: self.root / "keypoint_masks")
    model = property(lambda self: self.root / "model")
    exports = property(lambda self: self.root / "exports")
    report = property(lambda self: self.root / "report")

    def stereo_map(self, kind: str, name: str) -> Path:
        """``WS/dense/stereo/<kind>_maps/<name>.geometric.bin`` (kind: depth, normal, consistency)."""
        return self.stereo / f"{kind}_maps" / f"{name}.geometric.bin"

    def depth_map(self, name: str) -> Path:
        return self.stereo_map("depth", name)

    def normal_map(self, name: str) -> Path:
        return self.stereo_map("normal", name)

    def consistency_map(self, name: str) -> Path:
        return self.stereo_map("consistency", name)

    def check_dense(self) -> None:
        """One-line error unless the reconstruct stage's dense outputs are here."""
        if not (self.sparse / "images.bin").exists() and not (self.sparse / "images.txt").exists():
            raise InputError(f"{self.sparse}: no camera model in the workspace (run reconstruct first)")
        if not (self.stereo / "depth_maps").is_dir() or not any((self.stereo / "depth_maps").iterdir()):
            raise InputError(f"{self.stereo / 'depth_maps'}: no depth maps in the workspace "
                             "(run reconstruct first)")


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
    from .synth import gt_depth_path  # lead-owned GT layout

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
