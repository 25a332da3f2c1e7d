"""``bust_fraction``: photos framed on the head and shoulders; the other views unchanged."""
from __future__ import annotations

import json

import numpy as np
import pytest

from heritage3d.core.colmap_io import read_views
from heritage3d.core.errors import InputError
from heritage3d.synth import SynthConfig, main as synth

BASE = dict(mode="photos", statues=3, views=3, width=64, height=48, seed=5, dr_fraction=0.0, surface_points=500)


def _views_and_heads(out):
    scenes = json.loads((out / "gt" / "scene.json").read_text())["scenes"]
    return read_views(out / "gt" / "sparse"), {f"statue{s:04d}": (np.array(r["head"]), r["top"] - r["bottom"])
                                                for s, r in enumerate(scenes)}


def _head_in_view(v, head):
    """(head's image position / image size - 0.5 (x, y), framed span / photo height at the
    head's depth) for ``head`` = (position, span) in metres."""
    (x, span), p = head, v.R @ head[0] + v.t
    return (v.K @ p)[:2] / p[2] / [v.width, v.height] - 0.5, v.K[1, 1] * span / p[2] / v.height


def test_busts_are_framed_on_the_head_and_the_other_views_stay(tmp_path):
    plain, heads = _views_and_heads(synth(SynthConfig(**BASE), tmp_path / "plain"))
    busts, _ = _views_and_heads(synth(SynthConfig(**BASE, bust_fraction=1.0), tmp_path / "busts"))
    half, _ = _views_and_heads(synth(SynthConfig(**BASE, bust_fraction=0.5), tmp_path / "half"))
    for name, v in busts.items():
        offset, size = _head_in_view(v, heads[name[:10]])
        assert np.abs(offset).max() < 0.1  # the head near the middle of the photo
        # a bust frames at most 2 x 0.22 x 1.4 of the span; a whole-statue photo or a
        # close-up at least 2 x 0.35 x 0.9 of it
        assert size > 1.6
        _, plain_size = _head_in_view(plain[name], heads[name[:10]])
        assert plain_size < 1.6
    same = [n for n in plain if np.allclose(half[n].R, plain[n].R) and np.allclose(half[n].t, plain[n].t)]
    assert 0 < len(same) < len(plain)  # half of them busts, the others the very views of before


def test_bust_fraction_out_of_range_is_refused(tmp_path):
    with pytest.raises(InputError, match="bust_fraction must be between 0 and 1"):
        synth(SynthConfig(**{**BASE, "bust_fraction": -0.1}), tmp_path / "x")
