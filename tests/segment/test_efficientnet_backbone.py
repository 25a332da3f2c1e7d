"""The segmenter on its EfficientNet-Lite backbone (heritage3d.core.efficientnet): freezing,
training on the CPU, and the refusal of backbones without packaged weights."""
from __future__ import annotations

import pytest
import torch

from heritage3d.core import efficientnet as enet
from heritage3d.core.errors import InputError
from heritage3d.segment import train
from heritage3d.segment.model import build_model, default_arch
from heritage3d.segment.train import read_metrics


def test_backbone_freezes_the_early_groups_and_keeps_bn_statistics():
    model = build_model({**default_arch, "backbone": "efficientnet_lite0", "trainable_layers": 2,
                         "fpn_channels": 16, "box_head_dim": 32, "mask_head_channels": [16],
                         "head_norm": "gn", "min_size": 64, "max_size": 96}, 9, "imagenet")
    body = model.backbone.body
    state = enet.read_state(enet.weights_file("efficientnet_lite0"))
    assert torch.equal(body._blocks[4]._bn1.running_var, state["_blocks.4._bn1.running_var"])
    assert body._blocks[4]._bn1.eps == 1e-3
    assert not any(p.requires_grad for p in body._conv_stem.parameters())
    # 2 trainable groups: stages 4-7 train, stage 3 (blocks 3-4) and earlier are frozen
    assert not any(p.requires_grad for p in body._blocks[4].parameters())
    assert all(p.requires_grad for p in body._blocks[5].parameters())
    assert list(model.transform.image_mean) == [0.5, 0.5, 0.5]  # [0, 1] -> [-1, 1]
    with pytest.raises(InputError, match="norm must be frozen_bn"):
        build_model({**default_arch, "backbone": "efficientnet_lite0", "norm": "gn"}, 9)


def test_a_few_cpu_iterations_reduce_the_loss(photos, tmp_path, tiny_conf):
    conf = {**tiny_conf, "backbone": "efficientnet_lite0", "weights": "imagenet", "norm": "frozen_bn",
            "head_norm": "gn", "trainable_layers": 3, "epochs": 5, "hflip": 0, "scale_jitter": None,
            "color_jitter": 0, "val_split": 0, "batch_size": 6, "lr": 2e-3}
    train.main(conf, photos / "images", photos / "train.json", tmp_path / "run")
    rows = read_metrics(tmp_path / "run" / "metrics.csv")
    assert rows[-1]["train_loss"] < 0.8 * rows[0]["train_loss"], (rows[0]["train_loss"], rows[-1]["train_loss"])


def test_imagenet_weights_for_a_resnet_without_internet_list_the_packaged_ones(monkeypatch):
    import torchvision

    def offline(*a, **k):
        raise OSError("<urlopen error no network>")
    monkeypatch.setattr(torchvision.models.ResNet18_Weights.IMAGENET1K_V1.__class__, "get_state_dict", offline)
    with pytest.raises(InputError, match="resnet18 has no packaged weights.*efficientnet_lite0, efficientnet_lite1") as e:
        build_model({**default_arch, "backbone": "resnet18", "norm": "gn"}, 9, "imagenet")
    assert "\n" not in str(e.value)
