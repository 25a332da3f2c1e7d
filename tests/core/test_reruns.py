"""The one rerun record (core.reruns.Rerun): skip when the same, refuse naming what changed."""
from __future__ import annotations

import pytest

from heritage3d import __version__
from heritage3d.core.config import Config, setting
from heritage3d.core.errors import ChangedOptions
from heritage3d.core.reruns import Rerun, file_record


class StageConfig(Config, name="stage"):
    size: int = setting(3, "how big")
    threads: int = setting(1, "how fast", rerun=False)


def _rerun(tmp_path, size=3, threads=1, data="a"):
    (tmp_path / "in.txt").write_text(data)
    cfg = StageConfig(size=size, threads=threads)
    return Rerun.of("stage", tmp_path / "out" / "record.json", tmp_path / "out", cfg,
                    {"photos": file_record(tmp_path / "in.txt")})


def test_a_first_run_runs_and_the_same_rerun_is_the_same(tmp_path):
    r = _rerun(tmp_path)
    assert r.plan() == "run"
    r.save(files=["x"])
    saved = r.saved()
    assert saved["version"] == __version__ and saved["config"] == {"size": 3} and saved["files"] == ["x"]
    assert _rerun(tmp_path, threads=2).plan() == "same"  # threads decide how fast, not what


@pytest.mark.parametrize("change, named", [({"size": 4}, "size (3 -> 4)"), ({"data": "b"}, "input photos")])
def test_a_changed_option_or_input_is_refused_naming_it(tmp_path, change, named):
    _rerun(tmp_path).save()
    with pytest.raises(ChangedOptions, match=r"stage: .*out was made with other options or inputs \(" + named.replace("(", r"\(").replace(")", r"\)")):
        _rerun(tmp_path, **change).plan()
    assert _rerun(tmp_path, **change).plan(overwrite=True) == "run"


def test_another_version_is_refused(tmp_path):
    r = _rerun(tmp_path)
    r.save()
    old = r.saved()
    r.path.write_text(r.path.read_text().replace(f'"version": "{__version__}"', '"version": "0.0.1"'))
    assert r.saved() != old
    with pytest.raises(ChangedOptions, match="heritage3d version"):
        r.plan()


def test_an_output_without_a_record_is_refused_not_reused(tmp_path):
    r = _rerun(tmp_path)
    (tmp_path / "out").mkdir()
    assert r.plan() == "run"  # an empty folder is no output
    (tmp_path / "out" / "model.ply").write_text("?")
    with pytest.raises(ChangedOptions, match="exists and no record says how it was made"):
        r.plan()
