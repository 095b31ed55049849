"""Neighbour search for the swarm path: one spatial index per step, nearest first.

:class:`SpatialIndex` is built once per simulator step and answers both questions a step
asks: each agent's nearest neighbours within ``neighbor_distance`` (the constraint rows)
and every pair within a reach (the continuous collision check in
:mod:`solver.sim.collisions`). It is a compiled uniform grid hashed into a table of
``2 n`` buckets (cells of ``neighbor_distance``, so a neighbour query reads at most the
3^d cells around an agent, and memory does not grow with the extent of the swarm),
queried in parallel over agents with the same answer as one thread; scipy's cKDTree stands in where a grid does
not pay: an infinite or non-positive cell, very crowded cells (cell much larger than the
spacing) or a reach of more than ``GRID_MAX_RINGS`` cells. A query reads only the cells
its reach overlaps (the collision check's few metres: mostly the agent's own cell).

Order: nearest first (as RVO2 orders them), equal distances by index.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ._jit import NUMBA_AVAILABLE, njit, prange

Array = NDArray[np.float64]
Index = NDArray[np.int64]

#: The crowding above which a step goes to the kd-tree, as the agents see it: the mean
#: over agents of the number of agents in their own bucket (a cell, or the few a bucket
#: shares). What a grid query costs grows with it, and in an uneven crowd it is well
#: above the mean per cell. Below it the grid answers faster, the neighbour query and
#: the whole simulator step, which the grid makes one compiled call, on uniform and on
#: Gaussian crowds (``benchmarks/grid_crossover.py``,
#: ``benchmarks/results/grid_crossover.md``).
GRID_MAX_OCCUPANCY = 80.0
#: A reach of more cells than this (per side) goes to the kd-tree.
GRID_MAX_RINGS = 2
#: Below this many agents the grid's fixed cost is not worth it.
GRID_MIN_AGENTS = 16
#: Below this many agents, starting threads costs more than it saves: the neighbour
#: query and the selection of 128 agents take about as long on two threads as on one
#: on this project's 2-core machine, 256 take half as long (docs/performance.md).
PARALLEL_MIN_AGENTS = int(os.environ.get("SWARMVO_PARALLEL_MIN_AGENTS", "128"))

# Spatial-hash multipliers (Teschner et al. 2003); any large odd numbers would do.
_H0 = 73856093
_H1 = 19349663
_H2 = 83492791


@njit(inline="always")
def _bucket(cx, cy, cz, mask):
    return ((cx * _H0) ^ (cy * _H1) ^ (cz * _H2)) & mask


@njit
def build_grid(pos, inv_cell, mask, coords, order, start, spos, scell):
    """Fill the hashed grid: ``coords`` (n, 3) cell coordinates per agent, ``start``
    (T + 1,) bucket offsets into ``order`` (n,), agents of one bucket by index, and in
    that order ``spos`` (n, 3) the positions and ``scell`` (n, 3) the cells (a query
    reads them contiguously). Returns the sum over buckets of their count squared (the
    sum over agents of their own bucket's count: :func:`grid_serves`' crowding)."""
    n, d = pos.shape
    T = mask + 1
    for b in range(T + 1):
        start[b] = 0
    for i in range(n):
        cz = 0
        cx = int(math.floor(pos[i, 0] * inv_cell))
        cy = int(math.floor(pos[i, 1] * inv_cell))
        if d == 3:
            cz = int(math.floor(pos[i, 2] * inv_cell))
        coords[i, 0] = cx
        coords[i, 1] = cy
        coords[i, 2] = cz
        start[_bucket(cx, cy, cz, mask) + 1] += 1
    crowding = 0
    for b in range(T):
        c = start[b + 1]
        crowding += c * c
        start[b + 1] += start[b]
    fill = start[:T].copy()
    for i in range(n):
        b = _bucket(coords[i, 0], coords[i, 1], coords[i, 2], mask)
        q = fill[b]
        order[q] = i
        for a in range(3):
            spos[q, a] = pos[i, a] if a < d else 0.0
            scell[q, a] = coords[i, a]
        fill[b] += 1
    return crowding


@njit
def grid_serves(pos, cell, coords, order, start, spos, scell, mask, max_occupancy):
    """Whether a hashed grid of cells of ``cell`` [m] serves these positions, building it
    into :func:`grid_buffers`' arrays when it can: every cell coordinate an exact integer
    (|p| / cell under 2^40; it also hashes well, and a NaN or an infinity fails) and at
    most ``max_occupancy`` agents in an agent's own bucket, averaged over the agents (a
    crowd goes to the kd-tree; ``GRID_MAX_OCCUPANCY``). The one rule of
    :class:`SpatialIndex` and of the simulator's compiled step."""
    n, d = pos.shape
    for i in range(n):
        for a in range(d):
            if not abs(pos[i, a]) / cell < 2.0**40:
                return False
    crowding = build_grid(pos, 1.0 / cell, mask, coords, order, start, spos, scell)
    return bool(crowding <= max_occupancy * n)


