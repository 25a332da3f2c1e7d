"""The statue found without a statue mask (part-only COCO) and --keep-surroundings."""
from __future__ import annotations

import numpy as np
import pytest

from heritage3d import evaluate, fuse
from heritage3d.testing.masks import part_only
from heritage3d.core.io import read_json, read_ply, write_json
from heritage3d.core.labels import load_schema

from .conftest import copy_ws


def _outside(ws, scene):
    """Largest distance of a model point outside the GT statue's bounding box, / its height."""
    p, g = read_ply(ws / "model" / "points.ply"), read_ply(scene / "gt" / "points.ply")
    x = np.stack([p["x"], p["y"], p["z"]], 1)
    gx = np.stack([g["x"], g["y"], g["z"]], 1)
    lo, hi = gx.min(0), gx.max(0)
    d = np.linalg.norm(np.maximum(lo - x, 0) + np.maximum(x - hi, 0), axis=1)
    return float(d.max() / (hi[2] - lo[2]))


@pytest.mark.slow  # ~40 s idle: the room of 12 views is fused before the statue is found
def test_part_only_masks_find_the_statue(anatomy_gt_ws, small_scene, tmp_path):
    coco = part_only(read_json(small_scene / "gt" / "annotations.json"), load_schema())
    ann = write_json(tmp_path / "parts.json", coco)
    ws = copy_ws(anatomy_gt_ws, tmp_path / "ws")
    fuse.main({"meshes": False, "views": False}, ws, annotations=ann)
    rep = evaluate.main(None, ws, small_scene)
    assert rep["cloud"]["fscore"] >= 0.95
    assert _outside(ws, small_scene) <= 0.05
    info = read_json(ws / "model" / "manifest.json")["statue"]
    assert info["points_before"] > 5 * info["points_kept"]  # the room was there, and went
    # switched off: the room stays
    fuse.main({"meshes": False, "views": False, "keep_surroundings": True, "sor_std": 0}, ws,
              annotations=ann, overwrite=True)
    assert _outside(ws, small_scene) > 0.5
    assert read_json(ws / "model" / "manifest.json")["statue"] is None
