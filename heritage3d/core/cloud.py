"""Point-cloud helpers shared by fusion, the part index and the anatomy stage."""
from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree


def popcount(bits: np.ndarray) -> np.ndarray:
    """(N, B) uint8 bit sets -> (N,) number of set bits."""
    return np.unpackbits(bits, axis=1).sum(1)


def components(xyz: np.ndarray, radius: float) -> np.ndarray:
    """(N,) component index of points (N, 3) linked when closer than `radius` (scene
    units), numbered by decreasing size; the one connectivity rule of part instances
    and of 3D sides."""
    if len(xyz) == 0:
        return np.zeros(0, np.int64)
    pairs = cKDTree(xyz).query_pairs(radius, output_type="ndarray")
    g = sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(xyz),) * 2)
    _, comp = connected_components(g, directed=False)
    order = np.argsort(-np.bincount(comp), kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[comp]
