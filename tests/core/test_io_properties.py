"""Property-based round trips (hypothesis, profile in tests/conftest.py): COLMAP models
and dense arrays (``colmap_io``), COCO RLE masks (``coco``)."""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from heritage3d.core.coco import decode_mask, encode_mask
from heritage3d.core.colmap_io import pinhole_view, read_array, read_views, write_array, write_model


@st.composite
def pinhole_views(draw):
    """1-5 pinhole views: random focal lengths, principal points, sizes and poses."""
    views = []
    for i in range(draw(st.integers(1, 5))):
        w, h = draw(st.integers(8, 4000)), draw(st.integers(8, 4000))
        f = draw(st.floats(10, 5000))
        cx, cy = draw(st.floats(0, w)), draw(st.floats(0, h))
        R = Rotation.from_rotvec(draw(arrays(np.float64, 3, elements=st.floats(-3, 3)))).as_matrix()
        t = draw(arrays(np.float64, 3, elements=st.floats(-100, 100)))
        views.append(pinhole_view(f"view_{i:03d}.jpg", f, f * draw(st.floats(0.9, 1.1)), cx, cy, R, t, w, h))
    return views


@given(pinhole_views())
def test_colmap_model_round_trip(views):
    with tempfile.TemporaryDirectory() as d:
        back = read_views(write_model(Path(d) / "sparse", views))
    assert sorted(back) == [v.name for v in views]
    for v in views:
        b = back[v.name]
        assert (b.width, b.height) == (v.width, v.height)
        np.testing.assert_allclose(b.K, v.K, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(b.R, v.R, atol=1e-9)  # through a quaternion
        np.testing.assert_allclose(b.t, v.t, atol=1e-9)


@given(st.one_of(arrays(np.float32, st.tuples(st.integers(1, 30), st.integers(1, 30))),
                 arrays(np.float32, st.tuples(st.integers(1, 20), st.integers(1, 20), st.integers(1, 4)))))
def test_dense_array_round_trip_is_exact(a):
    with tempfile.TemporaryDirectory() as d:
        b = read_array(write_array(a, Path(d) / "x.geometric.bin"))
    expect = a[..., 0] if a.ndim == 3 and a.shape[2] == 1 else a
    np.testing.assert_array_equal(b, expect)  # NaN and inf included, bit for bit
    assert b.dtype == np.float32 and b.shape == expect.shape


@given(arrays(np.bool_, st.tuples(st.integers(1, 40), st.integers(1, 40))))
def test_coco_rle_round_trip_is_exact(mask):
    rle = encode_mask(mask)
    assert isinstance(rle["counts"], str) and rle["size"] == list(mask.shape)
    np.testing.assert_array_equal(decode_mask(rle, *mask.shape), mask)
    # uncompressed RLE (counts as a list of run lengths, column-major) decodes the same
    np.testing.assert_array_equal(decode_mask({"size": list(mask.shape), "counts": _runs(mask)}, *mask.shape), mask)


def _runs(mask: np.ndarray) -> list[int]:
    """Uncompressed COCO RLE counts: alternating run lengths, zeros first, column-major."""
    flat = mask.ravel(order="F")
    counts, value, n = [], False, 0
    for x in flat:
        if bool(x) == value:
            n += 1
        else:
            counts.append(n)
            value, n = not value, 1
    counts.append(n)
    return counts
