"""Where the hashed grid stops paying against the kd-tree, by crowding.

``solver.neighbors.GRID_MAX_OCCUPANCY`` is the crowding (the agents in an agent's own
bucket, averaged over the agents) above which :class:`solver.neighbors.SpatialIndex`
(and so the simulator's compiled step) hands a step to scipy's cKDTree. Two measures,
cells of 15 m (RVO2's neighbour distance), 10 neighbours, one numba thread:

* the neighbour query alone: the grid (build and query, :func:`solver.neighbors.grid_serves`
  and ``grid_knn``) against the kd-tree (build and query, as the step-by-step path does),
  medians of ``--repeats`` calls, on uniform crowds filling whole cells (2D: 4 x 4 cells,
  3D: 3 x 3 x 3) and on Gaussian crowds (uneven cells: the occupancy an agent sees, the
  mean over agents of its own cell's count, is above the mean per cell);
* whole steps: :func:`solver.sim.engine.simulate` of the same crowds crossing to the
  mirrored positions, ``--steps`` steps, with the grid allowed (the threshold) and not
  (a threshold of 0: every step on the kd-tree, step by step); the contact scan and the
  selection are in it.

Run: ``PYTHONPATH=. python benchmarks/grid_crossover.py [--repeats 5] [--steps 10]``;
writes benchmarks/results/grid_crossover.json and .md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time
from functools import partial
from pathlib import Path

import numba
import numpy as np
from scipy.spatial import cKDTree

import solver.neighbors as nb
import solver.sim.engine as engine
from app.scenarios.format import to_spec
from benchmarks.swarm_kernels import _median_us
from solver.sim.engine import simulate
from solver.sim.generators import circle, sphere

ROOT = Path(__file__).resolve().parents[1]
CELL = 15.0
J = 10
#: The uniform crowds' box: whole cells (4 x 4 in 2D, 3 x 3 x 3 in 3D).
SIDE = {2: 4 * CELL, 3: 3 * CELL}
OCCUPANCY = (16, 32, 48, 64, 96, 128, 192)


def _by_grid(P: np.ndarray, grid: tuple, idx: np.ndarray, d2: np.ndarray) -> None:
    nb.grid_serves(P, CELL, *grid, np.inf)
    nb.grid_knn(P, *grid, 1.0 / CELL, CELL, idx, d2)


def _by_tree(P: np.ndarray, idx: np.ndarray) -> None:
    _, found = cKDTree(P).query(P, k=J + 1, distance_upper_bound=CELL)
    nb._compact(np.asarray(found, dtype=np.int64), len(P), idx)


def _occupancies(P: np.ndarray) -> tuple[float, float]:
    """(mean agents per occupied cell, the mean over agents of their own cell's count)."""
    _, counts = np.unique(np.floor(P / CELL).astype(np.int64), axis=0, return_counts=True)
    return len(P) / len(counts), float((counts.astype(float) ** 2).sum() / len(P))


def _step_us(P: np.ndarray, steps: int, threshold: float) -> float:
    """Wall µs per step of a crowd crossing to its mirrored positions."""
    n, dim = P.shape
    made = circle(agents=n, max_steps=steps) if dim == 2 else sphere(agents=n, max_steps=steps)
    spec = to_spec(made)
    centre = P.mean(axis=0)
    spec = dataclasses.replace(spec, positions=P, goals=2 * centre - P, velocities=np.zeros_like(P),
                               stop_when_arrived=False)  # fmt: skip
    saved = nb.GRID_MAX_OCCUPANCY, engine.GRID_MAX_OCCUPANCY
    nb.GRID_MAX_OCCUPANCY = engine.GRID_MAX_OCCUPANCY = threshold
    try:
        simulate(dataclasses.replace(spec, max_steps=1))  # loads the kernels
        t0 = time.perf_counter()
        res = simulate(spec)
        return (time.perf_counter() - t0) / res.steps * 1e6
    finally:
        nb.GRID_MAX_OCCUPANCY, engine.GRID_MAX_OCCUPANCY = saved


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=10)
    args = ap.parse_args()
    numba.set_num_threads(1)
    rng = np.random.default_rng(0)
    crowds = []
    for dim in (2, 3):
        cells = round((SIDE[dim] / CELL) ** dim)
        for occ in OCCUPANCY:
            crowds.append(("uniform", rng.uniform(0.0, SIDE[dim], (occ * cells, dim))))
        for n, sigma in ((800, 25.0), (800, 12.0), (800, 6.0), (3000, 25.0), (3000, 12.0)):
            crowds.append(("gaussian", rng.normal(0.0, sigma, (n, dim)) + 0.37 * CELL))
    rows = []
    for kind, P in crowds:
        n, dim = P.shape
        grid = nb.grid_buffers(n)
        idx = np.empty((n, J), dtype=np.int64)
        d2 = np.empty((n, J))
        g = _median_us(partial(_by_grid, P, grid, idx, d2), args.repeats)
        k = _median_us(partial(_by_tree, P, idx), args.repeats)
        mean, seen = _occupancies(P)
        step_grid = _step_us(P, args.steps, np.inf)
        step_tree = _step_us(P, args.steps, 0.0)
        rows.append({"dim": dim, "crowd": kind, "agents": n, "occupancy": mean, "seen": seen,
                     "grid_us": g, "kdtree_us": k, "ratio": g / k,
                     "step_grid_us": step_grid, "step_kdtree_us": step_tree,
                     "step_ratio": step_grid / step_tree})  # fmt: skip
        print(rows[-1])
    out = ROOT / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    date = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    machine = platform.processor() or platform.machine()
    doc = {"date": date, "machine": machine, "cores": os.cpu_count(), "cell_m": CELL,
           "neighbours": J, "steps": args.steps, "threshold": nb.GRID_MAX_OCCUPANCY,
           "rows": rows}  # fmt: skip
    (out / "grid_crossover.json").write_text(json.dumps(doc, indent=1) + "\n")
    md = [
        "# The hashed grid against the kd-tree, by crowding",
        "",
        f"`PYTHONPATH=. python benchmarks/grid_crossover.py --repeats {args.repeats} --steps "
        f"{args.steps}`, {date}, {machine}, {os.cpu_count()} cores, one numba thread. Cells "
        f"of {CELL:g} m, {J} neighbours. Query: build and query per call, median of the "
        f"repeats. Step: wall time per step of `simulate` over {args.steps} steps of the "
        "crowd crossing to its mirrored positions, the grid allowed against every step on "
        "the kd-tree. Occupancy: agents per occupied cell, the mean over cells and the one "
        "an agent sees (its own cell's count, averaged over agents). The grid serves while "
        f"the agents see at most {nb.GRID_MAX_OCCUPANCY:g} in their own bucket, on average "
        "(`solver.neighbors.GRID_MAX_OCCUPANCY`; a bucket is a cell, or the few cells it "
        "shares).",
        "",
        "| dim | crowd | agents | occupancy (mean / seen) | query: grid µs | kd-tree µs | "
        "grid ÷ kd-tree | step: grid µs | kd-tree µs | grid ÷ kd-tree |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        md.append(f"| {r['dim']} | {r['crowd']} | {r['agents']} | {r['occupancy']:.1f} / "
                  f"{r['seen']:.1f} | {r['grid_us']:.0f} | {r['kdtree_us']:.0f} | "
                  f"{r['ratio']:.2f} | {r['step_grid_us']:.0f} | {r['step_kdtree_us']:.0f} | "
                  f"{r['step_ratio']:.2f} |")  # fmt: skip
    (out / "grid_crossover.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
