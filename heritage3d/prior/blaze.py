"""MediaPipe's BlazePose, BlazeFace and hand-landmark networks, run with LiteRT, with
their pre- and post-processing written here (anchors, rotated crops, decoding).

Every network looks at a square, rotated crop of the photo: a :class:`Roi` (centre,
side, rotation). Image points are continuous pixel coordinates (pixel centres at +0.5).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from .models import model_path


@dataclass(frozen=True)
class Roi:
    """A square crop of the photo: centre (px), side (px) and rotation (radians; 0 keeps
    the photo's up as the crop's up, pi/2 looks at a photo whose up points right)."""

    cx: float
    cy: float
    size: float
    rotation: float = 0.0

    def to_image(self, q: np.ndarray, n: int) -> np.ndarray:
        """Crop points (M, 2) in px of an n x n crop -> photo points (M, 2)."""
        c, s = np.cos(self.rotation), np.sin(self.rotation)
        d = (np.asarray(q, np.float64) / n - 0.5) * self.size
        return np.stack([self.cx + c * d[:, 0] - s * d[:, 1], self.cy + s * d[:, 0] + c * d[:, 1]], 1)

    def to_crop(self, p: np.ndarray, n: int) -> np.ndarray:
        """Photo points (M, 2) -> crop points (M, 2) of an n x n crop."""
        c, s = np.cos(self.rotation), np.sin(self.rotation)
        d = np.asarray(p, np.float64) - [self.cx, self.cy]
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], 1) / self.size * n + n / 2

    def affine(self, n: int) -> np.ndarray:
        """(2, 3) OpenCV map from crop to photo pixels (integer-centre convention)."""
        o = self.to_image(np.array([[0.5, 0.5], [1.5, 0.5], [0.5, 1.5]]), n) - 0.5
        return np.stack([o[1] - o[0], o[2] - o[0], o[0]], 1)

    def crop(self, rgb: np.ndarray, n: int) -> np.ndarray:
        """(H, W, 3) uint8 photo -> (n, n, 3) float32 crop in [0, 1], zero outside the photo."""
        out = cv2.warpAffine(rgb, self.affine(n), (n, n), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return out.astype(np.float32) / 255.0

    def paste(self, a: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """(n, n) float crop values -> (H, W) photo values (0 outside the crop)."""
        return cv2.warpAffine(a.astype(np.float32), self.affine(a.shape[0]), (shape[1], shape[0]),
                              flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def aligned_roi(start: np.ndarray, end: np.ndarray, size: float, center: np.ndarray | None = None) -> Roi:
    """The crop whose up points from ``start`` to ``end`` (photo points (2,)), of side ``size``,
    centred on ``center`` (default ``start``)."""
    rot = np.pi / 2 - np.arctan2(-(end[1] - start[1]), end[0] - start[0])
    rot = (rot + np.pi) % (2 * np.pi) - np.pi
    c = start if center is None else center
    return Roi(float(c[0]), float(c[1]), float(size), float(rot))


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-np.clip(x, -80, 80)))


@lru_cache(maxsize=None)
def _interpreter(name: str, threads: int):
    from ai_edge_litert.interpreter import Interpreter

    it = Interpreter(model_path=str(model_path(name)), num_threads=threads)
    it.allocate_tensors()
    return it


class Net:
    """One .tflite network: ``run`` takes an (n, n, 3) float crop and gives its outputs by name order."""

    def __init__(self, name: str, threads: int = 2):
        self.it = _interpreter(name, threads)
        self.inp = self.it.get_input_details()[0]
        self.n = int(self.inp["shape"][1])
        self.outs = sorted(self.it.get_output_details(), key=lambda d: d["name"])

    def run(self, x: np.ndarray) -> list[np.ndarray]:
        self.it.set_tensor(self.inp["index"], x[None].astype(np.float32))
        self.it.invoke()
        return [self.it.get_tensor(d["index"])[0] for d in self.outs]


# ---------------------------------------------------------------------------
# SSD detectors (pose and face)
# ---------------------------------------------------------------------------
def ssd_anchors(size: int, strides: list[int], per_cell: list[int]) -> np.ndarray:
    """(A, 2) anchor centres in [0, 1] of MediaPipe's fixed-size SSD anchors, layers of
    the same stride grouped (their anchors interleaved per cell)."""
    out = []
    for stride, k in zip(strides, per_cell):
        f = int(np.ceil(size / stride))
        yy, xx = np.mgrid[0:f, 0:f]
        c = np.stack([(xx + 0.5) / f, (yy + 0.5) / f], -1).reshape(-1, 1, 2)
        out.append(np.repeat(c, k, 1).reshape(-1, 2))
    return np.concatenate(out)


@dataclass
class Detection:
    """A detection in photo coordinates: box (x0, y0, x1, y1) as seen in its crop's frame
    (corners mapped back), keypoints (K, 2), score, and the crop it was found in."""

    score: float
    center: np.ndarray
    size: float
    keypoints: np.ndarray
    roi: Roi


class Detector:
    """An SSD detector of MediaPipe: decoded, weighted-NMS'ed detections of a crop."""

    def __init__(self, name: str, strides, per_cell, n_keypoints: int, threshold: float, threads: int = 2):
        self.net = Net(name, threads)
        self.anchors = ssd_anchors(self.net.n, strides, per_cell)
        self.k, self.threshold = n_keypoints, threshold

    def __call__(self, rgb: np.ndarray, roi: Roi) -> list[Detection]:
        n = self.net.n
        reg, cls = self.net.run(roi.crop(rgb, n) * 2 - 1)  # these detectors take [-1, 1]
        score = sigmoid(np.clip(cls[:, 0], -100, 100))
        keep = np.flatnonzero(score >= self.threshold)
        if len(keep) == 0:
            return []
        r, a = reg[keep] / n, self.anchors[keep]
        centers = r[:, :2] + a
        sizes = np.maximum(r[:, 2], r[:, 3])
        kps = r[:, 4:4 + 2 * self.k].reshape(-1, self.k, 2) + a[:, None]
        boxes = np.concatenate([centers - r[:, 2:4] / 2, centers + r[:, 2:4] / 2], 1)
        out = []
        for group in _weighted_nms(boxes, score[keep]):
            w = score[keep][group] / score[keep][group].sum()
            c = (centers[group] * w[:, None]).sum(0)
            kp = (kps[group] * w[:, None, None]).sum(0)
            out.append(Detection(float(score[keep][group].max()), roi.to_image(c[None] * n, n)[0],
                                 float((sizes[group] * w).sum()) * roi.size, roi.to_image(kp * n, n), roi))
        return out


