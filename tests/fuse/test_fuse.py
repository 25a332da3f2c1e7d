"""Fusion on the GT workspace of a small synthetic scene: accuracy, voting vs naive, bad inputs."""
from __future__ import annotations

import json
import logging
import shutil

import cv2
import numpy as np
import pytest

from heritage3d import evaluate, fuse
from heritage3d.core.colmap_io import read_array, read_views
from heritage3d.core.errors import InputError
from heritage3d.fuse.sources import AnnotationSource
from heritage3d.fuse.vote import decide, swapped_views
from heritage3d.core.io import read_json, write_json
from heritage3d.core.labels import load_schema
from heritage3d.synth import gt_depth_path, gt_labels_path
from heritage3d.core.views import undistort_map


def _copy_ws(gt_ws, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(gt_ws / "dense", ws / "dense")
    return ws


def test_workspace_from_gt_writes_colmap_depth(gt_ws, small_scene):
    views = read_views(gt_ws / "dense" / "sparse")
    assert sorted(views) == sorted(p.name for p in (small_scene / "images").iterdir())
    name = sorted(views)[0]
    d = read_array(gt_ws / "dense" / "stereo" / "depth_maps" / f"{name}.geometric.bin")
    gt = np.load(gt_depth_path(small_scene / "gt", name))
    assert d.shape == gt.shape
    assert (d[~np.isfinite(gt)] == 0).all()
    np.testing.assert_allclose(d[np.isfinite(gt)], gt[np.isfinite(gt)])
    assert (gt_ws / "dense" / "images" / name).exists()


def test_normals_from_depth_of_a_plane():
    from heritage3d.core.geometry import intrinsics, normals_from_depth

    K = intrinsics(100, 100, 32, 24)
    cols = np.mgrid[0:48, 0:64][1]
    # plane z = 2 + 0.5 x  (camera frame): depth along each ray
    x = (cols + 0.5 - 32) / 100
    depth = (2 / (1 - 0.5 * x)).astype(np.float32)
    n = normals_from_depth(depth, K)[5:-5, 5:-5].reshape(-1, 3)
    want = np.array([0.5, 0, -1]) / np.linalg.norm([0.5, 0, -1])
    np.testing.assert_allclose(n, np.broadcast_to(want, n.shape), atol=1e-3)


def test_vote_with_gt_masks_is_accurate(vote_ws, small_scene):
    rep = evaluate.main(None, vote_ws, small_scene)
    assert rep["cameras"]["rotation_deg_median"] < 1e-6
    assert rep["cloud"]["fscore"] > 0.98
    # 320x240 views: one-voxel boundaries cost more than at 800x600 (benchmark: 0.98)
    assert rep["labels_3d"]["miou_parts"] > 0.88
    assert rep["masks_2d"]["miou_parts"] == pytest.approx(1.0)
    names = load_schema().part_names
    parts = read_json(vote_ws / "model" / "manifest.json")
    assert parts["views_without_masks"] == []
    assert set(names) <= set(rep["labels_3d"]["iou"])


def _swap_left_right(coco: dict, every: int) -> dict:
    """Left/right part labels swapped in every `every`-th image."""
    mirror = load_schema().mirror_map()
    swapped = {im["id"] for i, im in enumerate(coco["images"]) if i % every == 0}
    anns = [{**a, "category_id": mirror[a["category_id"]] if a["image_id"] in swapped else a["category_id"]}
            for a in coco["annotations"]]
    return {**coco, "annotations": anns}


def test_vote_outvotes_swapped_views_naive_does_not(gt_ws, small_scene, tmp_path):
    """With the sides as the 2D masks vote (--sides 2d), voting repairs swapped views and
    naive does not; with sides decided in 3D (the default) both are right."""
    ws = _copy_ws(gt_ws, tmp_path)
    bad = write_json(tmp_path / "swapped.json", _swap_left_right(read_json(small_scene / "gt" / "annotations.json"), 4))
    miou = {}
    for method in ("naive", "vote"):
        fuse.main({"method": method, "meshes": False, "views": False, "sides": "2d"}, ws, annotations=bad,
                  overwrite=True)
        miou[method] = evaluate.main(None, ws, small_scene)["labels_3d"]["miou_parts"]
    assert miou["vote"] > 0.85
    assert miou["vote"] > miou["naive"] + 0.10, miou
    fuse.main({"method": "naive", "meshes": False, "views": False}, ws, annotations=bad, overwrite=True)
    assert evaluate.main(None, ws, small_scene)["labels_3d"]["miou_parts"] > 0.85
    fuse.main({"method": "vote", "meshes": False, "views": False, "sides": "2d"}, ws, annotations=bad,
              overwrite=True)
    # the mirror check finds exactly the swapped views
    names = sorted(read_views(ws / "dense" / "sparse"))
    assert read_json(ws / "model" / "manifest.json")["views_mirrored"] == names[::4]


def test_a_part_missed_in_most_views_survives_with_a_minority_share(gt_ws, small_scene, tmp_path):
    """The face mask dropped in 3 of every 5 views (a segmenter's missed detections):
    those views vote body on the face, so the plain argmax (share 0.5) loses most of it;
    the default share 0.3 keeps much of it, and the other parts are unchanged."""
    ws = _copy_ws(gt_ws, tmp_path)
    coco = read_json(small_scene / "gt" / "annotations.json")
    face = next(c["id"] for c in coco["categories"] if c["name"] == "face")
    dropped = {im["id"] for i, im in enumerate(coco["images"]) if i % 5 < 3}
    missed = {**coco, "annotations": [a for a in coco["annotations"]
                                      if not (a["category_id"] == face and a["image_id"] in dropped)]}
    path = write_json(tmp_path / "missed.json", missed)
    iou = {}
    for share in (0.5, 0.3):
        fuse.main({"part_share": share, "meshes": False}, ws, annotations=path, overwrite=True)
        iou[share] = evaluate.main(None, ws, small_scene)["labels_3d"]["iou"]
    assert iou[0.5]["face"] < 0.1 and iou[0.3]["face"] > 0.3, iou  # measured 0.0 and 0.38
    for part in ("left_hand", "right_hand", "left_leg", "right_leg"):
        assert iou[0.3][part] == pytest.approx(iou[0.5][part], abs=0.03), (part, iou)


def test_decide_gives_a_part_with_a_minority_share_over_body():
    # channels: background, body, face, left_hand
    acc = np.array([[0, 0.6, 0.4, 0],      # face has 40 % of face + body -> face
                    [0, 0.8, 0.2, 0],      # 20 % -> body
                    [0.9, 0.05, 0.05, 0],  # background wins -> stays background
                    [0, 0.5, 0.3, 0.2],    # best part face: 0.3 / 0.8 -> face
                    [0, 0, 0, 0]], np.float32)
    assert decide(acc, 0.3).tolist() == [2, 1, 0, 2, 0]
    assert decide(acc, 0.5).tolist() == acc.argmax(1).tolist()


def test_mirror_check_finds_swapped_views():
    perm = np.array([0, 1, 2, 4, 3])  # classes bg, body, face, left, right
    rng = np.random.default_rng(0)
    consensus = rng.integers(0, 5, 500)
    view_class = np.stack([consensus, perm[consensus], np.full(500, 255)], 1).astype(np.uint8)
    assert swapped_views(view_class, consensus, perm) == [1]


def test_similarity_transformed_workspace_evaluates_the_same(gt_ws, small_scene, tmp_path):
    """Reconstruction frames are arbitrary similarities: evaluate must align them."""
    from heritage3d.core.colmap_io import View, write_array, write_model
    from heritage3d.core.geometry import look_at

    s, c = 0.37, np.array([5.0, -2.0, 1.0])
    Q, _ = look_at(np.array([1.0, 2.0, 0.5]), np.zeros(3))
    ws = tmp_path / "ws"
    shutil.copytree(gt_ws / "dense" / "images", ws / "dense" / "images")
    (ws / "dense" / "stereo" / "depth_maps").mkdir(parents=True)
    views = []
    for name, v in sorted(read_views(gt_ws / "dense" / "sparse").items()):
        # x' = s Q x + c  =>  R' = R Q^T, t' = s t - R Q^T c, depth' = s depth
        views.append(View(name, v.K, v.R @ Q.T, s * v.t - v.R @ Q.T @ c, v.width, v.height))
        d = read_array(gt_ws / "dense" / "stereo" / "depth_maps" / f"{name}.geometric.bin")
        write_array(d * s, ws / "dense" / "stereo" / "depth_maps" / f"{name}.geometric.bin")
    write_model(ws / "dense" / "sparse", views)
    fuse.main({"meshes": False}, ws, annotations=small_scene / "gt" / "annotations.json")
    rep = evaluate.main(None, ws, small_scene)
    assert rep["cameras"]["sim3_scale"] == pytest.approx(1 / s, rel=1e-6)
    assert rep["cameras"]["rotation_deg_median"] < 1e-4
    assert rep["cloud"]["fscore"] > 0.98
    assert rep["labels_3d"]["miou_parts"] > 0.88


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(20, 3))
    from heritage3d.core.geometry import look_at

    R, _ = look_at(np.array([0.3, -1.0, 0.2]), np.zeros(3))
    dst = 2.5 * src @ R.T + np.array([1.0, 2.0, 3.0])
    s, Re, t = evaluate.umeyama(src, dst)
    assert s == pytest.approx(2.5)
    np.testing.assert_allclose(Re, R, atol=1e-9)
    np.testing.assert_allclose(t, [1, 2, 3], atol=1e-9)


