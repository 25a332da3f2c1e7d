"""heritage3d.core.config: typed stage configs, and every stage refusing a misspelt key in one line."""
from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
import pytest

from heritage3d.core.config import Config, changed_keys, digest, setting
from heritage3d.core.errors import InputError


class Inner(Config, name="inner"):
    size: int = setting(3, "A size.")


class Demo(Config, name="demo"):
    count: int = setting(2, "How many.")
    share: float = setting(0.5, "A share.")
    mode: Literal["a", "b"] = setting("a", "The mode.")
    flag: bool = setting(True, "A flag.")
    names: list[str] | None = setting(None, "Some names.")
    threads: int | None = setting(None, "Speed only.", rerun=False)
    inner: Inner = setting(Inner, "A section.")

    def check(self):
        if self.count < 1:
            raise InputError(f"count must be positive, got {self.count}")


DEFAULTS = {"count": 2, "share": 0.5, "mode": "a", "flag": True, "names": None, "threads": None, "inner": {"size": 3}}


def test_defaults_and_coercion():
    assert Demo().to_dict() == DEFAULTS and Demo.from_dict(None) == Demo()
    d = Demo.from_dict({"count": "4", "share": 1, "flag": "no", "names": "x, y", "inner": {"size": 5.0}})
    assert d.to_dict() == {**DEFAULTS, "count": 4, "share": 1.0, "flag": False, "names": ["x", "y"], "inner": {"size": 5}}
    assert isinstance(d.share, float) and isinstance(d.inner, Inner) and isinstance(d.inner.size, int)
    assert Demo.from_dict({"mode": "b", "names": ["z"]}).names == ["z"]
    assert Demo.from_dict(d) == d  # an instance passes the boundary as it is


@pytest.mark.parametrize("conf, message", [
    ({"cuont": 3}, "demo: unknown option(s) cuont (known: count, share, mode, flag, names, threads, inner)"),
    ({"count": "many"}, "demo: count: expected an integer, got 'many'"),
    ({"count": True}, "demo: count: expected an integer, got True"),
    ({"count": 2.5}, "demo: count: expected an integer, got 2.5"),
    ({"mode": "c"}, "demo: mode: expected one of a, b, got 'c'"),
    ({"flag": "maybe"}, "demo: flag: expected true or false, got 'maybe'"),
    ({"count": 0}, "demo: count must be positive, got 0"),
    ({"inner": {"sise": 1}}, "demo: inner: unknown option(s) sise (known: size)"),
    ({"inner": 3}, "demo: inner: expected a mapping of option: value, got int"),
])
def test_bad_values_are_one_line_errors(conf, message):
    with pytest.raises(InputError) as e:
        Demo.from_dict(conf)
    assert str(e.value) == message


class Outer(Config, name="outer"):
    inner: Inner = setting(Inner, "A flat section.", cli="flat")
    count: int = setting(1, "A count.")


def test_a_flat_section_is_spelt_beside_its_parent():
    o = Outer.from_dict({"size": "4", "count": 2})
    assert o.inner.size == 4 and o.to_dict() == {"size": 4, "count": 2}
    assert Outer.from_dict({"inner": {"size": 5}}).inner.size == 5 and Outer.from_dict(o.to_dict()) == o
    with pytest.raises(InputError) as e:
        Outer.from_dict({"size": "big"})
    assert str(e.value) == "outer: size: expected an integer, got 'big'"
    with pytest.raises(InputError) as e:
        Outer.from_dict({"sise": 1})
    assert str(e.value) == "outer: unknown option(s) sise (known: count, size)"


def test_digest_changed_keys_and_outcome():
    a, b = Demo().to_dict(), Demo.from_dict({"share": 0.25, "inner": {"size": 4}}).to_dict()
    assert digest(a) == digest(Demo.from_dict(None).to_dict()) and digest(a) != digest(b)
    assert len(digest(a)) == 64
    assert changed_keys(a, b) == ["inner.size (3 -> 4)", "share (0.5 -> 0.25)"]
    assert "threads" not in Demo.outcome(a) and Demo.outcome(a)["inner"] == {"size": 3}
    assert digest(Demo.outcome(a)) == digest(Demo.outcome({**a, "threads": 8}))  # speed-only keys do not count


