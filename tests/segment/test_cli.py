import json

from click.testing import CliRunner

from heritage3d.cli import main



def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_train_from_config_and_resume(photos, tmp_path, tiny_conf):
    import yaml
    cfg = tmp_path / "c.yaml"
    conf = {k: v for k, v in tiny_conf.items() if k != "progress"}
    cfg.write_text(yaml.safe_dump({**conf, "epochs": 1, "images": str(photos / "images"),
                                   "annotations": str(photos / "train.json"), "val_split": 0.3}))
    r = _run("train", "--config", cfg, "--out", tmp_path / "run")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "run" / "model.pth").is_file()
    r = _run("train", "--config", cfg, "--out", tmp_path / "run", "--epochs", 2, "--resume")
    assert r.exit_code == 0, r.output
    rows = (tmp_path / "run" / "metrics.csv").read_text().splitlines()
    assert len(rows) == 3


def test_segment_and_evaluate_commands(photos, tiny_run, tmp_path):
    r = _run("segment", photos / "images", "--model", tiny_run[1], "--out", tmp_path / "seg", "--device", "cpu")
    assert r.exit_code == 0, r.output
    assert len(json.loads((tmp_path / "seg" / "images.json").read_text())) == 8
    r = _run("evaluate-seg", "--model", tiny_run[1], "--images", photos / "images",
             "--annotations", photos / "val.json", "--device", "cpu", "--json", tmp_path / "m.json")
    assert r.exit_code == 0, r.output
    assert "AP50" in r.output and "right_leg" in r.output
    assert "segm_AP" in json.loads((tmp_path / "m.json").read_text())


def test_one_line_errors(photos, tiny_run, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    r = _run("train", "--images", photos / "images", "--annotations", bad, "--out", tmp_path / "r")
    assert r.exit_code == 2 and r.output.count("\n") == 1 and "malformed JSON" in r.output
    cats = json.loads((photos / "train.json").read_text())
    cats["categories"].append({"id": 99, "name": "halo"})
    (tmp_path / "c.json").write_text(json.dumps(cats))
    r = _run("evaluate-seg", "--model", tiny_run[1], "--images", photos / "images", "--annotations",
             tmp_path / "c.json")
    assert r.exit_code == 2 and "halo" in r.output and r.output.count("\n") == 1
    r = _run("train", "--images", photos / "images", "--out", tmp_path / "r")
    assert r.exit_code == 2 and "--annotations is required" in r.output
