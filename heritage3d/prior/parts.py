"""A found figure -> per-pixel class probabilities over the label schema.

Statue: BlazePose's person mask. Inside it every pixel takes the part of its nearest
skeleton bone (head, torso, arms and feet are body; hand and leg bones, hips to ankles,
their part, with the figure's anatomical side), hands only within a hand's reach of the wrist, or the hand
model's outline where it confirms the hand; the face only where BlazeFace sees one, as
the ellipse of its box (or, with no BlazeFace face, where the pose's nose is well in front of
its shoulders, a disc over the face points). A part's probability is its confidence, the
rest is body. In a side view (the shoulders close together) each pixel of the legs and
hands is half left, half right: the two cover each other, and which is which is unknown.
"""
from __future__ import annotations

import cv2
import numpy as np

from ..core.labels import BACKGROUND, BODY, LabelSchema
from .blaze import Detection, Hand
from .figure import Figure

# bones: (landmark a, landmark b, what they carry)
BONES = [(0, 7, "head"), (0, 8, "head"), (7, 8, "head"), (11, 12, "body"), (11, 23, "body"), (12, 24, "body"),
         (23, 24, "body"), (11, 13, "body"), (13, 15, "body"), (12, 14, "body"), (14, 16, "body"),
         (15, 17, "left_hand"), (15, 19, "left_hand"), (15, 21, "left_hand"), (17, 19, "left_hand"),
         (16, 18, "right_hand"), (16, 20, "right_hand"), (16, 22, "right_hand"), (18, 20, "right_hand"),
         (23, 25, "left_leg"), (25, 27, "left_leg"), (24, 26, "right_leg"), (26, 28, "right_leg"),
         # feet are body: a leg ends at the ankle, and what a statue stands on is nearer the feet
         (27, 29, "body"), (29, 31, "body"), (27, 31, "body"), (28, 30, "body"), (30, 32, "body"), (28, 32, "body")]

CONFIDENCE = {"face": 0.9, "face_pose": 0.6, "hand_model": 0.85, "hand_pose": 0.6, "leg": 0.8}


def segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance (M,) of points p (M, 2) from the segment a-b (2,)."""
    d = b - a
    t = np.clip(((p - a) @ d) / max(float(d @ d), 1e-12), 0, 1)
    return np.linalg.norm(p - (a + t[:, None] * d), axis=1)


def nearest_bone(points: np.ndarray, lm: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Index (M,) into the returned bone names of each point's nearest bone."""
    shoulders = lm[[11, 12]].mean(0)
    segs = [(lm[a], lm[b], name) for a, b, name in BONES] + [(lm[0], shoulders, "head")]
    dist = np.stack([segment_distance(points, a, b) for a, b, _ in segs], 1)
    return dist.argmin(1), [name for *_, name in segs]


def _ellipse(shape, center, axes, angle_deg) -> np.ndarray:
    out = np.zeros(shape, np.uint8)
    cv2.ellipse(out, (int(round(center[0])), int(round(center[1]))), (max(1, int(axes[0])), max(1, int(axes[1]))),
                angle_deg, 0, 360, 1, -1)
    return out.astype(bool)


