import json

import numpy as np
import pytest

from heritage3d.capture import FrameSource, MaskSource, choose, score_frames
from heritage3d.capture.select import (FrameScore, grid_cells, isomap, pca, select_best_of_n,
                                       select_nth, tsne)


def _scores(sharp, desc=None):
    n = len(sharp)
    if desc is None:  # frames on a circle in descriptor space
        a = np.linspace(0, 2 * np.pi, n, endpoint=False)
        desc = np.stack([np.cos(a), np.sin(a)], 1)
    return [FrameScore(i, f"f{i}", float(s), (d / np.linalg.norm(d)).astype(np.float32))
            for i, (s, d) in enumerate(zip(sharp, desc))]


def test_nth_is_evenly_spaced():
    assert select_nth(10, 5) == [0, 2, 4, 6, 8]
    assert select_nth(3, 5) == [0, 1, 2]
    assert len(select_nth(300, 60)) == 60


def test_best_of_n_takes_the_sharpest_of_each_run():
    sharp = [1, 5, 2, 9, 3, 4, 8, 1, 2, 7, 6, 3]
    s = _scores(sharp)
    chosen = select_best_of_n(s, 4, np.ones(12, bool), duplicate_ratio=0)
    assert chosen == [1, 3, 6, 9]
    ok = np.ones(12, bool)
    ok[3] = False  # out of frame: the next best of that run
    assert select_best_of_n(s, 4, ok, 0)[1] == 5


def test_best_of_n_drops_near_duplicates():
    desc = np.stack([np.cos(np.linspace(0, 3, 12)), np.sin(np.linspace(0, 3, 12))], 1)
    desc[7] = desc[4] + 1e-4  # camera stood still: the best of run 3 repeats run 2
    s = _scores([1, 5, 2, 9, 3, 4, 2, 8, 2, 7, 6, 3], desc)
    chosen = select_best_of_n(s, 4, np.ones(12, bool), duplicate_ratio=0.3)
    assert 7 in chosen and 4 not in chosen  # the sharper of the two stays


def test_pca_recovers_a_line_and_grid_occupies_count_cells():
    rng = np.random.default_rng(0)
    X = np.outer(np.arange(50.0), rng.normal(size=8)) + rng.normal(0, 1e-3, (50, 8))
    y = pca(X, 1)[:, 0]
    assert abs(np.corrcoef(y, np.arange(50))[0, 1]) > 0.999
    cells = grid_cells(pca(X, 2), 10)
    assert 10 <= len(np.unique(cells)) <= 13


@pytest.mark.parametrize("method", ["tsne", "isomap"])
def test_embedding_keeps_neighbours_of_a_loop(method):
    a = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    rng = np.random.default_rng(1)
    basis = rng.normal(size=(2, 20))
    X = np.stack([np.cos(a), np.sin(a)], 1) @ basis
    Y = tsne(X, 2) if method == "tsne" else isomap(X, 2)
    D = ((Y[:, None] - Y[None]) ** 2).sum(-1)
    np.fill_diagonal(D, np.inf)
    nearest = D.argmin(1)
    ring_gap = np.minimum(np.abs(nearest - np.arange(60)), 60 - np.abs(nearest - np.arange(60)))
    assert np.mean(ring_gap <= 2) > 0.9


@pytest.fixture(scope="module")
def video_scores(small_video):
    return score_frames(FrameSource(small_video / "video.mp4"), MaskSource(small_video / "gt" / "labels"))


def test_scores_rank_blurred_frames_below_their_neighbours(small_video, video_scores):
    truth = json.loads((small_video / "gt" / "frames.json").read_text())["frames"]
    assert len(video_scores) == len(truth) == 40
    s = np.array([f.sharpness for f in video_scores])
    blurred = np.array([t["blurred"] for t in truth])
    assert blurred.sum() == 8
    assert np.median(s[blurred]) < 0.5 * np.median(s[~blurred])


@pytest.mark.parametrize("strategy", ["nth", "best-of-n", "diverse"])
def test_selection_is_deterministic(video_scores, strategy):
    conf = {"count": 12, "strategy": strategy}
    a, _ = choose(video_scores, conf)
    b, _ = choose(video_scores, conf)
    assert a == b and len(a) <= 12


def test_isomap_keeps_a_slow_passage_small():
    """Frames bunched on one stretch of a path (a slow passage) get a stretch of the
    embedding in proportion to its length, not to its number of frames."""
    t = np.r_[np.linspace(0, 1, 40), np.linspace(1, 1.1, 40), np.linspace(1.1, 2, 40)]
    X = np.stack([np.cos(t), np.sin(t), 0.3 * t], 1) @ np.random.default_rng(2).normal(size=(3, 12))
    y = isomap(X, 1, k=6)[:, 0]
    span = lambda s: np.ptp(y[s])
    assert span(slice(40, 80)) < 0.2 * span(slice(0, 40))


@pytest.mark.parametrize("embedding", ["isomap", "tsne", "pca"])
def test_diverse_rejects_blurred_and_out_of_frame(small_video, video_scores, embedding):
    truth = json.loads((small_video / "gt" / "frames.json").read_text())["frames"]
    chosen, info = choose(video_scores, {"count": 12, "strategy": "diverse", "embedding": embedding})
    assert len(chosen) == 12
    assert info["rejected_out_of_frame"] >= 1
    assert not any(truth[i]["out_of_frame"] for i in chosen)
    assert sum(truth[i]["blurred"] for i in chosen) <= 1
