"""Anatomical sides decided in 3D.

The two members of each mirror pair (left/right hand, left/right leg, from the
schema's ``mirror`` entries) are merged, split into 3D instances by connectivity,
and every instance gets the side of the sagittal plane its points lie on, whatever
the 2D votes said: right = front x up. Per instance:

margin
    median signed distance of its points from the sagittal plane / the body width
    (positive = the statue's right); ``|margin| < low_margin`` (0.1: a limb on the
    plane) is flagged low-confidence;
straddle
    an instance with more than ``max_straddle`` (0.25) of its points on the other side
    of the plane (legs touching at the crotch, joined hands) is split at the plane,
    each half an instance (``split`` in the report);
crowded
    two instances of one pair on the same side with both above ``min_points`` (crossed
    arms or legs?) are flagged, except the largest when the next holds less than
    ``CROWD_SHARE`` of its points (a fragment beside a hand does not put that hand's side
    in doubt);
2D vote
    the majority of its points' 2D-sided labels; a disagreement with the 3D side goes
    to the report (``sides`` in the manifest) instead of flipping silently.

When the frame has no front (no face), the lateral axis still separates the
instances, and its sign is the one under which most points keep their 2D-voted
side (``front_source = 2d-votes``); without a lateral axis the 2D sides stay.
"""
from __future__ import annotations



import numpy as np

from .. import logger
from ..core.config import Config, setting
from ..core.labels import LabelSchema
from .frame import Frame, mirror_pairs

CROWD_SHARE = 0.25


class SidesConfig(Config, name="sides"):
    """Options of the anatomical left/right decision in 3D (fuse)."""

    low_margin: float = setting(0.1, "|margin| below this: low confidence.")
    max_straddle: float = setting(0.25, "Share of points across the sagittal plane above this: low confidence.")


def _components(xyz: np.ndarray, radius: float) -> np.ndarray:
    from ..core.cloud import components  # one connectivity rule for instances and sides
    return components(xyz, radius)


def _instances(xyz: np.ndarray, label: np.ndarray, signed: np.ndarray, pairs, radius: float, min_points: int,
               max_straddle: float) -> list[dict]:
    """The mirror-pair instances (3D components of each pair's points, split at the
    sagittal plane when they straddle it) with at least ``min_points`` points: their
    members, median signed distance ``margin``, straddle share and 2D votes."""
    insts = []
    for left, right in pairs:
        idx = np.flatnonzero(np.isin(label, (left, right)))
        if len(idx) == 0:
            continue
        comp = _components(xyz[idx], radius)
        for c in range(comp.max() + 1):
            members = idx[comp == c]
            if len(members) < min_points:
                continue
            m = float(np.median(signed[members]))
            straddle = float((np.sign(signed[members]) != np.sign(m)).mean())
            # one component across the plane (legs touching at the crotch, joined hands):
            # split at the plane, each half an instance
            pieces = [members] if straddle <= max_straddle else \
                [members[signed[members] > 0], members[signed[members] <= 0]]
            for mem in pieces:
                if len(mem) < min_points:
                    continue
                m = float(np.median(signed[mem]))
                vote_right = int((label[mem] == right).sum())
                insts.append({"pair": (left, right), "members": mem, "margin": m,
                              "straddle": float((np.sign(signed[mem]) != np.sign(m)).mean()),
                              "split": len(pieces) > 1,
                              "votes_right": vote_right, "votes_left": len(mem) - vote_right})
    return insts


def _mark_crowded(insts: list[dict], pairs) -> None:
    """Flag (``crowded``) the instances of a pair that share a side with a larger one,
    unless the next is under ``CROWD_SHARE`` of the largest (a fragment beside a hand)."""
    for left, right in pairs:
        mine = [i for i in insts if i["pair"] == (left, right)]
        for side in (1, -1):
            same = sorted((i for i in mine if np.sign(i["margin"]) == side), key=lambda i: -len(i["members"]))
            if len(same) > 1:
                sure = len(same[1]["members"]) < CROWD_SHARE * len(same[0]["members"])
                for i in same[int(sure):]:
                    i["crowded"] = True


def assign_sides(xyz: np.ndarray, label: np.ndarray, frame: Frame, schema: LabelSchema,
                 radius: float, min_points: int, cfg: SidesConfig | dict | None = None):
    """Anatomical side of every mirror-pair instance of points xyz (N, 3) with 2D-voted
    label ids (N,), from the sagittal plane of `frame`; `radius` links the points of an
    instance (scene units). Returns (label (N,) with the sides decided in 3D,
    per-point arrays {"side_margin": float (NaN off pairs), "side_low_confidence": bool,
    "side_2d_agrees": bool}, report dict)."""
    cfg = SidesConfig.from_dict(cfg)
    label = label.copy()
    n = len(label)
    margin = np.full(n, np.nan, np.float32)
    low = np.zeros(n, bool)
    agrees = np.ones(n, bool)
    report = {"front_source": frame.front_source, "instances": [], "disagreements": 0, "low_confidence": 0}
    pairs = mirror_pairs(schema)
    normal = frame.right if frame.right is not None else frame.lateral
    if normal is None or not pairs:
        report["fallback"] = "no lateral axis: sides kept from the 2D votes" if pairs else "no mirror pairs"
        return label, {"side_margin": margin, "side_low_confidence": low, "side_2d_agrees": agrees}, report
    width = max(frame.body_width, 1e-9)
    signed = ((xyz - frame.origin) @ normal) / width
    insts = _instances(xyz, label, signed, pairs, radius, min_points, cfg.max_straddle)
    if frame.right is None:  # front unknown: the sign that keeps most 2D-voted sides
        keep = sum((i["votes_right"] - i["votes_left"]) * np.sign(i["margin"]) for i in insts)
        report["fallback"] = ("front unknown (no face points): lateral axis from the body's symmetry, "
                              f"its sign from the 2D votes ({'kept' if keep >= 0 else 'flipped'})")
        if keep < 0:
            for i in insts:
                i["margin"] = -i["margin"]
        logger.warning("sides: %s", report["fallback"])
    _mark_crowded(insts, pairs)
    for i in insts:
        left, right = i["pair"]
        side = right if i["margin"] > 0 else left
        side_2d = right if i["votes_right"] > i["votes_left"] else left
        flags = [f for f, bad in (("near the plane", abs(i["margin"]) < cfg.low_margin),
                                  ("two on one side", i.get("crowded", False))) if bad]
        label[i["members"]] = side
        margin[i["members"]] = i["margin"]
        low[i["members"]] = bool(flags)
        agrees[i["members"]] = side == side_2d
        report["instances"].append({
            "label_3d": schema.by_id[side].name, "label_2d": schema.by_id[side_2d].name,
            "points": int(len(i["members"])), "margin": round(i["margin"], 4),
            "straddle": round(i["straddle"], 3), "split": i["split"],
            "votes_2d": {schema.by_id[left].name: i["votes_left"], schema.by_id[right].name: i["votes_right"]},
            "low_confidence": ", ".join(flags) or None,
            "centroid": [float(x) for x in xyz[i["members"]].mean(0)]})
        report["disagreements"] += int(side != side_2d)
        report["low_confidence"] += int(bool(flags))
    if report["disagreements"]:
        logger.warning("sides: the 3D side differs from the 2D votes for %d of %d instances",
                       report["disagreements"], len(insts))
    return label, {"side_margin": margin, "side_low_confidence": low, "side_2d_agrees": agrees}, report
