"""Workspace paths (fixed names, see docs/formats.md), each named once here.

``WS/database.db``                                      the SfM's COLMAP database (reconstruct)
``WS/sparse/``                                          the SfM model, the photos' own cameras (reconstruct)
``WS/images/``                                          upright/decoded/smaller photo copies, where needed
``WS/report/stages.json``                               reconstruct's rerun record and finished steps
``WS/dense/sparse/``                                    undistorted PINHOLE COLMAP model
``WS/dense/images/<name>``                              the views
``WS/dense/stereo/depth_maps/<name>.geometric.bin``     float32 z-depth, 0 = invalid
``WS/dense/stereo/normal_maps/<name>.geometric.bin``    (H, W, 3) camera-frame normals
``WS/dense/stereo/consistency_maps/<name>.geometric.bin`` confirming neighbour views
``WS/segments/``                                        the segment stage's output
``WS/prior/``                                           the pose prior's (segment format)
``WS/keypoint_masks/<name>.png``                        SfM keypoint masks (--mask-background)
``WS/model/``                                           the indexed model (fuse)
``WS/exports/``                                         export
``WS/report/``                                          diagnostics
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .errors import InputError


@dataclass(frozen=True)
class Workspace:
    root: Path

    def __post_init__(self):
        object.__setattr__(self, "root", Path(self.root))

    # the fixed sub-folders (docs/formats.md): WS/<name>, or WS/dense/<name>
    database = property(lambda self: self.root / "database.db")
    sfm = property(lambda self: self.root / "sparse")  # the SfM model (distorted cameras); not `sparse`
    photo_copies = property(lambda self: self.root / "images")  # what SfM read where photos needed a copy
    sfm_work = property(lambda self: self.root / ".sfm.tmp")  # SfM's scratch, renamed into place when done
    dense_work = property(lambda self: self.root / ".dense.tmp")  # undistortion's, renamed to dense/
    dense = property(lambda self: self.root / "dense")
    sparse = property(lambda self: self.dense / "sparse")  # the undistorted PINHOLE model
    images = property(lambda self: self.dense / "images")  # the undistorted views
    stereo = property(lambda self: self.dense / "stereo")
    segments = property(lambda self: self.root / "segments")
    prior = property(lambda self: self.root / "prior")
    keypoint_masks = property(lambda self: self.root / "keypoint_masks")
    model = property(lambda self: self.root / "model")
    exports = property(lambda self: self.root / "exports")
    report = property(lambda self: self.root / "report")
    reconstruct_record = property(lambda self: self.report / "stages.json")
    sfm_report = property(lambda self: self.report / "sfm.json")

    def stereo_map(self, kind: str, name: str) -> Path:
        """``WS/dense/stereo/<kind>_maps/<name>.geometric.bin`` (kind: depth, normal, consistency)."""
        return self.stereo / f"{kind}_maps" / f"{name}.geometric.bin"

    def raw_depth_map(self, name: str) -> Path:
        """``WS/dense/stereo/depth_maps/<name>.photometric.bin``: the sweep's depth, before filtering."""
        return self.stereo / "depth_maps" / f"{name}.photometric.bin"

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
