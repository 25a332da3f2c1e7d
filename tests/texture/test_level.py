"""heritage3d.texture.level: seam levelling by per-vertex offsets and per-view gains."""
import numpy as np

from heritage3d.texture.level import level, view_gains


def test_levelling_removes_a_constant_step():
    """Two patches of a strip (views 0 and 1) meeting along a seam; view 1 is 30 levels
    brighter. After levelling, the copies of each seam vertex agree within 1 level and
    the offsets are smooth (each patch is shifted by about half the step)."""
    n = 10  # grid of n x n vertices, faces left of the middle column from view 0
    vid = np.arange(n * n).reshape(n, n)
    faces, labels = [], []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = vid[i, j], vid[i, j + 1], vid[i + 1, j], vid[i + 1, j + 1]
            faces += [[a, b, c], [b, d, c]]
            labels += [int(j >= n // 2)] * 2
    faces, labels = np.array(faces), np.array(labels)
    keys = np.stack([faces.ravel(), np.repeat(labels, 3)], 1)
    u, inv = np.unique(keys, axis=0, return_inverse=True)
    sv, sl, sf = u[:, 0], u[:, 1], inv.reshape(-1, 3)
    colour = np.where(sl[:, None] == 1, 130.0, 100.0) * np.ones((1, 3))
    g = level(sv, sl, sf, colour)
    seam = [k for k in range(len(sv)) if (sv == sv[k]).sum() == 2]
    for k in seam:
        other = [m for m in range(len(sv)) if sv[m] == sv[k] and m != k][0]
        assert abs((colour[k] + g[k] - colour[other] - g[other])[0]) < 1.0
    assert abs(g[sl == 0, 0].mean() - 15) < 8 and abs(g[sl == 1, 0].mean() + 15) < 8
    # copies without a colour (faces no photo sees) take part in no seam pair: marking
    # view 1's copies so leaves view 0's offsets at ~0 instead of pulling them to -100
    g2 = level(sv, sl, sf, np.where(sl[:, None] == 1, 0.0, colour), valid=sl == 0)
    assert np.abs(g2[sl == 0]).max() < 1.0


def test_view_gains_undo_per_photo_exposure():
    """2 000 surface vertices, each seen by two of four photos whose exposure / white
    balance differ by a gain per channel (0.85-1.15), with 5 % texture noise and 3 %
    gross outliers (misaligned samples): the per-view gains come back as the inverse
    gains, up to the common scale, within 1.5 %."""
    rng = np.random.default_rng(0)
    n, views = 2000, 4
    true = np.array([[1.0, 1.0, 1.0], [1.15, 0.9, 1.0], [0.85, 1.1, 1.05], [1.0, 1.0, 0.9]])
    albedo = rng.uniform(40, 200, (n, 3))
    sv = np.repeat(np.arange(n), 2)
    sl = rng.integers(0, views, 2 * n)
    colour = albedo[sv] * true[sl] * np.exp(rng.normal(0, 0.05, (2 * n, 3)))
    bad = rng.random(2 * n) < 0.03
    colour[bad] = rng.uniform(0, 255, (bad.sum(), 3))
    gain = view_gains(sv, sl, colour, views)
    corrected = gain * true  # ~ one common factor for every view and channel
    assert np.abs(corrected / corrected[0] - 1).max() < 0.015, corrected
    # copies marked invalid (no photo colour) do not count
    colour[sl == 3] = 0
    gain2 = view_gains(sv, sl, colour, views, valid=sl != 3)
    assert np.abs(gain2[3] - 1).max() < 1e-3 and np.abs((gain2 * true)[:3] / (gain2 * true)[0] - 1).max() < 0.015
