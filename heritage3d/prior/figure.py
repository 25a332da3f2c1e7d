"""Finding the figure in a photo: BlazePose's detector over rotations and windows (photos
may be sideways, the figure small), its landmarks refined as MediaPipe tracks them, then
the face (BlazeFace, so that the back of a head gets none) and the hands (hand model).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .blaze import (Detection, Hand, Pose, Roi, aligned_roi, face_detector, hand_landmarks, pose_detector,
                    pose_landmarks)

ROTATIONS = (0.0, np.pi / 2, np.pi, -np.pi / 2)  # the photo's up: as stored, right, down, left

# MediaPipe pose landmark indices (the person's anatomical sides)
NOSE, L_EAR, R_EAR, MOUTH_L, MOUTH_R = 0, 7, 8, 9, 10
L_SHOULDER, R_SHOULDER, L_WRIST, R_WRIST = 11, 12, 15, 16
L_PINKY, R_PINKY, L_INDEX, R_INDEX = 17, 18, 19, 20
L_HIP, R_HIP = 23, 24


@dataclass
class Figure:
    """What the prior found of one figure: its pose, a face (the BlazeFace detection, or
    None where no face is seen) and the hands found by the hand model, by side."""

    pose: Pose
    face: Detection | None = None
    hands: dict[str, Hand] = field(default_factory=dict)
    rotation: float = 0.0
    facing: bool = False  # no BlazeFace face, but the pose's nose is well in front: a face from its points


def windows(h: int, w: int, rotation: float, levels: int) -> list[list[Roi]]:
    """Square crops of an (h, w) photo, coarse to fine: the whole photo (letterboxed),
    then ``levels`` levels of squares of side min(h, w) / 2**k overlapping by half."""
    out = [[Roi(w / 2, h / 2, max(h, w), rotation)]]
    for k in range(levels):
        s = min(h, w) / 2 ** k
        ys = np.linspace(s / 2, h - s / 2, max(1, int(np.ceil((h - s) / (s / 2))) + 1))
        xs = np.linspace(s / 2, w - s / 2, max(1, int(np.ceil((w - s) / (s / 2))) + 1))
        out.append([Roi(float(x), float(y), s, rotation) for y in ys for x in xs])
    return out


def detect(rgb: np.ndarray, rois: list[Roi], threads: int) -> list[Detection]:
    """Person detections of every crop in ``rois``, in photo coordinates."""
    det = pose_detector(threads)
    return [d for roi in rois for d in det(rgb, roi)]


def _upright(d: Detection) -> bool:
    """Whether the detection's body axis is within 60 degrees of its crop's up."""
    return abs((_roi_of(d).rotation - d.roi.rotation + np.pi) % (2 * np.pi) - np.pi) < np.pi / 3


def _roi_of(d: Detection) -> Roi:
    """MediaPipe's landmark crop of a person detection: centred on the hip keypoint, up
    towards the full-body circle point, side 2.5 x its radius."""
    hip, top = d.keypoints[0], d.keypoints[1]
    return aligned_roi(hip, top, 2 * np.linalg.norm(top - hip) * 1.25)


def refine(rgb: np.ndarray, roi: Roi, threads: int, steps: int = 2) -> Pose:
    """Landmarks from ``roi``, then re-cropped from their own alignment points ``steps`` times."""
    pose = pose_landmarks(rgb, roi, threads)
    for _ in range(steps):
        nxt = pose_landmarks(rgb, pose.next_roi(), threads)
        if nxt.score < pose.score - 0.1:  # a re-crop that loses the figure is not taken
            break
        pose = nxt
    return pose


def find_pose(rgb: np.ndarray, hints: list[Roi] | None = None, levels: int = 2, min_score: float = 0.5,
              threads: int = 2) -> Pose | None:
    """The most prominent figure of an (H, W, 3) uint8 photo, or None.

    Search: with ``hints`` (crops where the statue should be, projected from SfM) only
    inside them (:func:`_hinted_pose`); else the photo as stored, window level by level
    (coarse to fine), then turned by 90, 180 and 270 degrees; the first step that detects
    a person stops it. Of its detections the largest figure standing up in its crop is
    taken (a statue dominates its photo; passers-by are smaller). None unless BlazePose's
    presence score is at least ``min_score``."""
    if hints:
        return _hinted_pose(rgb, hints, min_score, threads)
    h, w = rgb.shape[:2]
    for rois in [level for r in ROTATIONS for level in windows(h, w, r, levels)]:
        found = detect(rgb, rois, threads)
        if found:  # prefer figures standing up in their crop (a sideways hit is often a misreading)
            best = max(found, key=lambda d: (_upright(d), np.linalg.norm(d.keypoints[1] - d.keypoints[0]), d.score))
            pose = refine(rgb, _roi_of(best), threads)
            if pose.score >= min_score:
                return pose
    return None


def _hinted_pose(rgb: np.ndarray, hints: list[Roi], min_score: float, threads: int) -> Pose | None:
    """The figure inside the crops where it should be: from the detector's best find there,
    or from the landmark network on the crop itself; the first that agrees with its crop
    (else the most confident)."""
    from .hints import agrees

    tried = []
    for roi in hints:
        found = [d for d in detect(rgb, [roi], threads) if _upright(d)]
        if found:
            tried.append((refine(rgb, _roi_of(max(found, key=lambda d: d.score)), threads), roi))
        tried.append((refine(rgb, roi, threads), roi))
    good = [p for p, roi in tried if p.score >= min_score]
    for pose, roi in tried:
        if pose.score >= min_score and agrees(pose, roi):
            return pose
    return max(good, key=lambda p: p.score) if good else None


def head_roi(pose: Pose) -> Roi:
    """A crop around the head, its up from the hips' centre to the shoulders' centre."""
    lm = pose.landmarks
    shoulders, hips = lm[[L_SHOULDER, R_SHOULDER]].mean(0), lm[[L_HIP, R_HIP]].mean(0)
    head = lm[[NOSE, L_EAR, R_EAR, MOUTH_L, MOUTH_R]].mean(0)
    size = max(2.2 * np.linalg.norm(shoulders - head), 0.5 * np.linalg.norm(shoulders - hips), 8.0)
    return aligned_roi(hips, shoulders, size, center=head)


def faces_camera(pose: Pose, margin: float = 0.25) -> bool:
    """Whether the pose's face is turned towards the camera: the nose nearer than the
    shoulders by ``margin`` x the shoulder width (the back of a head has it farther)."""
    lm, z = pose.landmarks, pose.depth
    width = max(float(np.linalg.norm(lm[L_SHOULDER] - lm[R_SHOULDER])), 1.0)
    return bool(z[NOSE] < z[[L_SHOULDER, R_SHOULDER]].mean() - margin * width)


def find_face(rgb: np.ndarray, pose: Pose | None, threads: int = 2) -> Detection | None:
    """The BlazeFace detection of the figure's face, or None where none is seen (the back
    of a head, a face turned away). With a pose the search is its head crop, the face
    taken only near the pose's head; without one, the whole photo at each of
    :data:`ROTATIONS` (busts and heads)."""
    det = face_detector(threads)
    if pose is not None:  # BlazeFace full range wants the face at most half its crop: two looser crops
        hr = head_roi(pose)
        near = [d for k in (1.6, 2.2) for d in det(rgb, Roi(hr.cx, hr.cy, k * hr.size, hr.rotation))
                if np.linalg.norm(d.center - [hr.cx, hr.cy]) < 0.5 * hr.size]
        return max(near, key=lambda d: d.score) if near else None
    h, w = rgb.shape[:2]
    for r in (Roi(w / 2, h / 2, max(h, w), a) for a in ROTATIONS):
        found = det(rgb, r)
        if found:
            return max(found, key=lambda d: d.size * d.score)
    return None


def hand_roi(pose: Pose, side: str) -> Roi:
    """The hand model's crop from the pose's wrist, index and pinky points: centred a
    knuckle length past the wrist, fingers up, 3.2 knuckle lengths wide."""
    wrist, pinky, index = ((L_WRIST, L_PINKY, L_INDEX) if side == "left" else (R_WRIST, R_PINKY, R_INDEX))
    lm = pose.landmarks
    mid = (lm[pinky] + lm[index]) / 2
    d = mid - lm[wrist]
    length = max(np.linalg.norm(d), 4.0)
    return aligned_roi(lm[wrist], mid, 3.2 * length, center=lm[wrist] + d)


def find_hands(rgb: np.ndarray, pose: Pose, threads: int = 2, min_score: float = 0.5) -> dict[str, Hand]:
    """The hands the hand model confirms, by the figure's side ("left", "right")."""
    out = {}
    for side in ("left", "right"):
        hand = hand_landmarks(rgb, hand_roi(pose, side), threads)
        if hand.score >= min_score:
            out[side] = hand
    return out


