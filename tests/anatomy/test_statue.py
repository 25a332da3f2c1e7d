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


def _column(rng, centre, n, height=1.8, radius=0.25):
    """n points of an upright column (a statue's stand-in) at ``centre`` (x, y), metres."""
    a, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, height, n)
    return np.column_stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a), z])


def test_separate_statues_finds_two_apart_and_keeps_one_with_its_fragments():
    from heritage3d.anatomy.statue import separate_statues, statue_components

    rng, voxel = np.random.default_rng(0), 0.02
    one, other = _column(rng, (-0.9, 0), 20000), _column(rng, (0.9, 0), 15000)
    xyz = np.vstack([one, other])
    masks = separate_statues(xyz, statue_components(xyz, voxel))
    assert len(masks) == 2 and masks[0][:20000].all() and not masks[0][20000:].any()  # largest first
    assert masks[1][20000:].all()
    speck = rng.normal([0.9, 0, 0.5], 0.02, (800, 3))  # a loose fragment: neither large nor tall
    gap = one.copy()
    gap[gap[:, 2] > 1.0, 2] += 3 * voxel  # a depth hole across the statue, under link x voxel
    xyz = np.vstack([gap, speck])
    masks = separate_statues(xyz, statue_components(xyz, voxel))
    assert len(masks) == 1 and masks[0].all()


def test_loose_specks_far_from_the_statue_go_a_near_piece_stays():
    """Pieces under ``share`` of the points: one 0.5 m below the 1.8 m column (28 % of its
    extent) is a speck at gap 0.05; one 5 cm beside it (beyond the 4-voxel link, under 5 %)
    is not; at gap 0.5 neither is."""
    from heritage3d.anatomy.statue import loose_specks, statue_components

    rng, voxel = np.random.default_rng(1), 0.005
    column = _column(rng, (0, 0), 20000)
    far = rng.normal([0, 0, -0.5], 0.01, (40, 3))
    near = rng.normal([0.3, 0, 1.0], 0.003, (40, 3))  # 5 cm off the column's surface
    xyz = np.vstack([column, far, near])
    comp = statue_components(xyz, voxel)
    specks = loose_specks(xyz, comp, share=0.005, gap=0.05)
    assert specks[20000:20040].all() and not specks[:20000].any() and not specks[20040:].any()
    assert not loose_specks(xyz, comp, share=0.005, gap=0.5).any()
