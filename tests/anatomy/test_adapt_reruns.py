"""adapt's rerun record (RUN/adapt.json, core.reruns.Rerun): the same run skips, another
option or another starting model is refused naming it, --overwrite trains again, and a
run killed while training trains again rather than being refused. The trainer is replaced
by a stub that writes model.pth and counts its calls (training itself: test_adapt.py)."""
from __future__ import annotations

import pytest

from heritage3d.anatomy.adapt import main as adapt
from heritage3d.core.errors import ChangedOptions
from heritage3d.core.io import read_json


@pytest.fixture
def trainer(monkeypatch):
    from heritage3d.segment import model, train

    calls = []

    def fake_train(conf, images, annotations, out):
        calls.append(dict(conf))
        (out / "model.pth").write_bytes(b"weights")
        return out / "model.pth"

    monkeypatch.setattr(train, "main", fake_train)
    monkeypatch.setattr(model, "load_checkpoint", lambda path: ({"args": {"lr": 0.01, "statue_crop": 0.5}}, None))
    return calls


def test_adapt_rerun_skips_refuses_naming_the_key_and_overwrites(fused_ws, tmp_path, trainer):
    start = tmp_path / "start.pth"
    start.write_bytes(b"start")
    run = tmp_path / "run"
    assert adapt({"epochs": 2}, fused_ws, start, run) == run / "model.pth"
    rec = read_json(run / "adapt.json")
    assert rec["complete"] is True and rec["config"]["epochs"] == 2 and "device" not in rec["config"]
    assert trainer[0]["lr"] == 0.01 and trainer[0]["head_crop"] == 0.25 and trainer[0]["epochs"] == 2
    adapt({"epochs": 2, "threads": 1}, fused_ws, start, run)  # threads change how fast, not what: skipped
    assert len(trainer) == 1
    with pytest.raises(ChangedOptions) as e:
        adapt({"epochs": 3}, fused_ws, start, run)
    assert "epochs (2 -> 3)" in str(e.value) and "--overwrite" in str(e.value) and "\n" not in str(e.value)
    start.write_bytes(b"another start")
    with pytest.raises(ChangedOptions, match="input model"):
        adapt({"epochs": 2}, fused_ws, start, run)
    assert len(trainer) == 1
    adapt({"epochs": 3, "overwrite": True}, fused_ws, start, run)
    assert len(trainer) == 2 and read_json(run / "adapt.json")["config"]["epochs"] == 3


def test_adapt_killed_while_training_trains_again(fused_ws, tmp_path, trainer):
    start = tmp_path / "start.pth"
    start.write_bytes(b"start")
    run = tmp_path / "run"
    adapt(None, fused_ws, start, run)
    rec = read_json(run / "adapt.json")
    (run / "adapt.json").write_text((run / "adapt.json").read_text().replace('"complete": true', '"complete": false'))
    assert read_json(run / "adapt.json") != rec  # as a kill during training leaves it
    (run / "model.pth").unlink()
    adapt(None, fused_ws, start, run)
    assert len(trainer) == 2 and read_json(run / "adapt.json")["complete"] is True