# ---------------------------------------------------------------------------
# Every stage's entry function refuses a misspelt key, in one line, before any work.

def _calls(tmp_path: Path):
    from heritage3d import capture, evaluate, export, fuse, index, pipeline, texture, viewer
    from heritage3d import reconstruct
    from heritage3d.anatomy import adapt, frame, propagate, sides, statue
    from heritage3d.batch import main as batch_main
    from heritage3d.segment import evaluate as seg_eval
    from heritage3d.segment import predict, train

    ws, xyz = tmp_path / "ws", np.zeros((1, 3))
    return {
        "capture": lambda c: capture.main(c, tmp_path / "video.mp4", tmp_path / "out"),
        "reconstruct": lambda c: reconstruct.main(c, tmp_path / "images", ws),
        "segment": lambda c: predict.main(c, tmp_path / "model.pth", tmp_path / "images", tmp_path / "seg"),
        "train": lambda c: train.main(c, tmp_path / "images", tmp_path / "a.json", tmp_path / "run"),
        "evaluate-seg": lambda c: seg_eval.main(c, tmp_path / "model.pth", tmp_path / "images", tmp_path / "a.json"),
        "fuse": lambda c: fuse.main(c, ws, annotations=tmp_path / "a.json"),
        "index": lambda c: index.IndexConfig.from_dict(c),  # set through fuse: see "fuse"
        "export": lambda c: export.main(c, ws),
        "evaluate": lambda c: evaluate.main(c, ws, tmp_path / "gt"),
        "texture": lambda c: texture.main(c, ws),
        "view": lambda c: viewer.main(c, ws),
        "frame": lambda c: frame.estimate_frame(xyz, xyz, np.zeros(1), [], None, 0.1, c),
        "propagate": lambda c: propagate.main(c, ws),
        "sides": lambda c: sides.assign_sides(xyz, np.zeros(1), None, None, 0.1, 1, c),
        "statue": lambda c: statue.find_statue(xyz, xyz, np.zeros(1), [], [], 0.1, c),
        "adapt": lambda c: adapt.main(c, ws, tmp_path / "model.pth", tmp_path / "run"),
        "batch": lambda c: batch_main(c, tmp_path / "collection", tmp_path / "out"),
        "run": lambda c: pipeline.run(tmp_path / "images", ws, annotations=tmp_path / "a.json", conf=c),
    }


STAGES = ["capture", "reconstruct", "segment", "train", "evaluate-seg", "fuse", "index", "export", "evaluate",
          "texture", "view", "frame", "propagate", "sides", "statue", "adapt", "batch", "run"]


@pytest.mark.parametrize("stage", STAGES)
def test_every_stage_refuses_a_misspelt_key(stage, tmp_path):
    with pytest.raises(InputError) as e:
        _calls(tmp_path)[stage]({"thresold": 1})
    msg = str(e.value)
    assert "\n" not in msg and "unknown option(s) thresold (known: " in msg, msg
    assert not any(tmp_path.iterdir())  # nothing was written


@pytest.mark.parametrize("stage, conf, where", [
    ("run", {"fuse": {"metod": "vote"}}, "run: fuse: unknown option(s) metod"),
    ("batch", {"pipeline": {"export": {"unit": "mm"}}}, "batch: pipeline.export: unknown option(s) unit"),
    ("adapt", {"train": {"ephocs": 2}}, "adapt: train: unknown option(s) ephocs"),
])
def test_nested_stage_options_are_checked_up_front(stage, conf, where, tmp_path):
    with pytest.raises(InputError) as e:
        _calls(tmp_path)[stage](conf)
    assert str(e.value).startswith(where) and "\n" not in str(e.value)
