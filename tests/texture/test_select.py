"""Graph-cut alpha-expansion against brute force; faces no view sees."""
import itertools

import numpy as np

from heritage3d.texture.select import INVISIBLE, alpha_expansion, best_view, energy


def test_alpha_expansion_finds_the_optimum_of_a_small_potts_problem():
    """8 faces in a ring, 3 views with noisy costs: alpha-expansion reaches the brute-force
    optimum (within its factor-2 guarantee; on problems this small it is exact)."""
    rng = np.random.default_rng(3)
    for trial in range(5):
        cost = rng.uniform(0, 1, (8, 3)).astype(np.float32)
        cost[rng.integers(0, 8), rng.integers(0, 3)] = INVISIBLE
        adj = np.array([[i, (i + 1) % 8] for i in range(8)])
        w = rng.uniform(0.5, 1.5, len(adj))
        lab = alpha_expansion(cost, adj, w, 0.4)
        best = min(energy(cost, np.array(x), adj, w, 0.4) for x in itertools.product(range(3), repeat=8))
        e = energy(cost, lab, adj, w, 0.4)
        assert e <= best + 1e-6, (trial, e, best)
        assert e <= energy(cost, best_view(cost), adj, w, 0.4)


def test_unseen_faces_get_no_view():
    cost = np.full((3, 2), INVISIBLE, np.float32)
    cost[0, 1] = 0.2
    lab = alpha_expansion(cost, np.array([[0, 1], [1, 2]]), np.ones(2), 1.0)
    assert lab.tolist() == [1, -1, -1]
