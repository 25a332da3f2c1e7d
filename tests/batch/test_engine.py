"""Pieces of the batch engine that need no cluster: resource annotations, stage plans,
the batch record and pipeline.run's stage subset."""
from __future__ import annotations

from pathlib import Path

import pytest

from heritage3d.batch import BatchConfig
from heritage3d.batch.cluster import resources
from heritage3d.batch.records import Records
from heritage3d.batch.manifest import Statue
from heritage3d.batch.tasks import Job, error_line, stages_of
from heritage3d.core.errors import InputError


class _Client:
    def __init__(self, *resources):
        self.info = {"workers": {f"w{i}": {"resources": r} for i, r in enumerate(resources)}}

    def scheduler_info(self):
        return self.info


def test_resources_only_those_the_cluster_declares():
    conf = BatchConfig.from_dict({"statue_memory": "4GB"})
    mixed = _Client({"MEMORY": 16e9, "GPU": 1}, {"MEMORY": 3e9})
    assert resources(mixed, "segment", conf) == {"GPU": 1}
    assert resources(mixed, "reconstruct", conf) == {"MEMORY": 4e9}
    assert resources(mixed, "export", conf) is None
    small = _Client({"MEMORY": 3e9})  # asking for more than any worker has would never run
    assert resources(small, "fuse", conf) == {"MEMORY": 3e9}
    assert resources(small, "segment", conf) is None
    assert resources(_Client({}, {}), "reconstruct", conf) is None


def test_stages_of_a_statue():
    job = Job(model=Path("m.pth"))
    assert stages_of(Statue("a", Path("x"), annotations=Path("a.json")), job) == \
        ["reconstruct", "fuse", "export", "catalogue"]
    assert stages_of(Statue("a", Path("x")), job) == ["reconstruct", "segment", "fuse", "export", "catalogue"]
    assert stages_of(Statue("a", None, video=Path("v.mp4")), job)[:2] == ["capture", "reconstruct"]


def test_records_round_trip(tmp_path):
    r = Records(tmp_path)
    r.update("a", status="failed", stage="fuse", error="boom", duration_s=1.5, seconds_fuse=1.5)
    r.update("b", status="ok", stage="catalogue")
    r.save()
    again = Records(tmp_path)
    assert again.status("a") == "failed" and again.rows["a"]["error"] == "boom"
    assert again.rows["b"]["error"] is None and again.rows["a"]["seconds_fuse"] == 1.5


def test_error_line_is_one_line():
    assert error_line(InputError("x.jpg: bad")) == "x.jpg: bad"
    assert error_line(RuntimeError("first\nsecond")) == "RuntimeError: first"
    assert error_line(MemoryError()) == "MemoryError"


def test_pipeline_refuses_unknown_stage(tmp_path):
    from heritage3d.pipeline import run
    with pytest.raises(InputError, match="unknown stage"):
        run(tmp_path, tmp_path / "ws", annotations=tmp_path / "a.json", stages=("reconstruct", "mesh"))


def test_capture_stage_selects_frames_once(tmp_path):
    """A video row's first task: `heritage3d frames` into OUT/statues/<id>/frames (here on a
    folder of photos, which capture accepts like a video); a rerun leaves it alone."""
    import cv2
    import numpy as np

    from heritage3d.batch.tasks import images_of, run_stage
    rng = np.random.default_rng(0)
    src = tmp_path / "clip"
    src.mkdir()
    for i in range(6):
        cv2.imwrite(str(src / f"f{i}.jpg"), rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    st = Statue("v1", None, video=src, annotations=tmp_path / "a.json")
    job = Job(pipeline={"capture": {"count": 4, "strategy": "nth"}}, formats=["ply"], threads=1)
    rec = run_stage(st, str(tmp_path / "out"), "capture", job)
    assert rec["ok"], rec
    frames = images_of(st, tmp_path / "out" / "statues" / "v1")
    names = sorted(p.name for p in frames.iterdir() if not p.name.startswith("."))  # .frames.json: the record
    assert len(names) == 4 and set(names) <= {f"f{i}.jpg" for i in range(6)}
    stamp = {p.name: p.stat().st_mtime_ns for p in frames.iterdir()}
    assert run_stage(st, str(tmp_path / "out"), "capture", job)["ok"]
    assert {p.name: p.stat().st_mtime_ns for p in frames.iterdir()} == stamp
    bad = run_stage(Statue("v2", None, video=tmp_path / "none.mp4", annotations=tmp_path / "a.json"),
                    str(tmp_path / "out"), "capture", job)
    assert not bad["ok"] and "none.mp4" in bad["error"] and "\n" not in bad["error"]
