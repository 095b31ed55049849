"""Where the hashed grid stops paying against the kd-tree for the neighbour query.

``solver.neighbors.GRID_MAX_OCCUPANCY`` is the mean number of agents per occupied cell
above which :class:`solver.neighbors.SpatialIndex` (and so the simulator's compiled step)
hands a step to scipy's cKDTree. This times both on uniform crowds of ever smaller
extent (cells of 15 m, RVO2's neighbour distance; 10 neighbours; one numba thread):
the grid (build and query, :func:`solver.neighbors.grid_serves` + ``grid_knn``) against
the kd-tree (build and query, the step-by-step path's). Medians of ``--repeats`` calls.

Run: ``PYTHONPATH=. python benchmarks/grid_crossover.py [--repeats 5]``; writes
benchmarks/results/grid_crossover.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from functools import partial
from pathlib import Path

import numba
import numpy as np
from scipy.spatial import cKDTree

from solver.neighbors import GRID_MAX_OCCUPANCY, _compact, grid_buffers, grid_knn, grid_serves

ROOT = Path(__file__).resolve().parents[1]
CELL = 15.0
J = 10


def _median_s(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _by_grid(P: np.ndarray, grid: tuple, idx: np.ndarray, d2: np.ndarray) -> None:
    grid_serves(P, CELL, *grid, np.inf)
    grid_knn(P, *grid, 1.0 / CELL, CELL, idx, d2)


def _by_tree(P: np.ndarray, idx: np.ndarray) -> None:
    _, found = cKDTree(P).query(P, k=J + 1, distance_upper_bound=CELL)
    _compact(np.asarray(found, dtype=np.int64), len(P), idx)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    numba.set_num_threads(1)
    rng = np.random.default_rng(0)
    rows = []
    for dim in (2, 3):
        for n in (800, 4000):
            for side in (120.0, 60.0, 40.0, 30.0, 22.0, 15.0, 7.0):
                P = rng.uniform(0.0, side, (n, dim))
                grid = grid_buffers(n)
                idx = np.empty((n, J), dtype=np.int64)
                d2 = np.empty((n, J))

                by_grid = partial(_by_grid, P, grid, idx, d2)
                by_tree = partial(_by_tree, P, idx)
                by_grid()
                occupancy = n / int(np.count_nonzero(np.diff(grid[2])))
                g, k = _median_s(by_grid, args.repeats), _median_s(by_tree, args.repeats)
                rows.append({"dim": dim, "agents": n, "side_m": side, "occupancy": occupancy,
                             "grid_us": g * 1e6, "kdtree_us": k * 1e6, "ratio": g / k})  # fmt: skip
    out = ROOT / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    date = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    machine = platform.processor() or platform.machine()
    doc = {"date": date, "machine": machine, "cores": os.cpu_count(), "cell_m": CELL,
           "neighbours": J, "threshold": GRID_MAX_OCCUPANCY, "rows": rows}  # fmt: skip
    (out / "grid_crossover.json").write_text(json.dumps(doc, indent=1) + "\n")
    md = [
        "# The hashed grid against the kd-tree, by crowding",
        "",
        f"`PYTHONPATH=. python benchmarks/grid_crossover.py --repeats {args.repeats}`, {date}, "
        f"{machine}, {os.cpu_count()} cores, one numba thread. Uniform crowds, cells of "
        f"{CELL:g} m, {J} neighbours; build and query per call, median of the repeats. The "
        f"grid serves up to {GRID_MAX_OCCUPANCY:g} agents per occupied cell on average "
        "(`solver.neighbors.GRID_MAX_OCCUPANCY`).",
        "",
        "| dim | agents | extent [m] | agents per occupied cell | grid µs | kd-tree µs | grid ÷ kd-tree |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        md.append(f"| {r['dim']} | {r['agents']} | {r['side_m']:g} | {r['occupancy']:.1f} | "
                  f"{r['grid_us']:.0f} | {r['kdtree_us']:.0f} | {r['ratio']:.2f} |")  # fmt: skip
    (out / "grid_crossover.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