@njit(inline="always")
def cell_box(pos, i, reach, inv_cell):
    """The box of cells that can hold a point within ``reach`` [m] of agent i: its lowest
    cell and its width per axis (widened by a hair: rounding never drops a cell)."""
    d = pos.shape[1]
    e = reach * (1.0 + 1e-9) + 1e-12
    lx = int(math.floor((pos[i, 0] - e) * inv_cell))
    ly = int(math.floor((pos[i, 1] - e) * inv_cell))
    wx = int(math.floor((pos[i, 0] + e) * inv_cell)) - lx + 1
    wy = int(math.floor((pos[i, 1] + e) * inv_cell)) - ly + 1
    lz = 0
    wz = 1
    if d == 3:
        lz = int(math.floor((pos[i, 2] - e) * inv_cell))
        wz = int(math.floor((pos[i, 2] + e) * inv_cell)) - lz + 1
    return lx, ly, lz, wx, wy, wz


@njit(inline="always")
def _cell_gap2(px, py, pz, cx, cy, cz, cell, d):
    """Squared distance from a point to cell (cx, cy, cz) of size ``cell`` [m] (a hair
    short: rounding never skips a cell that holds a nearer point)."""
    g2 = 0.0
    for a in range(d):
        p = px if a == 0 else (py if a == 1 else pz)
        k = cx if a == 0 else (cy if a == 1 else cz)
        lo = k * cell
        gap = max(lo - p, p - (lo + cell), 0.0)
        g2 += gap * gap
    return g2 * (1.0 - 1e-9)


@njit(inline="always")
def in_cell(scell, q, cx, cy, cz):
    """Whether grid slot q holds an agent of cell (cx, cy, cz): a bucket may hold several
    cells, and a cell's agents are visited once, through its own cell only."""
    return scell[q, 0] == cx and scell[q, 1] == cy and scell[q, 2] == cz


@njit(inline="always")
def _knn_cell(i, cx, cy, cz, px, py, pz, order, start, spos, scell, mask, r2, row, rd, c, worst):
    """Agent i's candidates in cell (cx, cy, cz) into its sorted row; (count, worst)."""
    J = row.shape[0]
    b = _bucket(cx, cy, cz, mask)
    for q in range(start[b], start[b + 1]):
        if not in_cell(scell, q, cx, cy, cz):
            continue
        m = order[q]
        dx = spos[q, 0] - px
        dy = spos[q, 1] - py
        dz = spos[q, 2] - pz
        d2 = dx * dx + dy * dy + dz * dz
        if d2 > worst or m == i:
            continue
        if c == J:
            if d2 == worst and m > row[J - 1]:
                continue
            k = J - 1
        elif d2 < r2:
            k = c
            c += 1
        else:
            continue
        # Insertion into the sorted row (J is small: RVO2's default is 10).
        while k > 0 and (rd[k - 1] > d2 or (rd[k - 1] == d2 and row[k - 1] > m)):
            rd[k] = rd[k - 1]
            row[k] = row[k - 1]
            k -= 1
        rd[k] = d2
        row[k] = m
        if c == J:
            worst = rd[J - 1]
    return c, worst


