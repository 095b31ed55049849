"""Neighbour search for the swarm path: scipy's cKDTree, nearest first."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree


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
    idx = np.asarray(idx, dtype=np.int64).reshape(n, k)
    missing = idx >= n
    is_self = idx == np.arange(n)[:, None]
    # Stable sort pushes self and missing entries behind the real neighbours.
    order = np.argsort(is_self | missing, axis=1, kind="stable")
    idx = np.take_along_axis(idx, order, axis=1)[:, :J]
    bad = np.take_along_axis(is_self | missing, order, axis=1)[:, :J]
    idx[bad] = -1
    return idx