def _write_probs(small_scene, seg, names):
    """SEG/probs/<stem>.npz from the GT label maps (one-hot, uint8)."""
    (seg / "probs").mkdir(parents=True, exist_ok=True)
    ids = np.array([255, 0, 1, 2, 3, 4, 5], np.int32)
    for name in names:
        lab = cv2.imread(str(gt_labels_path(small_scene / "gt", name)), cv2.IMREAD_UNCHANGED)
        probs = (lab[None] == ids[:, None, None]).astype(np.uint8) * 255
        np.savez_compressed(seg / "probs" / f"{name.rsplit('.', 1)[0]}.npz", probs=probs, label_ids=ids)


def test_segments_missing_for_some_views_fuse_the_rest(gt_ws, small_scene, tmp_path, caplog):
    ws = _copy_ws(gt_ws, tmp_path)
    names = sorted(read_views(ws / "dense" / "sparse"))
    _write_probs(small_scene, tmp_path / "seg", names[2:])
    with caplog.at_level(logging.WARNING, logger="heritage3d"):
        fuse.main({"meshes": False}, ws, segments=tmp_path / "seg")
    assert "no masks for 2 of 12 views" in caplog.text
    man = read_json(ws / "model" / "manifest.json")
    assert man["views_without_masks"] == names[:2]
    assert man["inputs"]["masks"]["kind"] == "segments"
    rep = evaluate.main(None, ws, small_scene)
    assert rep["labels_3d"]["miou_parts"] > 0.85
    assert rep["masks_2d"]["views"] == 10