def _grid_knn(pos, coords, order, start, spos, scell, mask, inv_cell, r, out, out_d2):
    """Each agent's nearest others closer than r [m] into ``out`` (n, J), nearest first,
    equal distances by index, -1 pads; ``out_d2`` their squared distances. Agents are
    independent: the same answer on any number of threads. Compiled once per dimension
    (the dimension a constant)."""
    if pos.shape[1] == 2:
        _grid_knn_d(pos, coords, order, start, spos, scell, mask, inv_cell, r, out, out_d2, 2)
    else:
        _grid_knn_d(pos, coords, order, start, spos, scell, mask, inv_cell, r, out, out_d2, 3)


@njit(inline="always")
def _grid_knn_d(pos, coords, order, start, spos, scell, mask, inv_cell, r, out, out_d2, d):
    for t in prange(pos.shape[0]):
        # In bucket order: agents near in the loop are near in memory.
        knn_one(order[t], pos, coords, order, start, spos, scell, mask, inv_cell, r, out,
                out_d2, d)  # fmt: skip


@njit(inline="always")
def knn_one(i, pos, coords, order, start, spos, scell, mask, inv_cell, r, out, out_d2, d):
    """Agent i's row of :func:`grid_knn` (``d`` the dimension, a constant)."""
    J = out.shape[1]
    r2 = r * r
    cell = 1.0 / inv_cell
    row = out[i]
    rd = out_d2[i]
    px = pos[i, 0]
    py = pos[i, 1]
    pz = pos[i, 2] if d == 3 else 0.0
    ox = coords[i, 0]
    oy = coords[i, 1]
    oz = coords[i, 2]
    # The agent's own cell first: in a crowd its row fills there. Cells of the box
    # further than the row's worst (while not full: than r) are skipped.
    c, worst = _knn_cell(i, ox, oy, oz, px, py, pz, order, start, spos, scell, mask, r2, row,
                         rd, 0, r2)  # fmt: skip
    lx, ly, lz, wx, wy, wz = cell_box(pos, i, r, inv_cell)
    for cx in range(lx, lx + wx):
        for cy in range(ly, ly + wy):
            for cz in range(lz, lz + wz):
                if cx == ox and cy == oy and cz == oz:
                    continue
                if _cell_gap2(px, py, pz, cx, cy, cz, cell, d) > worst:
                    continue
                c, worst = _knn_cell(i, cx, cy, cz, px, py, pz, order, start, spos, scell, mask,
                                     r2, row, rd, c, worst)  # fmt: skip
    for k in range(c, J):
        row[k] = -1
        rd[k] = math.inf


@njit
def grid_knn_range(lo, hi, pos, coords, order, start, spos, scell, mask, inv_cell, r, out, out_d2):
    """:func:`grid_knn`'s rows of agents lo..hi - 1 only, in index order (the rows one
    thread of :func:`solver.sim._kernels.swarm_step` goes on to use)."""
    if pos.shape[1] == 2:
        for i in range(lo, hi):
            knn_one(i, pos, coords, order, start, spos, scell, mask, inv_cell, r, out, out_d2, 2)
    else:
        for i in range(lo, hi):
            knn_one(i, pos, coords, order, start, spos, scell, mask, inv_cell, r, out, out_d2, 3)


#: The same kernel on one thread and over all of numba's threads (one answer).
grid_knn = njit(_grid_knn)
grid_knn_parallel = njit(parallel=True)(_grid_knn)


@njit
def _compact(idx, n, out):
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


def parallel_for(n: int) -> bool:
    """Whether a per-agent kernel over n agents runs on all of numba's threads: from
    ``PARALLEL_MIN_AGENTS`` agents up, when more than one thread is allowed
    (``NUMBA_NUM_THREADS`` / :func:`numba.set_num_threads`). Either way, the same answer."""
    return n >= PARALLEL_MIN_AGENTS and NUMBA_AVAILABLE and threads() > 1


def threads() -> int:
    import numba

    return int(numba.get_num_threads())


def grid_buffers(n: int) -> tuple[Any, ...]:
    """The arrays of a hashed grid of n agents, for :func:`build_grid`: cell coordinates
    (n, 3), bucket order (n,), bucket offsets (T + 1,) of ``T`` (at least 2 n, a power of
    two) buckets, positions and cells in bucket order (n, 3), and the hash mask T - 1."""
    T = 1 << max(4, int(2 * n - 1).bit_length())
    return (np.empty((n, 3), dtype=np.int64), np.empty(n, dtype=np.int64),
            np.empty(T + 1, dtype=np.int64), np.empty((n, 3)), np.empty((n, 3), dtype=np.int64),
            T - 1)  # fmt: skip


