"""Property-based tests (hypothesis, profile in tests/conftest.py) of the numeric core of
fusion: the voxel merge and the vote."""
from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from heritage3d.core.colmap_io import pinhole_view
from heritage3d.fuse.config import FuseConfig
from heritage3d.fuse.sources import MaskSource
from heritage3d.fuse.vote import decide, vote
from heritage3d.fuse.voxel import VoxelCloud, _reduce, voxel_keys
from heritage3d.core.geometry import pixels_to_points

VOTE_CONF = {"depth_tolerance": 0.01, "min_cos": 0.1}  # FuseConfig options

coords = st.floats(-2.0, 2.0, allow_nan=False, width=64)


@st.composite
def point_sets(draw, max_points: int = 60, n_views: int = 9):
    """(xyz (N, 3), normals (N, 3), rgb (N, 3) uint8, view index (N,)): N in 0..max_points."""
    n = draw(st.integers(0, max_points))
    xyz = draw(arrays(np.float64, (n, 3), elements=coords))
    nrm = draw(arrays(np.float64, (n, 3), elements=st.floats(-1, 1, allow_nan=False)))
    rgb = draw(arrays(np.uint8, (n, 3)))
    vi = draw(arrays(np.int64, (n,), elements=st.integers(0, n_views - 1)))
    return xyz, nrm, rgb, vi


def _merged(xyz, nrm, rgb, vi, voxel, order=None, split=None, n_views=9):
    """The voxel merge of the rows (in ``order``), added in two chunks at ``split``."""
    order = np.arange(len(xyz)) if order is None else order
    cloud = VoxelCloud(n_views)
    parts = [order] if split is None else [order[:split], order[split:]]
    for sel in parts:
        cloud.add(voxel_keys(xyz[sel], voxel), xyz[sel], nrm[sel], rgb[sel], vi[sel])
        cloud.compact()
    return cloud.keys, cloud.result()


@given(point_sets(), st.floats(0.05, 1.0), st.randoms(use_true_random=False), st.integers(0, 60))
def test_voxel_merge_is_invariant_to_the_order_and_chunking_of_its_input(pts, voxel, rnd, split):
    xyz, nrm, rgb, vi = pts
    order = np.arange(len(xyz))
    rnd.shuffle(order)
    keys_a, a = _merged(xyz, nrm, rgb, vi, voxel)
    keys_b, b = _merged(xyz, nrm, rgb, vi, voxel, order, min(split, len(xyz)))
    np.testing.assert_array_equal(keys_a, keys_b)
    assert len(keys_a) == len(np.unique(voxel_keys(xyz, voxel)))
    for k in ("pixels", "sources", "rgb"):
        np.testing.assert_array_equal(a[k], b[k])
    np.testing.assert_allclose(a["xyz"], b["xyz"], rtol=0, atol=1e-12)  # sums in another order
    assert a["pixels"].sum() == len(xyz)
    # the bit set of a voxel holds exactly the views of its rows
    got = {(int(k), int(v)) for k, bits in zip(keys_a, np.unpackbits(a["sources"], axis=1)) for v in np.flatnonzero(bits)}
    assert got == set(zip(voxel_keys(xyz, voxel).tolist(), vi.tolist()))


def test_voxel_merge_of_nothing_is_empty():
    keys, sums, ors = _reduce(np.zeros(0, np.int64), {"n": np.zeros(0)}, {"src": np.zeros((0, 2), np.uint8)})
    assert len(keys) == 0 and sums["n"].shape == (0,) and ors["src"].shape == (0, 2)
    res = VoxelCloud(12).result()
    assert {k: v.shape for k, v in res.items()} == {"xyz": (0, 3), "normal": (0, 3), "rgb": (0, 3),
                                                    "pixels": (0,), "sources": (0, 2)}


class _Fixed(MaskSource):
    """One view's class probabilities (C, H, W), given."""
    kind = "test"

    def __init__(self, probs):
        self.p = probs

    def probs(self, view, photo=None):
        return self.p


class _View:
    """What vote reads of a ViewData: the view and its depth map."""

    def __init__(self, view, depth):
        self.view, self.depth, self.photo = view, depth, None


@st.composite
def label_views(draw):
    """A pinhole view looking at a plane of random tilt, and its per-pixel class
    probabilities (C=5, H, W): random, or one-hot (hard masks)."""
    w, h = draw(st.integers(4, 16)), draw(st.integers(4, 12))
    tilt = draw(st.floats(-0.3, 0.3))
    rows, cols = np.mgrid[0:h, 0:w]
    depth = (2.0 + tilt * (cols - w / 2) / w).astype(np.float32)
    hard = draw(st.booleans())
    if hard:
        lab = draw(arrays(np.int64, (h, w), elements=st.integers(0, 4)))
        probs = (lab[None] == np.arange(5)[:, None, None]).astype(np.float32)
    else:
        probs = draw(arrays(np.float32, (5, h, w), elements=st.floats(0.0625, 1.0, width=32)))
        probs /= probs.sum(0, keepdims=True)
    view = pinhole_view("v.png", 20.0, 20.0, w / 2, h / 2, np.eye(3), np.zeros(3), w, h)
    return view, depth, probs


@given(label_views(), st.floats(0.05, 0.5))
def test_one_view_alone_reproduces_its_own_labels(data, part_share):
    """Points back-projected from every pixel of one view, voted by that view alone, get
    the class that view's decision gives its own pixel (weights scale all of a point's
    votes alike)."""
    view, depth, probs = data
    rows, cols = np.nonzero(depth > 0)
    xyz = pixels_to_points(rows, cols, depth[rows, cols], view.K, view.R, view.t)
    acc, view_class, view_pick = vote(xyz, np.zeros_like(xyz), [_View(view, depth)], _Fixed(probs), 5,
                                      FuseConfig(**VOTE_CONF, part_share=part_share), 1e-3)
    own = probs[:, rows, cols].T
    np.testing.assert_array_equal(view_class[:, 0], own.argmax(1))
    np.testing.assert_array_equal(view_pick[:, 0], decide(own, part_share))
    np.testing.assert_array_equal(decide(acc, part_share), decide(own, part_share))
    np.testing.assert_allclose(acc, 0.5 * own, rtol=1e-6)  # points without a normal weigh 0.5
