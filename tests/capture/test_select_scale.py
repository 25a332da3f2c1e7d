"""Frame selection scales: 20 000 frames (a 10-minute video at 30 fps is 18 000) in
O(n k) memory, never an (n, n) matrix (20 000^2 float64 = 3.2 GB)."""
from __future__ import annotations

import time
import tracemalloc

import numpy as np
import pytest

from heritage3d.capture.select import THUMB, FrameScore, select_diverse, tsne
from heritage3d.core.errors import InputError

N = 20_000
LIMIT_MB = 500


def _video_scores(n: int, seed: int = 0) -> list[FrameScore]:
    """Descriptors (THUMB^2 = 1024 dims, unit norm, float32 like score_frame's) of a
    camera moving slowly along a smooth path, every 50th frame blurred (low sharpness)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n)
    basis = rng.normal(size=(8, THUMB * THUMB)).astype(np.float32)
    path = np.stack([np.cos(2 * np.pi * f * t + p) for f, p in zip(range(1, 9), rng.uniform(0, 6, 8))], 1)
    desc = (path.astype(np.float32) @ basis) + 0.05 * rng.normal(size=(n, THUMB * THUMB)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    sharp = rng.uniform(80, 120, n)
    sharp[::50] = 5.0
    return [FrameScore(i, f"f{i:05d}.jpg", float(sharp[i]), desc[i]) for i in range(n)]


@pytest.mark.slow  # two brute-force 20 000 x 20 000 neighbour searches: minutes on 2 cores
@pytest.mark.parametrize("method", ["isomap", "pca"])
def test_diverse_selection_of_20000_frames_stays_under_500_mb(method):
    scores = _video_scores(N)
    tracemalloc.start()  # numpy reports its buffers to tracemalloc
    try:
        t = time.perf_counter()
        chosen, Y = select_diverse(scores, 100, np.ones(N, bool), method=method)
        seconds = time.perf_counter() - t
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    peak_mb = peak / 2 ** 20
    print(f"{method}: {N} frames, peak {peak_mb:.0f} MB traced, {seconds:.1f} s")
    assert peak_mb < LIMIT_MB, f"{method}: peak {peak_mb:.0f} MB for {N} frames"
    assert 80 <= len(chosen) <= 100 and len(set(chosen)) == len(chosen)
    blurred = np.arange(N) % 50 == 0
    assert Y.shape == (N, 2) and np.isfinite(Y[~blurred]).all()
    assert np.isnan(Y[blurred]).all()  # the blurred frames are not eligible, so not embedded
    if method == "isomap":  # the path is covered: no stretch of over 5 % of the video without
        gaps = np.diff([0, *sorted(chosen), N - 1])  # a chosen frame (uniform spacing: 1 %)
        assert gaps.max() < 0.05 * N, gaps.max()


def test_exact_tsne_refuses_what_it_cannot_hold():
    with pytest.raises(InputError, match="tsne is exact and O\\(n\\^2\\): 2001 frames"):
        tsne(np.zeros((2001, 4)), 2)
