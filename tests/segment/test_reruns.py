"""segment's rerun record (OUT/segments.json): the same rerun skips, a changed option or
input is refused naming it, --overwrite redoes."""
from __future__ import annotations

import shutil

import pytest

from heritage3d.core.errors import ChangedOptions
from heritage3d.core.io import read_json
from heritage3d.segment import predict

CPU = {"device": "cpu", "threads": 1}


def test_segment_reruns_skip_refuse_or_redo(photos, tiny_run, tmp_path):
    images = tmp_path / "images"
    shutil.copytree(photos / "images", images)
    out = predict.main(CPU, tiny_run[1], images, tmp_path / "seg")
    record = read_json(out / "segments.json")
    assert record["stage"] == "segment" and record["config"]["score_threshold"] == 0.5
    assert set(record["inputs"]) == {"photos", "model"} and len(record["inputs"]["photos"]["files"]) == 8
    stamp = (out / "segments.json").stat().st_mtime_ns
    predict.main({**CPU, "batch_size": 2}, tiny_run[1], images, out)  # batch size: how fast, not what
    assert (out / "segments.json").stat().st_mtime_ns == stamp
    with pytest.raises(ChangedOptions, match=r"^segment: .*seg was made with other options or inputs "
                                             r"\(score_threshold \(0\.5 -> 0\.3\)\); use --overwrite"):
        predict.main({**CPU, "score_threshold": 0.3}, tiny_run[1], images, out)
    predict.main({**CPU, "score_threshold": 0.3, "overwrite": True}, tiny_run[1], images, out)
    assert read_json(out / "segments.json")["config"]["score_threshold"] == 0.3
    first = sorted(images.iterdir())[0]
    first.write_bytes((images / sorted(p.name for p in images.iterdir())[1]).read_bytes())
    with pytest.raises(ChangedOptions, match=r"\(input photos\)"):
        predict.main({**CPU, "score_threshold": 0.3}, tiny_run[1], images, out)