def _background_probs(seg, names, shape):
    """SEG/probs/<stem>.npz with background probability 1 everywhere."""
    (seg / "probs").mkdir(parents=True, exist_ok=True)
    ids = np.array([255, 0, 1, 2, 3, 4, 5], np.int32)
    probs = np.zeros((len(ids), *shape), np.uint8)
    probs[0] = 255
    for name in names:
        np.savez_compressed(seg / "probs" / f"{name.rsplit('.', 1)[0]}.npz", probs=probs, label_ids=ids)


def test_all_background_masks_give_one_line_error(gt_ws, small_scene, tmp_path):
    ws = _copy_ws(gt_ws, tmp_path)
    views = read_views(ws / "dense" / "sparse")
    v = next(iter(views.values()))
    _background_probs(tmp_path / "seg", sorted(views), (v.height, v.width))
    with pytest.raises(InputError, match="is background where there is depth; nothing to fuse"):
        fuse.main({"meshes": False}, ws, segments=tmp_path / "seg")
    assert not (ws / "model").exists()


def test_all_background_chunks_are_skipped(gt_ws, small_scene, tmp_path):
    """The first chunk of views sees no statue at all; the others fuse it."""
    ws = _copy_ws(gt_ws, tmp_path)
    views = read_views(ws / "dense" / "sparse")
    names = sorted(views)
    v = views[names[0]]
    _background_probs(tmp_path / "seg", names[:4], (v.height, v.width))
    _write_probs(small_scene, tmp_path / "seg", names[4:])
    fuse.main({"meshes": False, "view_chunk": 4}, ws, segments=tmp_path / "seg")
    rep = evaluate.main(None, ws, small_scene)
    assert rep["labels_3d"]["miou_parts"] > 0.6


