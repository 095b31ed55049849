"""Neighbour search for the swarm path: scipy's cKDTree, nearest first."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ._jit import njit


def find_neighbors(
    positions: NDArray[np.float64],
    neighbor_distance: float,
    max_neighbors: int,
    tree: cKDTree | None = None,
) -> NDArray[np.int64]:
    """Indices (n, max_neighbors) of each agent's nearest others within
    ``neighbor_distance`` [m], nearest first (as RVO2 orders them); -1 pads.

    An agent is never its own neighbour, even where several share a position. ``tree``
    is a cKDTree of ``positions`` already built (the simulator shares one per step).
    """
    n = positions.shape[0]
    J = min(max_neighbors, max(n - 1, 0))
    if J == 0:
        return np.full((n, max(J, 0)), -1, dtype=np.int64)
    if tree is None:
        tree = cKDTree(positions)
    k = J + 1
    dist, idx = tree.query(
        positions,
        k=k,
        distance_upper_bound=neighbor_distance if np.isfinite(neighbor_distance) else np.inf,
    )
    out = np.empty((n, J), dtype=np.int64)
    _compact(np.asarray(idx, dtype=np.int64).reshape(n, k), n, out)
    return out


@njit
def _compact(idx: NDArray[np.int64], n: int, out: NDArray[np.int64]) -> None:
    """Drop each row's own index and the tree's "missing" marker (n), keep the order."""
    rows, k = idx.shape
    J = out.shape[1]
    for i in range(rows):
        c = 0
        for j in range(k):
            m = idx[i, j]
            if m != i and m < n and c < J:
                out[i, c] = m
                c += 1
        for j in range(c, J):
            out[i, j] = -1
