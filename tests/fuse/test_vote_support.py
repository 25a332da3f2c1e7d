"""Supporting views of a point: the views whose own votes, by the fused rule, give its class."""
from types import SimpleNamespace

import numpy as np

from heritage3d.core.colmap_io import pinhole_view
from heritage3d.fuse.config import FuseConfig
from heritage3d.fuse.vote import decide, vote


class Probs:
    """A mask source whose every view has the same class probabilities (C,) at every pixel."""
    has_statue = True

    def __init__(self, per_view):
        self.per_view = per_view

    def probs(self, view, photo=None):
        p = np.asarray(self.per_view[view.name], np.float32)
        return np.broadcast_to(p[:, None, None], (len(p), view.height, view.width)).copy()


def test_a_part_promoted_at_part_share_counts_the_views_that_promote_it():
    """Channels background, body, face. Two views see a 5 x 5 patch of points 2 m away:
    view a gives face 0.4 / body 0.6 (face wins at part_share 0.3 in that view alone),
    view b face 0.25 / body 0.75. The fused votes (face 0.65 of 2.0) promote the points
    to face; each view's argmax is body, but view a's own decision is face: it supports
    the face, b does not."""
    views = [pinhole_view(n, 100, 100, 20, 20, np.eye(3), np.zeros(3), 40, 40) for n in ("a", "b")]
    xy = np.stack(np.meshgrid(np.linspace(-0.1, 0.1, 5), np.linspace(-0.1, 0.1, 5)), -1).reshape(-1, 2)
    pts = np.c_[xy, np.full(len(xy), 2.0)]
    normals = np.tile([0.0, 0.0, -1.0], (len(pts), 1))
    data = [SimpleNamespace(view=v, photo=None, depth=np.full((40, 40), 2.0, np.float32)) for v in views]
    source = Probs({"a": [0, 0.6, 0.4], "b": [0, 0.75, 0.25]})
    cfg = FuseConfig(depth_tolerance=0.01, min_cos=0.1, part_share=0.3)
    acc, view_class, view_pick = vote(pts, normals, data, source, 3, cfg, 0.01)
    assert (decide(acc, 0.3) == 2).all()
    assert (view_class == 1).all()
    assert (view_pick[:, 0] == 2).all() and (view_pick[:, 1] == 1).all()
    # the plain argmax (share 0.5): each view alone says body, as the fused rule does
    _, _, plain = vote(pts, normals, data, source, 3, FuseConfig(depth_tolerance=0.01, min_cos=0.1, part_share=0.5), 0.01)
    assert (plain == 1).all()