def test_workspace_without_depth_maps_says_run_reconstruct(gt_ws, small_scene, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(gt_ws / "dense" / "sparse", ws / "dense" / "sparse")
    with pytest.raises(InputError, match="run reconstruct first"):
        fuse.main(None, ws, annotations=small_scene / "gt" / "annotations.json")
    with pytest.raises(InputError, match="run reconstruct first"):
        fuse.main(None, tmp_path / "empty", annotations=small_scene / "gt" / "annotations.json")
    assert not (ws / "model").exists()


def test_bad_masks_give_one_line_errors(gt_ws, small_scene, tmp_path):
    ws = _copy_ws(gt_ws, tmp_path)
    coco = read_json(small_scene / "gt" / "annotations.json")
    unknown = {**coco, "categories": coco["categories"] + [{"id": 99, "name": "tail"}]}
    with pytest.raises(InputError, match="unknown label names tail"):
        fuse.main(None, ws, annotations=write_json(tmp_path / "u.json", unknown))
    # masks of another aspect ratio than the images
    from heritage3d.core.coco import encode_mask
    im = coco["images"][0]
    m = np.zeros((im["height"], im["height"]), bool)
    m[5:20, 5:20] = True
    anns = [{**a, "segmentation": encode_mask(m)} for a in coco["annotations"]]
    with pytest.raises(InputError, match="mask size") as exc:
        fuse.main(None, ws, annotations=write_json(tmp_path / "s.json", {**coco, "annotations": anns}))
    assert "\n" not in str(exc.value)
    with pytest.raises(InputError, match="exactly one"):
        fuse.main(None, ws)
    with pytest.raises(InputError, match="no masks for any"):
        renamed = {**coco, "images": [{**i, "file_name": "x" + i["file_name"]} for i in coco["images"]]}
        fuse.main(None, ws, annotations=write_json(tmp_path / "r.json", renamed))
    with pytest.raises(InputError, match="method: expected one of vote, naive, got 'magic'"):
        fuse.main({"method": "magic"}, ws, annotations=small_scene / "gt" / "annotations.json")
    with pytest.raises(InputError, match=r"part_share must be in \(0, 0.5\]"):
        fuse.main({"part_share": 0.7}, ws, annotations=small_scene / "gt" / "annotations.json")
    assert not (ws / "model").exists()


def test_half_size_masks_are_resized(gt_ws, small_scene, tmp_path):
    """Masks of the original photos still fit when reconstruct downscaled the views."""
    from heritage3d.core.coco import decode_mask, encode_mask

    coco = read_json(small_scene / "gt" / "annotations.json")
    images = {im["id"]: im for im in coco["images"]}
    anns = []
    for a in coco["annotations"]:
        im = images[a["image_id"]]
        m = decode_mask(a["segmentation"], im["height"], im["width"]).astype(np.uint8)
        big = cv2.resize(m, (2 * im["width"], 2 * im["height"]), interpolation=cv2.INTER_NEAREST)
        anns.append({**a, "segmentation": encode_mask(big.astype(bool))})
    big = {**coco, "annotations": anns,
           "images": [{**i, "width": 2 * i["width"], "height": 2 * i["height"]} for i in coco["images"]]}
    ws = _copy_ws(gt_ws, tmp_path)
    fuse.main({"meshes": False}, ws, annotations=write_json(tmp_path / "big.json", big))
    assert evaluate.main(None, ws, small_scene)["labels_3d"]["miou_parts"] > 0.88


def test_existing_model_is_kept_unless_overwrite(vote_ws, small_scene):
    before = (vote_ws / "model" / "manifest.json").stat().st_mtime_ns
    fuse.main(None, vote_ws, annotations=small_scene / "gt" / "annotations.json")
    assert (vote_ws / "model" / "manifest.json").stat().st_mtime_ns == before
    assert json.loads((vote_ws / "model" / "manifest.json").read_text())["parameters"]["method"] == "vote"


def test_masks_of_the_photos_are_warped_like_undistortion(small_scene):
    """Undistorted views are crops/warps of the photos: masks follow the photo camera."""
    import pycolmap

    from heritage3d.core.colmap_io import View
    from heritage3d.core.geometry import intrinsics

    src = AnnotationSource(small_scene / "gt" / "annotations.json", load_schema())
    photo = read_views(small_scene / "gt" / "sparse")["view_000.jpg"]
    f = photo.K[0, 0]
    camera = pycolmap.Camera(model="SIMPLE_RADIAL", width=320, height=240, params=[f, 160, 120, 0.0])
    view = View("view_000.jpg", intrinsics(f, f, 157, 118), photo.R, photo.t, 314, 236)  # a 3/2 px crop
    a, b = src.raw(view), src.probs(view, camera)
    assert b.shape == (a.shape[0], 236, 314)
    np.testing.assert_array_equal(b, a[:, 2:238, 3:317])
    # with distortion the warp moves pixels outwards, most near the corners
    camera = pycolmap.Camera(model="SIMPLE_RADIAL", width=320, height=240, params=[f, 160, 120, 0.05])
    mx, _ = undistort_map(camera, view)
    assert mx[118, 0] < 3 - 0.5 and abs(mx[118, 157] - 160) < 1e-2  # map: photo pixel index


def _npz(folder, name, probs, ids, weight=None):
    (folder / "probs").mkdir(parents=True, exist_ok=True)
    extra = {} if weight is None else {"weight": weight}
    np.savez_compressed(folder / "probs" / f"{name}.npz", probs=probs, label_ids=np.array(ids, np.int32), **extra)


def test_prior_source_combines_by_weight_and_splits_background_like_the_segmenter(tmp_path):
    from heritage3d.core.colmap_io import pinhole_view
    from heritage3d.fuse.sources import PriorSource, SegmentSource, classes_of

    schema = load_schema(None)
    classes = classes_of(schema).tolist()  # [255, 0, parts..., 7 plinth]
    ids = [255, 0, *schema.part_ids]
    view = pinhole_view("a.jpg", 10, 10, 2, 1, np.eye(3), np.zeros(3), 4, 2)
    seg = np.zeros((len(ids), 2, 4), np.uint8)
    seg[ids.index(255), :, :2] = 51  # left half: background 0.2, plinth 0.8
    seg[ids.index(7), :, :2] = 204
    seg[ids.index(0), :, 2:] = 255  # right half: body
    prior = np.zeros_like(seg)
    prior[ids.index(255), :, :2] = 255  # the prior: background on the left, face on the right
    prior[ids.index(1), :, 2:] = 255
    weight = np.full((2, 4), 255, np.uint8)
    weight[:, 3] = 0  # the last column: the prior knows nothing there
    _npz(tmp_path / "seg", "a", seg, ids)
    _npz(tmp_path / "seg", "b", seg, ids)  # a view the prior found nothing in
    _npz(tmp_path / "prior", "a", prior, ids, weight)
    src = PriorSource(tmp_path / "prior", SegmentSource(tmp_path / "seg", schema), schema, 0.75)
    p = src.probs(view)
    bg, body, face, plinth = (classes.index(c) for c in (255, 0, 1, 7))
    np.testing.assert_allclose(p[[bg, plinth], 0, 0], [0.2, 0.8], atol=0.01)  # the split is the segmenter's
    np.testing.assert_allclose(p[[face, body], 0, 2], [0.75, 0.25], atol=0.01)  # weighted mean
    np.testing.assert_allclose(p[[face, body], 0, 3], [0.0, 1.0], atol=0.01)  # weight 0: the segmenter alone
    np.testing.assert_allclose(p.sum(0), 1, atol=0.01)
    other = pinhole_view("b.jpg", 10, 10, 2, 1, np.eye(3), np.zeros(3), 4, 2)
    np.testing.assert_allclose(src.probs(other), SegmentSource(tmp_path / "seg", schema).probs(other))


def test_a_prior_that_found_no_figure_leaves_the_segmenter_alone(tmp_path):
    """A prior folder without one .npz (no human figure in any photo: a Buddha) gives the
    segmenter's probabilities unchanged; without a segmenter it is still refused."""
    from heritage3d.core.colmap_io import pinhole_view
    from heritage3d.core.errors import InputError
    from heritage3d.fuse.sources import PriorSource, SegmentSource

    schema = load_schema(None)
    ids = [255, 0, *schema.part_ids]
    seg = np.zeros((len(ids), 2, 4), np.uint8)
    seg[ids.index(0)] = 255
    _npz(tmp_path / "seg", "a", seg, ids)
    (tmp_path / "prior" / "probs").mkdir(parents=True)
    view = pinhole_view("a.jpg", 10, 10, 2, 1, np.eye(3), np.zeros(3), 4, 2)
    alone = SegmentSource(tmp_path / "seg", schema)
    np.testing.assert_array_equal(PriorSource(tmp_path / "prior", alone, schema, 0.5).probs(view), alone.probs(view))
    with pytest.raises(InputError, match="no .npz probability files"):
        PriorSource(tmp_path / "prior", None, schema, 0.5)
