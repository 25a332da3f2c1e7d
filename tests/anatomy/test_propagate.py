"""Labels propagated back to the photos: views of a known model against the GT label maps."""
from __future__ import annotations

import cv2
import numpy as np

from heritage3d.anatomy.propagate import render_parts, to_photo
from heritage3d.core.coco import decode_mask
from heritage3d.core.colmap_io import View, read_views
from heritage3d.core.geometry import intrinsics, look_at
from heritage3d.core.io import read_json
from heritage3d.core.labels import BACKGROUND, BODY, load_schema
from heritage3d.synth import gt_labels_path


def test_views_of_the_fused_model_match_the_gt_label_maps(fused_ws, small_scene):
    """GT masks -> model -> every view: per-label IoU against the GT label maps summed
    over the 12 views (320x240, so one-voxel part boundaries cost a few points)."""
    S = load_schema()
    names = sorted(read_views(fused_ws / "dense" / "sparse"))
    inter, union = {}, {}
    for name in names:
        pred = cv2.imread(str(fused_ws / "model" / "views" / f"{name[:-4]}.png"), cv2.IMREAD_UNCHANGED)
        gt = cv2.imread(str(gt_labels_path(small_scene / "gt", name)), cv2.IMREAD_UNCHANGED)
        assert pred.shape == gt.shape
        assert (fused_ws / "model" / "views" / f"{name[:-4]}_preview.jpg").exists()
        for i in [BODY, BACKGROUND, *S.part_ids]:
            inter[i] = inter.get(i, 0) + int(((pred == i) & (gt == i)).sum())
            union[i] = union.get(i, 0) + int(((pred == i) | (gt == i)).sum())
    iou = {i: inter[i] / union[i] for i in union if union[i]}
    parts = [iou[p.id] for p in S.parts if p.id in iou and p.in_statue]
    assert len(parts) == 5
    assert np.mean(parts) >= 0.90, iou
    assert iou[BODY] >= 0.93 and iou[BACKGROUND] >= 0.99, iou


def test_coco_of_the_views_decodes_to_the_label_maps(fused_ws):
    S = load_schema()
    coco = read_json(fused_ws / "model" / "annotations.json")
    assert len(coco["images"]) == 12
    im = coco["images"][0]
    lab = cv2.imread(str(fused_ws / "model" / "views" / f"{im['file_name'][:-4]}.png"), cv2.IMREAD_UNCHANGED)
    rebuilt = np.full(lab.shape, BACKGROUND, np.uint8)
    anns = [a for a in coco["annotations"] if a["image_id"] == im["id"]]
    statue = [a for a in anns if a["category_id"] == S.statue.id]
    assert len(statue) == 1
    rebuilt[decode_mask(statue[0]["segmentation"], *lab.shape)] = BODY
    for a in anns:
        if a["category_id"] != S.statue.id:
            rebuilt[decode_mask(a["segmentation"], *lab.shape)] = a["category_id"]
            assert {"part", "low_confidence"} <= set(a["attributes"]) and 0 < a["score"] <= 1
    np.testing.assert_array_equal(rebuilt, lab)


def test_render_parts_occlusion_and_holes():
    """Two labelled squares at depths 2 and 3 seen head-on: the near one hides the far one
    where the depth map says so; where the depth map has a hole the z-buffer fills it."""
    K = intrinsics(100, 100, 32, 24)
    R, t = look_at([0, 0, 0], [0, 0, 1.0], up=(0, -1.0, 0))
    v = View("v", K, R, t, 64, 48)
    g = np.mgrid[-0.3:0.3:0.005, -0.3:0.3:0.005].reshape(2, -1).T
    near = np.c_[g * 2 / 3, np.full(len(g), 2.0)]  # covers the centre at depth 2
    far = np.c_[g * 3 / 1.5, np.full(len(g), 3.0)]  # wider, behind
    xyz = np.concatenate([near, far])
    part = np.r_[np.full(len(near), 1), np.full(len(far), 2)].astype(np.int32)
    from scipy.spatial import cKDTree

    depth = np.zeros((48, 64), np.float32)
    cam = xyz @ R.T + t
    u = np.floor(100 * cam[:, 0] / cam[:, 2] + 32).astype(int)
    w = np.floor(100 * cam[:, 1] / cam[:, 2] + 24).astype(int)
    order = np.argsort(-cam[:, 2])  # nearest written last
    ok = (u >= 0) & (u < 64) & (w >= 0) & (w < 48)
    for k in order[ok[order]]:
        depth[w[k], u[k]] = cam[k, 2]
    depth[24, 32] = 0  # a hole in the near square
    out = render_parts(v, depth, xyz, part, cKDTree(xyz), 0.01, {"tol_voxels": 2.5, "tol_depth": 0.01, "splat": 1.0})
    assert out[24, 32] == 1  # filled from the z-buffer: the near square
    assert out[24, 30] == 1 and out[6, 14] == 2 and out[0, 0] == -1  # near, far, nothing


def test_to_photo_applies_the_distortion():
    """A label map of the undistorted view sampled into a radially distorted photo: each
    photo pixel takes the view pixel its ray lands on."""
    import pycolmap

    K = intrinsics(200, 200, 80, 60)
    v = View("v", K, np.eye(3), np.zeros(3), 160, 120)
    a = np.tile(np.arange(160, dtype=np.int32), (120, 1))  # each pixel holds its column
    cam = pycolmap.Camera(model="SIMPLE_RADIAL", width=160, height=120, params=[200, 80, 60, 0.2])
    out = to_photo(a, v, cam, -1)
    assert out.shape == (120, 160)
    assert out[60, 80] == a[60, 80]  # the centre is undistorted
    # a pixel near the left edge: barrel distortion moves its ray outwards
    xy = np.asarray(cam.cam_from_img(np.array([[5.5, 60.5]])))[0]
    assert out[60, 5] == a[60, int(np.floor(200 * xy[0] + 80))] and out[60, 5] != a[60, 5]
