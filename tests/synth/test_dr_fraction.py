"""``dr_fraction``: a share of the statues randomised, the others exactly as with randomisation off."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from heritage3d.core.errors import InputError
from heritage3d.synth import SynthConfig, main as synth

OFF = dict(dr_materials=False, dr_lighting=False, dr_backgrounds=False, dr_camera=False, dr_occluders=False)


def _images(out):
    return {p.name: cv2.imread(str(p)) for p in sorted((out / "images").iterdir())}


def test_dr_fraction_zero_is_plain_and_one_is_randomised(tmp_path):
    base = dict(mode="photos", statues=2, views=1, width=64, height=48, seed=11)
    plain = _images(synth(SynthConfig(**base, **OFF), tmp_path / "off"))
    none = _images(synth(SynthConfig(**base, dr_fraction=0.0), tmp_path / "f0"))
    full = _images(synth(SynthConfig(**base, dr_fraction=1.0), tmp_path / "f1"))
    assert none.keys() == plain.keys()
    for name in plain:
        np.testing.assert_array_equal(none[name], plain[name])
    assert any(full[n].shape != plain[n].shape or np.abs(full[n].astype(int) - plain[n]).mean() > 5
               for n in plain)


def test_dr_fraction_out_of_range_is_refused(tmp_path):
    with pytest.raises(InputError, match="dr_fraction must be between 0 and 1"):
        synth(SynthConfig(mode="photos", statues=1, views=1, width=32, height=24, dr_fraction=1.5), tmp_path / "x")
