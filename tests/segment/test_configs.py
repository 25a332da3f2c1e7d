"""The training recipes (training/configs/*.yaml, the packaged default recipe) load and
pass the train stage's validation, with an architecture the model code knows."""
from __future__ import annotations

from pathlib import Path

import pytest

from heritage3d.core.errors import InputError
from heritage3d.core.io import read_yaml
from heritage3d.segment import train
from heritage3d.segment.config import TrainConfig

ROOT = Path(__file__).resolve().parents[2]
RECIPES = sorted((ROOT / "training" / "configs").glob("*.yaml")) + sorted(
    (ROOT / "heritage3d" / "segment" / "recipes").glob("*.yaml"))


def _validate(conf: dict) -> TrainConfig:
    """The train stage's own check of a recipe: its typed config."""
    return TrainConfig.from_dict(conf)


def test_there_are_recipes():
    names = {p.name for p in RECIPES}
    assert {"cpu_demo.yaml", "cpu_bench.yaml", "gpu_coco_r50.yaml", "gpu_seed_r101.yaml"} <= names


@pytest.mark.parametrize("path", RECIPES, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_recipe_loads_and_validates(path):
    conf = read_yaml(path, "a train recipe")
    assert isinstance(conf, dict) and conf, path
    resolved = _validate(conf)
    for key, value in conf.items():  # nothing is dropped or silently replaced
        assert getattr(resolved, key) == value or list(getattr(resolved, key)) == list(value), key
    arch = train.model_arch(resolved)
    assert arch["backbone"] == conf.get("backbone", TrainConfig().backbone)


def test_a_misspelt_recipe_key_is_refused(tmp_path):
    conf = read_yaml(RECIPES[0], "a train recipe")
    with pytest.raises(InputError, match="learning_rate"):
        _validate({**conf, "learning_rate": 0.1})


def test_fine_tune_keeps_the_default_segmenters_architecture(monkeypatch, tmp_path):
    """weights: default -> the cached checkpoint and the recipe's architecture (what the
    weights fix wins over the caller's); options the weights do not fix stay the caller's."""
    from heritage3d.segment import default

    monkeypatch.setattr(default, "segmenter", lambda cache=None: tmp_path / "model.pth")
    recipe = read_yaml(default.RECIPE, "a train recipe")
    cfg = default.fine_tune_conf({"weights": "default", "epochs": 2, "backbone": "resnet18", "image_size": 320})
    assert cfg.weights == str(tmp_path / "model.pth") and cfg.epochs == 2
    assert cfg.backbone == recipe["backbone"] and cfg.fpn_channels == recipe["fpn_channels"]
    assert cfg.image_size == 320
    assert default.fine_tune_conf({"weights": "default"}).image_size == recipe["image_size"]
    assert default.fine_tune_conf({"epochs": 3}) == TrainConfig(epochs=3)
