import numpy as np
import torch
from numpy.testing import assert_allclose

from heritage3d.core.labels import load_schema
from heritage3d.segment.config import TrainConfig
from heritage3d.segment.model import class_ids, class_names
from heritage3d.segment.transforms import ColorJitter, RandomScale, boxes_from_masks, build_transforms, hflip


def _mirror():
    schema = load_schema()
    lab = {cid: i for i, cid in enumerate(class_ids(schema)) if i > 0}
    return schema, {lab[a]: lab[b] for a, b in schema.mirror_map().items() if a in lab}


def test_boxes_from_masks_pixel_edges():
    m = torch.zeros((1, 10, 20), dtype=torch.uint8)
    m[0, 2:5, 3:8] = 1  # rows 2..4, cols 3..7
    assert boxes_from_masks(m).tolist() == [[3.0, 2.0, 8.0, 5.0]]


def test_hflip_swaps_left_right_labels_and_boxes():
    schema, mirror = _mirror()
    names = class_names(schema)
    L, R, F = names.index("left_hand"), names.index("right_hand"), names.index("face")
    W, H = 20, 10
    masks = torch.zeros((3, H, W), dtype=torch.uint8)
    masks[0, 2:5, 3:8] = 1   # left hand at x 3..7
    masks[1, 6:9, 15:19] = 1  # right hand at x 15..18
    masks[2, 0:2, 9:11] = 1  # face, centred
    image = torch.rand(3, H, W)
    target = {"boxes": boxes_from_masks(masks), "labels": torch.tensor([L, R, F]), "masks": masks}
    im2, t2 = hflip(image, target, mirror)
    assert t2["labels"].tolist() == [R, L, F]
    # x' = W - x: [3, 8) -> [12, 17); [15, 19) -> [1, 5); [9, 11) -> [9, 11)
    assert t2["boxes"].tolist() == [[12.0, 2.0, 17.0, 5.0], [1.0, 6.0, 5.0, 9.0], [9.0, 0.0, 11.0, 2.0]]
    assert torch.equal(boxes_from_masks(t2["masks"]), t2["boxes"])
    assert torch.equal(im2[:, :, 0], image[:, :, -1])
    # an ignored (negated) left hand becomes an ignored right hand
    assert hflip(image, {**target, "labels": torch.tensor([-L, R, -F])}, mirror)[1]["labels"].tolist() == [-R, L, -F]
    # legs swap too, statue stays
    names_m = {names[a]: names[b] for a, b in mirror.items()}
    assert names_m["left_leg"] == "right_leg" and names_m["statue"] == "statue"


def test_random_scale_keeps_masks_and_boxes_consistent():
    torch.manual_seed(0)
    import random
    random.seed(1)
    masks = torch.zeros((2, 48, 64), dtype=torch.uint8)
    masks[0, 10:30, 20:40] = 1
    masks[1, 40:48, 60:64] = 1  # at the edge: may be cropped away
    target = {"boxes": boxes_from_masks(masks), "labels": torch.tensor([6, 2]), "masks": masks,
              "area": masks.flatten(1).sum(1).float(), "iscrowd": torch.zeros(2, dtype=torch.int64)}
    for lo, hi in ((0.6, 0.6), (1.5, 1.5)):
        img, t = RandomScale(lo, hi)(torch.rand(3, 48, 64), target)
        assert img.shape == (3, 48, 64) and t["masks"].shape[1:] == (48, 64)
        assert len(t["labels"]) == len(t["boxes"]) == len(t["masks"]) >= 1
        assert torch.equal(boxes_from_masks(t["masks"]), t["boxes"])
        area0 = (t["boxes"][0, 2] - t["boxes"][0, 0]) * (t["boxes"][0, 3] - t["boxes"][0, 1])
        if lo < 1:
            assert_allclose(float(area0), 400 * lo * lo, rtol=0.15)


def test_color_jitter_changes_the_colours_within_its_range_and_only_the_image():
    import random

    random.seed(0)
    base = torch.rand((3, 16, 16), generator=torch.Generator().manual_seed(0)) * 0.6 + 0.2
    t = {"labels": torch.tensor([1])}
    means = []
    for _ in range(20):
        img, t2 = ColorJitter(brightness=0.3, contrast=0, saturation=0, hue=0)(base.clone(), t)
        assert t2 is t and img.shape == base.shape and img.min() >= 0 and img.max() <= 1
        ratio = float(img.mean() / base.mean())  # brightness: the image times a factor 1 +- 0.3
        assert 0.7 - 1e-4 <= ratio <= 1.3 + 1e-4
        means.append(ratio)
    assert np.std(means) > 0.1  # the factor varies (uniform on [0.7, 1.3]: std 0.17)
    img, _ = ColorJitter()(base.clone(), t)  # all four: the image moves, the labels do not
    assert float((img - base).abs().mean()) > 0.01
    same, _ = ColorJitter(0, 0, 0, 0)(base.clone(), t)
    assert torch.equal(same, base)


