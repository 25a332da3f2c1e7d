import pytest
import torch

from heritage3d.core.errors import InputError
from heritage3d.segment import train
from heritage3d.segment.model import load_checkpoint
from heritage3d.segment.train import read_metrics



def test_run_folder_contents(tiny_run):
    run, model = tiny_run
    assert model == run / "model.pth"
    for name in ("checkpoint.pth", "metrics.csv", "curves.png", "epoch_002.pth"):
        assert (run / name).is_file(), name
    assert not (run / "epoch_001.pth").exists()  # keep_checkpoints=1
    ckpt, schema = load_checkpoint(run / "checkpoint.pth")
    assert ckpt["epoch"] == 2 and {"optimizer", "scheduler", "args", "arch"} <= set(ckpt)
    assert schema.part_names == ["face", "left_hand", "right_hand", "left_leg", "right_leg", "plinth"]
    rows = read_metrics(run / "metrics.csv")
    assert [r["epoch"] for r in rows] == [1, 2]
    for k in ("train_loss_classifier", "train_loss_box_reg", "train_loss_mask", "train_loss_objectness",
              "train_loss_rpn_box_reg", "train_loss", "val_loss", "segm_AP", "segm_AP50", "bbox_AP75",
              "segm_AP_statue", "bbox_AP_left_hand"):
        assert k in rows[-1], k


def test_losses_decrease(photos, tmp_path, tiny_conf):
    # same 2 images every iteration, no augmentation: the summed loss must fall
    conf = {**tiny_conf, "epochs": 6, "hflip": 0, "scale_jitter": None, "color_jitter": 0, "val_split": 0,
            "batch_size": 6, "lr": 2e-3}
    train.main(conf, photos / "images", photos / "train.json", tmp_path / "run")
    rows = read_metrics(tmp_path / "run" / "metrics.csv")
    first, last = rows[0], rows[-1]
    assert last["train_loss"] < 0.8 * first["train_loss"], (first["train_loss"], last["train_loss"])
    assert last["train_loss_classifier"] < first["train_loss_classifier"]


def test_resume_continues_at_next_epoch(photos, tiny_run, tmp_path, caplog, tiny_conf):
    import shutil
    run = tmp_path / "run"
    shutil.copytree(tiny_run[0], run)
    before = torch.load(run / "checkpoint.pth", weights_only=True)["model"]
    with caplog.at_level("INFO", logger="heritage3d"):
        train.main({**tiny_conf, "epochs": 3, "resume": True}, photos / "images", photos / "train.json", run,
                   photos / "val.json")
    assert "at epoch 3" in caplog.text
    ckpt, _ = load_checkpoint(run / "checkpoint.pth")
    assert ckpt["epoch"] == 3
    assert [r["epoch"] for r in read_metrics(run / "metrics.csv")] == [1, 2, 3]
    assert any(not torch.equal(before[k], v) for k, v in ckpt["model"].items())


def test_existing_run_is_not_clobbered(photos, tiny_run, tiny_conf):
    with pytest.raises(InputError, match="already holds a training run"):
        train.main({**tiny_conf, "epochs": 1}, photos / "images", photos / "train.json", tiny_run[0])


def test_checkpoint_of_another_architecture(photos, tiny_run, tmp_path, tiny_conf):
    conf = {**tiny_conf, "epochs": 1, "fpn_channels": 16, "weights": str(tiny_run[1])}
    with pytest.raises(InputError, match="architecture differs in fpn_channels"):
        train.main(conf, photos / "images", photos / "train.json", tmp_path / "r")


def test_checkpoint_of_another_schema(photos, tiny_run, tmp_path, tiny_conf):
    # the bundled labels plus a "tail": every category of the data is known, the model has one class fewer
    import yaml
    from heritage3d.core.labels import load_schema
    d = load_schema().to_dict()
    d["parts"].append({"id": 8, "name": "tail", "color": [1, 2, 3], "mirror": None})
    schema = tmp_path / "labels.yaml"
    schema.write_text(yaml.safe_dump(d))
    with pytest.raises(InputError, match="trained for labels"):
        train.main({**tiny_conf, "epochs": 1, "labels": str(schema), "weights": str(tiny_run[1])},
                   photos / "images", photos / "train.json", tmp_path / "r")


def test_bad_options(photos, tmp_path, tiny_conf):
    with pytest.raises(InputError, match="unknown option"):
        train.main({"epoch": 3}, photos / "images", photos / "train.json", tmp_path / "r")
    with pytest.raises(InputError, match="COCO Mask R-CNN weights for resnet50 only"):
        train.main({**tiny_conf, "weights": "coco"}, photos / "images", photos / "train.json", tmp_path / "r")