def has_legs(pose: Pose, min_visibility: float = 0.15, min_leg: float = 0.9) -> bool:
    """Whether the pose is a whole figure: its knees and ankles visible on average at
    ``min_visibility``, at least three of them on the person mask, and its legs (hips to
    ankles) at least ``min_leg`` x its torso long. On a bust or a head BlazePose still
    draws a body, unseen, off the statue or squeezed into it."""
    idx, lm = [25, 26, 27, 28], pose.landmarks
    torso = np.linalg.norm(lm[[L_SHOULDER, R_SHOULDER]].mean(0) - lm[[L_HIP, R_HIP]].mean(0))
    leg = np.mean([np.linalg.norm(lm[L_HIP] - lm[27]), np.linalg.norm(lm[R_HIP] - lm[28])])
    if float(pose.visibility[idx].mean()) < min_visibility or leg < min_leg * torso:
        return False
    h, w = pose.mask.shape
    x, y = np.clip(pose.landmarks[idx], 0, [w - 1, h - 1]).astype(int).T
    return int((pose.mask[y, x] > 0.5).sum()) >= 3


def find_figure(rgb: np.ndarray, hints: list[Roi] | None = None, levels: int = 2, threads: int = 2,
                min_score: float = 0.5, hands: bool = True) -> Figure | None:
    """:func:`find_pose` with its face and (``hands``) the hand model's hands, or None where
    there is no figure or only a bust or head (:func:`has_legs`: for those a face alone is
    the prior's answer)."""
    pose = find_pose(rgb, hints, levels, min_score, threads)
    if pose is None or not has_legs(pose):
        return None
    face = find_face(rgb, pose, threads)
    return Figure(pose, face, find_hands(rgb, pose, threads) if hands else {}, rotation=pose.roi.rotation,
                  facing=face is None and faces_camera(pose, 0.5))