def test_build_transforms_off():
    assert build_transforms(TrainConfig(hflip=0, scale_jitter=None, color_jitter=0), {}) is None


def test_statue_crop_keeps_the_statue():
    from heritage3d.segment.transforms import RandomStatueCrop

    schema = load_schema()
    statue, hand, plinth = len(schema.parts) + 1, class_names(schema).index("left_hand"), \
        class_names(schema).index("plinth")
    masks = torch.zeros((4, 100, 200), dtype=torch.uint8)
    masks[0, 20:60, 50:100] = 1  # statue
    masks[1, 30:40, 55:65] = 1  # its hand
    masks[2, 60:80, 40:110] = 1  # its plinth: cut by the window
    masks[3, 10:20, 150:190] = 1  # something far away: outside
    target = {"masks": masks, "boxes": boxes_from_masks(masks), "labels": torch.tensor([statue, hand, plinth, 1]),
              "area": masks.flatten(1).sum(1).float(), "iscrowd": torch.zeros(4, dtype=torch.int64)}
    image = torch.rand(3, 100, 200)
    out, t = RandomStatueCrop(statue, p=1.0, lo=0.2, hi=0.2)(image, target)
    # margins 0.2 x (50, 40) = (10, 8): x 40..110, y 12..68
    assert tuple(out.shape) == (3, 56, 70)
    assert_allclose(out, image[:, 12:68, 40:110])
    assert t["labels"].tolist() == [statue, hand, plinth]
    assert t["boxes"].tolist() == [[10, 8, 60, 48], [15, 18, 25, 28], [0, 48, 70, 56]]
    assert t["area"].tolist() == [2000, 100, 560]
    same, t0 = RandomStatueCrop(statue, p=0.0)(image, target)  # p = 0: untouched
    assert same is image and t0 is target
    keep = {k: v[1:] for k, v in target.items()}  # no statue: untouched
    same, t0 = RandomStatueCrop(statue, p=1.0)(image, keep)
    assert same is image and t0 is keep


def test_head_crop_frames_the_face(monkeypatch):
    from heritage3d.segment import transforms
    from heritage3d.segment.transforms import RandomHeadCrop

    face, statue = 1, len(load_schema().parts) + 1
    masks = torch.zeros((3, 400, 600), dtype=torch.uint8)
    masks[0, 100:124, 300:316] = 1  # the face: 16 x 24 px
    masks[1, 90:390, 250:370] = 1  # the statue
    masks[2, 100:120, 100:116] = 1  # a second face, never drawn below
    labels = torch.tensor([face, statue, -face])  # an ignored face (negated label) is no centre
    target = {"masks": masks, "boxes": boxes_from_masks(masks), "labels": labels,
              "area": masks.flatten(1).sum(1).float(), "iscrowd": torch.tensor([0, 0, 1])}
    image = torch.rand(3, 400, 600)
    monkeypatch.setattr(transforms.random, "uniform", lambda a, b: a if a < 0 else 2.5 if b > 1 else 0.0)
    out, t = RandomHeadCrop(face, lo=2.0, hi=3.5)(image, target)
    # 2.5 x 24: the window is 60 px tall, 90 wide (the photo's aspect), centred on (308, 112)
    # and shifted by -0.1 x its size: x 254 .. 344, y 76 .. 136
    assert tuple(out.shape) == (3, 60, 90)
    assert_allclose(out, image[:, 76:136, 254:344])
    assert t["labels"].tolist() == [face, statue]
    assert t["boxes"][0].tolist() == [46, 24, 62, 48]
    # a small face at the photo's edge: the window is 1/8 of the photo tall, shifted inside it
    target["boxes"][0] = torch.tensor([590.0, 0.0, 600.0, 10.0])
    out, t = RandomHeadCrop(face)(image, target)
    assert tuple(out.shape) == (3, 50, 75)
    assert_allclose(out, image[:, 0:50, 525:600])
    no_face = {k: v[1:2] for k, v in target.items()}  # no face: untouched
    same, t0 = RandomHeadCrop(face)(image, no_face)
    assert same is image and t0 is no_face


def test_statue_and_head_crops_are_alternatives(monkeypatch):
    from heritage3d.segment import transforms

    calls = []
    monkeypatch.setattr(transforms.RandomStatueCrop, "__call__", lambda self, im, t: (calls.append("statue"), t))
    monkeypatch.setattr(transforms.RandomHeadCrop, "__call__", lambda self, im, t: (calls.append("head"), t))
    pipeline = build_transforms(TrainConfig(hflip=0, scale_jitter=None, color_jitter=0, statue_crop=0.5, head_crop=0.25),
                                {}, statue_label=7, face_label=1)
    for u in (0.1, 0.6, 0.9):
        monkeypatch.setattr(transforms.random, "random", lambda u=u: u)
        pipeline(None, {})
    assert calls == ["statue", "head"]  # u 0.9: neither window
    # without a face class there is no head crop
    only = build_transforms(TrainConfig(hflip=0, scale_jitter=None, color_jitter=0, head_crop=0.5), {})
    assert only is None
