import json

import cv2
import numpy as np

from heritage3d.core.colmap_io import read_views
from heritage3d.core.geometry import depth_to_points, project
from heritage3d.synth import gt_depth_path, gt_labels_path


def test_video_layout_and_truth(small_video):
    truth = json.loads((small_video / "gt" / "frames.json").read_text())
    frames = truth["frames"]
    assert len(frames) == 40
    views = read_views(small_video / "gt" / "sparse")
    assert sorted(views) == [f["name"] for f in frames]
    for f in frames:
        assert (small_video / "images" / f["name"]).exists()
        assert gt_depth_path(small_video / "gt", f["name"]).exists()
        assert gt_labels_path(small_video / "gt", f["name"]).exists()
    assert sum(f["blurred"] for f in frames) == 8  # 20 % of 40
    assert any(f["out_of_frame"] for f in frames)
    assert any(f["redundant"] for f in frames)
    assert any(f["visitor_pixels"] > 0 for f in frames)
    cap = cv2.VideoCapture(str(small_video / "video.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 40
    scene = json.loads((small_video / "gt" / "scene.json").read_text())
    assert scene["scenes"][0]["video"]["blurred"] == 8


def test_gt_depth_is_consistent_between_frames(small_video):
    """A statue pixel of frame 0 back-projected with GT depth lands, in frame 1, on a
    pixel whose GT depth agrees (the sharp frame's geometry, blur or not)."""
    views = read_views(small_video / "gt" / "sparse")
    a, b = views["frame_0000.jpg"], views["frame_0001.jpg"]
    da = np.load(gt_depth_path(small_video / "gt", a.name))
    db = np.load(gt_depth_path(small_video / "gt", b.name))
    la = cv2.imread(str(gt_labels_path(small_video / "gt", a.name)), cv2.IMREAD_GRAYSCALE)
    pts = depth_to_points(da, a.K, a.R, a.t)[la != 255]
    uv, z = project(pts, b.K, b.R, b.t)
    ij = np.floor(uv).astype(int)
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < b.width) & (ij[:, 1] >= 0) & (ij[:, 1] < b.height)
    rel = np.abs(db[ij[inside, 1], ij[inside, 0]] - z[inside]) / z[inside]
    assert np.median(rel) < 0.01
