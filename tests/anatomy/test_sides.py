"""Sides decided in 3D: known toy answers, a mirrored statue, side-free and swapped masks."""
from __future__ import annotations

import numpy as np
import pandas as pd

from heritage3d import evaluate, fuse
from heritage3d.anatomy.frame import Frame, estimate_frame
from heritage3d.testing.masks import side_free, swap_sides
from heritage3d.anatomy.sides import assign_sides
from heritage3d.core.colmap_io import read_views
from heritage3d.core.io import read_json, read_ply, write_json
from heritage3d.core.labels import load_schema

from .conftest import copy_ws

S = load_schema()
LH, RH, LL, RL = (S[n].id for n in ("left_hand", "right_hand", "left_leg", "right_leg"))


def _blob(c, n=200, r=0.03, seed=0):
    return np.asarray(c) + np.random.default_rng(seed).normal(0, r / 3, (n, 3))


def _frame():
    """z up, facing +y: the statue's right is +x; body 0.4 wide."""
    return Frame(np.array([0, 0, 1.0]), np.array([0, 1.0, 0]), np.array([1.0, 0, 0]), np.zeros(3), 1.7, 0.4,
                 "test", "test")


def test_side_free_hands_split_by_the_plane():
    xyz = np.concatenate([_blob([-0.3, 0.1, 1.0]), _blob([0.3, 0.1, 1.0], seed=1)])
    lab = np.full(len(xyz), LH, np.uint8)  # both hands called left_hand in 2D
    out, arrays, rep = assign_sides(xyz, lab, _frame(), S, 0.02, 30)
    assert (out[:200] == LH).all() and (out[200:] == RH).all()
    assert rep["disagreements"] == 1 and rep["low_confidence"] == 0
    np.testing.assert_allclose(np.nanmedian(arrays["side_margin"][200:]), 0.3 / 0.4, atol=0.02)
    assert not arrays["side_2d_agrees"][200:].any() and arrays["side_2d_agrees"][:200].all()


def test_low_confidence_flags_near_the_plane_and_two_on_one_side():
    near = _blob([0.02, 0.2, 1.0])              # a hand in front of the belly
    crossed = np.concatenate([_blob([0.3, 0.1, 0.5], seed=2), _blob([0.15, 0.3, 0.5], seed=3)])
    xyz = np.concatenate([near, crossed])
    lab = np.array([LH] * 200 + [LL] * 400, np.uint8)
    out, arrays, rep = assign_sides(xyz, lab, _frame(), S, 0.02, 30)
    flags = {i["low_confidence"] for i in rep["instances"]}
    assert "near the plane" in flags and "two on one side" in flags
    assert arrays["side_low_confidence"].all()
    assert (out[200:] == RL).all()  # both legs on the right: decided, flagged, not flipped


def test_a_fragment_beside_a_hand_leaves_the_hand_sure():
    hands = np.concatenate([_blob([-0.3, 0.1, 1.0]), _blob([0.3, 0.1, 1.0], seed=1),
                            _blob([0.3, 0.1, 0.6], n=40, seed=2)])  # a 40-point fragment lower right
    lab = np.array([LH] * 200 + [RH] * 240, np.uint8)
    out, arrays, rep = assign_sides(hands, lab, _frame(), S, 0.02, 30)
    assert len(rep["instances"]) == 3 and rep["low_confidence"] == 1
    low = arrays["side_low_confidence"]
    assert not low[:400].any() and low[400:].all()  # only the fragment is in doubt
    assert (out[200:] == RH).all()


def test_mirrored_statue_swaps_every_side_exactly(fused_ws):
    """The model mirrored through its own sagittal plane: every hand/leg point that had
    one side gets the other."""
    p = read_ply(fused_ws / "model" / "points.ply")
    xyz = np.stack([p["x"], p["y"], p["z"]], 1).astype(float)
    nrm = np.stack([p["nx"], p["ny"], p["nz"]], 1).astype(float)
    lab = p["scalar_label"]
    views = list(read_views(fused_ws / "dense" / "sparse").values())
    voxel = read_json(fused_ws / "model" / "manifest.json")["voxel_size"]
    f = estimate_frame(xyz, nrm, lab, views, S, voxel)
    before, _, _ = assign_sides(xyz, lab, f, S, 3 * voxel, 30)
    r = f.right
    mxyz = xyz - 2 * ((xyz - f.origin) @ r)[:, None] * r
    mnrm = nrm - 2 * (nrm @ r)[:, None] * r
    fm = estimate_frame(mxyz, mnrm, lab, views, S, voxel)
    after, _, rep = assign_sides(mxyz, lab, fm, S, 3 * voxel, 30)
    mm = S.mirror_map()
    pair = np.isin(before, [LH, RH, LL, RL])
    assert pair.sum() > 500
    np.testing.assert_array_equal(after[pair], np.vectorize(mm.get)(before[pair]))
    assert rep["disagreements"] == len(rep["instances"]) == 4


def test_side_free_and_swapped_masks_give_the_gt_sides(fused_ws, anatomy_gt_ws, small_scene, tmp_path):
    """Fused from (a) side-free masks and (b) sides swapped in half the views: every
    hand/leg instance on its GT side, part mIoU within 5 % of the GT masks' (fused_ws)."""
    coco = read_json(small_scene / "gt" / "annotations.json")
    ref = evaluate.main(None, fused_ws, small_scene)["labels_3d"]["miou_parts"]  # GT masks
    for name, variant in (("free", side_free(coco, S)), ("swapped", swap_sides(coco, S, 0.5, 0)[0])):
        ws = copy_ws(anatomy_gt_ws, tmp_path / name)
        fuse.main({"meshes": False, "views": False}, ws, annotations=write_json(tmp_path / f"{name}.json", variant))
        rep = evaluate.main(None, ws, small_scene)
        assert rep["sides_3d"]["total"] >= 4
        assert rep["sides_3d"]["correct"] == rep["sides_3d"]["total"], (name, rep["sides_3d"])
        assert rep["labels_3d"]["miou_parts"] >= 0.95 * ref, (name, ref)
        parts = pd.read_csv(ws / "model" / "parts.csv")
        hands = parts[parts["label"].isin(["left_hand", "right_hand"])]
        assert hands["side_margin"].notna().all() and (hands["side_margin"].abs() > 0.1).all()
        man = read_json(ws / "model" / "manifest.json")["sides"]
        assert man["mode"] == "3d" and len(man["instances"]) >= 4
        if name == "free":  # the right members were voted left in 2D
            assert man["disagreements"] >= 2


def test_sides_2d_keeps_the_votes(fused_ws, anatomy_gt_ws, small_scene, tmp_path):
    coco = read_json(small_scene / "gt" / "annotations.json")
    ws = copy_ws(anatomy_gt_ws, tmp_path / "ws")
    fuse.main({"meshes": False, "views": False, "sides": "2d"}, ws,
              annotations=write_json(tmp_path / "free.json", side_free(coco, S)))
    parts = pd.read_csv(ws / "model" / "parts.csv")
    assert not (parts["label"] == "right_hand").any()  # nobody voted right in 2D
    assert read_json(ws / "model" / "manifest.json")["sides"]["mode"] == "2d"
