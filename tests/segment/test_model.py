"""Model construction: the context box head and architecture checks of old checkpoints."""
from __future__ import annotations

from collections import OrderedDict

import pytest
import torch
from torch.testing import assert_close

from heritage3d.core.errors import InputError
from heritage3d.segment.model import _context_pool, build_model, check_same_arch, default_arch


def test_context_pool_stacks_the_box_and_its_enlarged_clipped_window():
    from torchvision.ops import MultiScaleRoIAlign

    torch.manual_seed(0)
    feats = OrderedDict((str(i), torch.randn(1, 4, 64 // 2**i, 64 // 2**i)) for i in range(4))
    shapes = [(256, 256)]
    boxes = [torch.tensor([[10.0, 20.0, 30.0, 40.0], [200.0, 100.0, 250.0, 180.0]])]
    got = _context_pool(3.0)(feats, boxes, shapes)
    plain = MultiScaleRoIAlign(["0", "1", "2", "3"], 7, 2)
    # 3x about the centres, clipped to the 256x256 image
    windows = [torch.tensor([[0.0, 0.0, 50.0, 60.0], [150.0, 20.0, 256.0, 256.0]])]
    assert got.shape == (2, 8, 7, 7)
    assert_close(got[:, :4], plain(feats, boxes, shapes))
    assert_close(got[:, 4:], plain(feats, windows, shapes))


def test_model_with_context_runs_and_trains_a_step():
    arch = {**default_arch, "backbone": "resnet18", "norm": "gn", "trainable_layers": 5, "fpn_channels": 16,
            "box_head_dim": 32, "mask_head_channels": [16], "min_size": 64, "max_size": 96,
            "box_context": 4.0}
    model = build_model(arch, 8)
    assert model.roi_heads.box_head.fc6.in_features == 2 * 16 * 7 * 7
    target = {"boxes": torch.tensor([[10.0, 10.0, 40.0, 50.0]]), "labels": torch.tensor([2]),
              "masks": torch.zeros(1, 64, 64, dtype=torch.uint8)}
    target["masks"][0, 10:50, 10:40] = 1
    losses = model([torch.rand(3, 64, 64)], [target])
    sum(losses.values()).backward()
    assert all(torch.isfinite(v) for v in losses.values())
    model.eval()
    with torch.no_grad():
        out = model([torch.rand(3, 64, 64)])
    assert set(out[0]) >= {"boxes", "labels", "scores", "masks"}


def test_proposals_on_an_ignored_instance_are_neither_objects_nor_background():
    # data.CocoSegmentation negates the label of a crowd instance
    arch = {**default_arch, "backbone": "resnet18", "norm": "gn", "trainable_layers": 5, "fpn_channels": 16,
            "box_head_dim": 32, "mask_head_channels": [16], "min_size": 64, "max_size": 96}
    heads = build_model(arch, 8).roi_heads
    gt = {"boxes": torch.tensor([[0.0, 0.0, 20.0, 20.0], [40.0, 40.0, 60.0, 60.0]]),
          "labels": torch.tensor([2, -3]), "masks": torch.zeros(2, 64, 64, dtype=torch.uint8)}
    proposals = [torch.tensor([[1.0, 1.0, 20.0, 20.0], [41.0, 40.0, 60.0, 61.0], [0.0, 40.0, 20.0, 60.0]])]
    torch.manual_seed(0)
    kept, _, labels, _ = heads.select_training_samples(proposals, [gt])
    got = {tuple(b.tolist()): int(c) for b, c in zip(kept[0], labels[0])}
    # the ignored box and its near copy are not sampled; the real part is, and the empty region is background
    assert got == {(1.0, 1.0, 20.0, 20.0): 2, (0.0, 0.0, 20.0, 20.0): 2, (0.0, 40.0, 20.0, 60.0): 0}


def test_old_checkpoint_arch_without_context_matches_the_default():
    old = {k: v for k, v in default_arch.items() if k != "box_context"}
    check_same_arch(old, dict(default_arch), "model.pth")
    with pytest.raises(InputError, match="box_context"):
        check_same_arch(old, {**default_arch, "box_context": 4.0}, "model.pth")
