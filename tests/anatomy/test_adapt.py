"""adapt end to end: a tiny segmenter fine-tuned on the small scene's propagated labels."""
from __future__ import annotations

import pytest

from heritage3d.core.io import read_json

TINY = {"backbone": "efficientnet_lite0", "weights": "none", "norm": "frozen_bn", "head_norm": "gn", "fpn_channels": 32,
        "box_head_dim": 64, "mask_head_channels": [32], "image_size": 96, "max_size": 160,
        "anchor_sizes": [8, 16, 32, 64, 128], "epochs": 1, "batch_size": 2, "device": "cpu",
        "threads": 1, "val_split": 0.0, "warmup_iters": 2, "progress": False}


@pytest.mark.slow  # two short CPU trainings
def test_adapt_fine_tunes_on_the_propagated_labels(fused_ws, small_scene, tmp_path):
    from heritage3d.anatomy.adapt import main as adapt
    from heritage3d.segment.model import load_checkpoint
    from heritage3d.segment.train import main as train

    start = train(TINY, small_scene / "images", small_scene / "gt" / "annotations.json", tmp_path / "start")
    out = adapt({"epochs": 1, "device": "cpu", "threads": 1, "val_split": 0.0}, fused_ws, start, tmp_path / "run")
    assert out == tmp_path / "run" / "model.pth" and out.exists()
    ckpt, _ = load_checkpoint(out)
    assert ckpt["arch"] == load_checkpoint(start)[0]["arch"]  # the starting model's recipe
    rec = read_json(tmp_path / "run" / "adapt.json")
    assert rec["train_conf"]["weights"] == str(start.resolve())
    # one statue: no mirror flips; head windows beside the (absent) statue crops
    assert rec["train_conf"]["hflip"] == 0 and rec["train_conf"]["head_crop"] == 0.25
    assert rec["instances"] == len(read_json(fused_ws / "model" / "annotations.json")["annotations"])
