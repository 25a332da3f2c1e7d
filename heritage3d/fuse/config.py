"""The fuse stage's typed config: fusion and voting, with the index step's options as a section."""
from __future__ import annotations

from pathlib import Path
from typing import Literal

from ..core.config import Config, setting
from ..core.errors import InputError
from ..index import IndexConfig


class FuseConfig(Config, name="fuse"):
    """Options of ``heritage3d fuse`` (the fuse stage of ``run``). The index step's
    options are the ``index`` section of the object (``cfg.index.meshes``, what
    :func:`heritage3d.index.build_model` takes); in every mapping and on the command
    line they stand beside fuse's own (``--no-meshes``, ``{"meshes": False}``; a nested
    ``{"index": {...}}`` is read too). The two sets share no name."""

    index: IndexConfig = setting(IndexConfig, "The index step: outliers, part instances, meshes.", cli="flat")
    frame: str | None = setting(
        None, "The statue frame of an earlier fusion of these cameras (its WS/model/frame.json; adapt keeps a "
              "copy in its run folder): up, front and sagittal plane kept instead of estimated again; refused "
              "for another reconstruction's cameras.")
    method: Literal["vote", "naive"] = setting(
        "vote", "vote: occlusion-aware multi-view voting; naive: per-view masks united (baseline).")
    voxel_size: float | None = setting(None, "Fusion voxel in scene units (default: voxel_factor x one median "
                                             "pixel footprint).")
    voxel_factor: float = setting(1.0, "The automatic voxel in median pixel footprints.")
    min_consistency: int = setting(1, "A depth pixel needs this many confirming views (when maps exist).")
    depth_tolerance: float = setting(0.01, "Visibility test: |z - depth| < max(this x z, 2 voxels).")
    min_cos: float = setting(0.05, "Views more grazing than this (cosine) do not vote.")
    view_chunk: int = setting(8, "Views back-projected together (bounds memory).", rerun=False)
    part_share: float = setting(
        0.3, "vote: a point the plain vote calls body takes its best part when that part has at least this "
             "share of the part + body votes (0.5 = plain argmax; segmenters miss parts more often than they "
             "invent them).")
    mirror_check: bool = setting(True, "vote: detect views with left/right swapped and use them mirrored.")
    labels: str | None = setting(None, "Label schema file (default: the bundled one).")
    sides: Literal["3d", "2d"] | None = setting(
        None, "3d: anatomical left/right of each hand/leg instance from the statue's sagittal plane (default "
              "when the schema has mirror pairs); 2d: as the masks voted.")
    keep_surroundings: bool = setting(
        False, "Part-only masks (no statue class): keep the room instead of finding the statue.")
    grow_statue: bool = setting(
        True, "With a statue class: points the masks call background but joined in 3D to the statue, above its "
              "feet (arms and heads a coarse statue mask misses), are statue too, labelled by their best other "
              "vote.")
    views: bool = setting(True, "Render the model's labels back into the photos (WS/model/views).")
    prior: bool = setting(True, "Combine the pose prior's probabilities (SEG/prior, from segment --prior) with "
                                "the masks where it found a figure.")
    prior_weight: float = setting(0.5, "The prior's weight against the other masks where it found a figure "
                                       "(0..1; see docs/prior.md).")

    def check(self):
        if not 0 <= self.prior_weight <= 1:
            raise InputError(f"prior_weight must be in [0, 1], got {self.prior_weight}")
        if not 0 < self.part_share <= 0.5:
            raise InputError(f"part_share must be in (0, 0.5], got {self.part_share}")
        if self.frame is not None and not Path(self.frame).is_file():
            raise InputError(f"{self.frame}: no such frame file")