def _iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    lt, rb = np.maximum(box[:2], boxes[:, :2]), np.minimum(box[2:], boxes[:, 2:])
    inter = np.prod(np.clip(rb - lt, 0, None), 1)
    area = lambda b: np.prod(np.clip(b[..., 2:] - b[..., :2], 0, None), -1)
    return inter / np.maximum(area(box) + area(boxes) - inter, 1e-12)


def _weighted_nms(boxes: np.ndarray, scores: np.ndarray, iou: float = 0.3) -> list[np.ndarray]:
    """Groups of overlapping detections (index arrays), best first: MediaPipe's weighted NMS."""
    order = np.argsort(-scores)
    groups = []
    while len(order):
        o = _iou(boxes[order[0]], boxes[order]) > iou
        groups.append(order[o])
        order = order[~o]
    return groups


@lru_cache(maxsize=None)
def pose_detector(threads: int = 2) -> Detector:
    """BlazePose's person detector (224 px; keypoints: hip centre, full-body circle
    point, shoulder centre, upper-body circle point)."""
    return Detector("pose_detection.tflite", [8, 16, 32], [2, 2, 6], 4, 0.5, threads)


@lru_cache(maxsize=None)
def face_detector(threads: int = 2) -> Detector:
    """BlazeFace full range (192 px; keypoints: right eye, left eye, nose tip, mouth,
    right ear, left ear)."""
    return Detector("face_detection_full_range_sparse.tflite", [4], [1], 6, 0.5, threads)


# ---------------------------------------------------------------------------
# landmark networks
# ---------------------------------------------------------------------------
@dataclass
class Pose:
    """BlazePose GHUM landmarks of one figure in photo coordinates.

    landmarks (39, 2) px (MediaPipe's 33 body points, then its alignment points),
    depth (39,) px towards the camera's far side, relative to the hips' centre,
    visibility (39,) and presence (39,) in [0, 1], score: the figure's presence in
    [0, 1], mask (H, W) float32 person probability, roi the crop it came from."""

    landmarks: np.ndarray
    depth: np.ndarray
    visibility: np.ndarray
    presence: np.ndarray
    score: float
    mask: np.ndarray | None
    roi: Roi

    def next_roi(self) -> Roi:
        """The crop MediaPipe's tracking takes from these landmarks (hip centre and
        full-body circle point, scaled 1.25)."""
        hip, top = self.landmarks[33], self.landmarks[34]
        return aligned_roi(hip, top, 2 * np.linalg.norm(top - hip) * 1.25)


@lru_cache(maxsize=None)
def _pose_net(threads: int = 2) -> Net:
    return Net("pose_landmark_full.tflite", threads)


def pose_landmarks(rgb: np.ndarray, roi: Roi, threads: int = 2) -> Pose:
    """Run BlazePose's landmark network on the crop ``roi`` of an (H, W, 3) uint8 photo."""
    net = _pose_net(threads)
    n = net.n
    lm, flag, seg, _heat, _world = net.run(roi.crop(rgb, n))  # outputs by name: Identity, _1, ...
    lm = lm.reshape(39, 5)
    mask = roi.paste(sigmoid(seg[..., 0]), rgb.shape[:2])
    return Pose(roi.to_image(lm[:, :2], n), lm[:, 2] / n * roi.size, sigmoid(lm[:, 3]), sigmoid(lm[:, 4]),
                float(_prob(flag[0])), mask, roi)


def _prob(x) -> float:
    """A flag output as probability: some graphs end in a sigmoid, some give logits."""
    x = float(np.ravel(x)[0])
    return x if 0.0 <= x <= 1.0 else float(sigmoid(x))


@dataclass
class Hand:
    """21 hand landmarks (21, 2) px in photo coordinates, presence in [0, 1]."""

    landmarks: np.ndarray
    score: float


@lru_cache(maxsize=None)
def _hand_net(threads: int = 2) -> Net:
    return Net("hand_landmark_full.tflite", threads)


def hand_landmarks(rgb: np.ndarray, roi: Roi, threads: int = 2) -> Hand:
    net = _hand_net(threads)
    lm, flag, _handed, _world = net.run(roi.crop(rgb, net.n))
    return Hand(roi.to_image(lm.reshape(21, 3)[:, :2], net.n), _prob(flag))