def face_region(face: Detection, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: the ellipse of a BlazeFace box (1.1 x its width across, 1.3 x down,
    turned with the crop it was found in)."""
    angle = np.degrees(face.roi.rotation)
    return _ellipse(shape, face.center, (0.55 * face.size, 0.65 * face.size), angle)


def pose_face_region(lm: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: a disc over the eyes, nose and mouth points (landmarks (39, 2)), as
    wide as the ears apart or 1.8 x the eyes-to-mouth distance (profiles)."""
    eyes, mouth = lm[[2, 5]].mean(0), lm[[9, 10]].mean(0)
    r = 0.5 * max(np.linalg.norm(lm[7] - lm[8]), 1.8 * np.linalg.norm(eyes - mouth), 2.0)
    c = lm[[0, 2, 5, 9, 10]].mean(0)
    return _ellipse(shape, c, (r, r), 0.0)


def hand_region(hand: Hand, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: the hand model's 21 points' convex hull, grown by a tenth of its size."""
    hull = cv2.convexHull(hand.landmarks.astype(np.float32)).reshape(-1, 2)
    size = np.ptp(hand.landmarks, 0).max()
    out = np.zeros(shape, np.uint8)
    cv2.fillPoly(out, [np.round(hull).astype(np.int32)], 1)
    k = max(1, int(0.1 * size))
    return cv2.dilate(out, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))).astype(bool)


def part_probs(fig: Figure, shape: tuple[int, int], schema: LabelSchema) -> np.ndarray:
    """(K, H, W) float32 over ``[background, body, *schema.part_ids]`` for one figure."""
    h, w = shape
    names = [p.name for p in schema.parts]
    statue = np.clip(fig.pose.mask, 0, 1).astype(np.float32)
    out = np.zeros((2 + len(names), h, w), np.float32)
    rows, cols = np.nonzero(statue > 0.05)
    pts = np.stack([cols + 0.5, rows + 0.5], 1)
    bone, bone_names = nearest_bone(pts, fig.pose.landmarks)
    label = np.array(bone_names)[bone]
    conf = np.zeros(len(pts), np.float32)
    part = np.full(len(pts), "", object)
    lm, vis = fig.pose.landmarks, fig.pose.visibility
    for side, wrist, tips in (("left", 15, (17, 19, 21)), ("right", 16, (18, 20, 22))):
        name = f"{side}_hand"
        if side in fig.hands:
            inside = hand_region(fig.hands[side], shape)[rows, cols]
            part[inside], conf[inside] = name, CONFIDENCE["hand_model"]
        else:
            reach = 1.6 * max(np.linalg.norm(lm[list(tips)] - lm[wrist], axis=1).max(), 2.0)
            near = (label == name) & (np.linalg.norm(pts - lm[wrist], axis=1) < reach)
            part[near & (part == "")] = name
            conf[near & (conf == 0)] = CONFIDENCE["hand_pose"]
    for side, ids in (("left", (23, 25, 27)), ("right", (24, 26, 28))):
        leg = (label == f"{side}_leg") & (part == "")
        seen = float(np.clip(vis[list(ids)].mean() / 0.5, 0.25, 1.0))  # half-visible legs count fully
        part[leg], conf[leg] = f"{side}_leg", CONFIDENCE["leg"] * seen
    if fig.face is not None:
        face = face_region(fig.face, shape)[rows, cols] & (label == "head")
        part[face], conf[face] = "face", CONFIDENCE["face"] * min(1.0, fig.face.score / 0.75)
    elif fig.facing:
        face = pose_face_region(lm, shape)[rows, cols] & (label == "head")
        part[face], conf[face] = "face", CONFIDENCE["face_pose"]
    s = statue[rows, cols]
    out[1, rows, cols] = s
    for k, name in enumerate(names):
        sel = part == name
        if sel.any():
            out[2 + k, rows[sel], cols[sel]] = s[sel] * conf[sel]
            out[1, rows[sel], cols[sel]] = s[sel] * (1 - conf[sel])
    for a, b in _overlapping_pairs(lm, names):  # which is which is unknown here: half each
        both = out[2 + a] + out[2 + b]
        out[2 + a], out[2 + b] = both / 2, both / 2
    out[0] = 1 - out[1:].sum(0)
    return out


def _overlapping_pairs(lm: np.ndarray, names: list[str], side_view: float = 0.35) -> list[tuple[int, int]]:
    """Indices into ``names`` of the left/right leg and hand pairs, in a side view: the
    shoulders closer together than ``side_view`` x the torso's length (from the front or
    the back they are about 0.6 apart), where the two limbs cover each other."""
    torso = np.linalg.norm(lm[[11, 12]].mean(0) - lm[[23, 24]].mean(0))
    if np.linalg.norm(lm[11] - lm[12]) >= side_view * max(float(torso), 1.0):
        return []
    return [(names.index(a), names.index(b)) for a, b in (("left_leg", "right_leg"), ("left_hand", "right_hand"))
            if a in names and b in names]


def face_probs(face: Detection, shape: tuple[int, int], schema: LabelSchema) -> tuple[np.ndarray, np.ndarray]:
    """A face without a pose (busts, heads): probabilities (K, H, W) with the face inside
    its ellipse and background elsewhere, and the weight (H, W) of the prior's opinion:
    1 on the face, 0 elsewhere (it knows nothing of the statue there)."""
    names = [p.name for p in schema.parts]
    out = np.zeros((2 + len(names), *shape), np.float32)
    region = face_region(face, shape)
    c = CONFIDENCE["face"] * min(1.0, face.score / 0.75)
    out[0] = ~region
    if "face" in names:
        out[2 + names.index("face")][region] = c
    out[1][region] = 1 - c
    return out, region.astype(np.float32)


def label_ids(schema: LabelSchema) -> np.ndarray:
    return np.array([BACKGROUND, BODY, *schema.part_ids], np.int32)
