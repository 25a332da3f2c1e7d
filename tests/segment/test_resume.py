"""``heritage3d segment`` killed while it writes (SIGKILL, SIGTERM), then rerun: no
segments folder under its final name in between, and the same output as an
uninterrupted run. Slow: three processes that each load torch and the model."""
from __future__ import annotations

import signal

import numpy as np
import pytest

from heritage3d.core.io import read_json

pytestmark = pytest.mark.slow


def _args(photos, model, out):
    return ["segment", photos / "images", "--model", model, "--out", out, "--device", "cpu", "--threads", "1",
            "--batch-size", "1"]


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_killed_segment_resumes_to_the_same_output(sig, photos, tiny_run, tmp_path, killer):
    ref, out = tmp_path / "ref", tmp_path / "seg"
    assert killer.run(_args(photos, tiny_run[1], ref)).returncode == 0
    code = killer.kill(_args(photos, tiny_run[1], out), sig=sig,
                       when=lambda: len(list(tmp_path.glob(".seg.tmp-*/probs/*.npz"))) >= 2)
    assert code == -sig, code
    assert not out.exists()
    r = killer.run(_args(photos, tiny_run[1], out))
    assert r.returncode == 0, r.stderr
    assert killer.leftovers(tmp_path) == []
    for p in sorted((ref / "probs").iterdir()):
        with np.load(p) as a, np.load(out / "probs" / p.name) as b:
            np.testing.assert_array_equal(a["probs"], b["probs"])
    drop = ("seconds",)
    assert {k: v for k, v in read_json(ref / "segments.json").items() if k not in drop} == \
        {k: v for k, v in read_json(out / "segments.json").items() if k not in drop}
    assert (ref / "instances.json").read_text() == (out / "instances.json").read_text()