class SpatialIndex:
    """One index of a step's positions, for neighbours and for close pairs.

    Args:
        positions: (n, d) [m], finite.
        cell: the grid's cell size [m], normally ``neighbor_distance``; an infinite or
            non-positive one (or a swarm that crowds its cells) uses a kd-tree.
    """

    def __init__(self, positions: Array, cell: float) -> None:
        self.positions = np.ascontiguousarray(positions, dtype=np.float64)
        n = self.positions.shape[0]
        self.n = n
        self.dim = self.positions.shape[1]
        self.cell = float(cell)
        self._tree: cKDTree | None = None
        self.grid = False
        if n >= GRID_MIN_AGENTS and math.isfinite(self.cell) and self.cell > 0.0:
            grid = grid_buffers(n)
            self.coords, self.order, self.start, self.spos, self.scell, self.mask = grid
            self.grid = grid_serves(self.positions, self.cell, *grid, GRID_MAX_OCCUPANCY)

    @classmethod
    def of_grid(cls, positions: Array, cell: float, grid: tuple[Any, ...]) -> SpatialIndex:
        """The index of ``positions`` whose grid was built elsewhere (by
        :func:`solver.sim._kernels.swarm_step`, into :func:`grid_buffers`' arrays, which
        this index holds, not copies)."""
        index = cls.__new__(cls)
        index.positions = positions
        index.n, index.dim = positions.shape
        index.cell = float(cell)
        index._tree = None
        index.grid = True
        index.coords, index.order, index.start, index.spos, index.scell, index.mask = grid
        return index

    @property
    def tree(self) -> cKDTree:
        """The kd-tree of the positions (built on first use)."""
        if self._tree is None:
            self._tree = cKDTree(self.positions)
        return self._tree

    def covers(self, reach: float) -> bool:
        """Whether the grid answers queries of ``reach`` [m] (at most ``GRID_MAX_RINGS``
        cells per side); if not, the kd-tree does."""
        return self.grid and math.isfinite(reach) and reach <= GRID_MAX_RINGS * self.cell

    def grid_args(self) -> tuple[Any, ...]:
        """The grid arrays, in the order the compiled queries take them."""
        return (self.coords, self.order, self.start, self.spos, self.scell, self.mask,
                1.0 / self.cell)  # fmt: skip

    def neighbors(self, distance: float, max_neighbors: int) -> Index:
        """Indices (n, J) of each agent's nearest others within ``distance`` [m]
        (strictly), nearest first, -1 padding; J = min(max_neighbors, n - 1)."""
        n = self.n
        J = min(max_neighbors, max(n - 1, 0))
        if J <= 0:
            return np.full((n, 0), -1, dtype=np.int64)
        if self.covers(distance):
            out = np.empty((n, J), dtype=np.int64)
            d2 = np.empty((n, J))
            knn = grid_knn_parallel if parallel_for(n) else grid_knn
            knn(self.positions, *self.grid_args(), distance, out, d2)
            return out
        k = J + 1
        _, idx = self.tree.query(
            self.positions,
            k=k,
            distance_upper_bound=distance if math.isfinite(distance) else np.inf,
        )
        out = np.empty((n, J), dtype=np.int64)
        _compact(np.asarray(idx, dtype=np.int64).reshape(n, k), n, out)
        return out


def find_neighbors(
    positions: Array,
    neighbor_distance: float,
    max_neighbors: int,
    tree: cKDTree | None = None,
    index: SpatialIndex | None = None,
) -> Index:
    """Indices (n, max_neighbors) of each agent's nearest others within
    ``neighbor_distance`` [m], nearest first (as RVO2 orders them); -1 pads.

    An agent is never its own neighbour, even where several share a position. ``index``
    is the step's :class:`SpatialIndex` already built (the simulator shares one per
    step); ``tree`` a cKDTree of ``positions`` already built.
    """
    if index is None:
        index = SpatialIndex(positions, neighbor_distance if tree is None else math.inf)
        if tree is not None:
            index._tree = tree
    return index.neighbors(neighbor_distance, max_neighbors)
