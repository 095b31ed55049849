"""The swarm step's compiled selection, piece by piece (µs per agent, median of R calls).

1. On captured states of RVO2's Circle-250 (step 0: spread out; step 700: the crowd at the
   centre): the whole-swarm selection as one compiled call
   (:func:`solver._kernels.select_batch`, arguments prepared), through
   :meth:`solver.select.SwarmSelector.select` (what the simulator calls each step), the
   general path (:func:`solver.select.swarm_batch` then :func:`solver.select.run_chain`)
   and :func:`solver.select.select_velocities`; the neighbour query beside them.
2. One thread against two (the ``parallel=True`` twins) for the selection and the
   neighbour query from 32 to 1,024 agents at one density, with 100 µs of other work
   between calls as in a simulator step: where ``PARALLEL_MIN_AGENTS`` comes from.

Run: ``PYTHONPATH=. python benchmarks/swarm_kernels.py [--repeats R]`` (with nothing
else running); writes benchmarks/results/swarm_kernels.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from datetime import datetime, timezone
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _median_us(fn: Any, repeats: int, gap_s: float = 0.0) -> float:
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
        t1 = time.perf_counter()
        while time.perf_counter() - t1 < gap_s:  # other work of a step, on this thread
            pass
    return float(np.median(ts)) * 1e6


def captured(step: int) -> tuple[Any, Any, Any, Any]:
    """Circle-250's spec and positions, velocities (at rest) and preferred velocities
    after ``step`` steps of a run."""
    import dataclasses

    from app.tools.bench_swarm import spec_of
    from solver.sim.engine import simulate

    spec = spec_of("circle-250")
    if step:
        pos = simulate(dataclasses.replace(spec, max_steps=step), record_frames=step).trajectory[-1]
    else:
        pos = spec.positions.copy()
    g = spec.goals - pos
    norm = np.linalg.norm(g, axis=1, keepdims=True)
    pref = np.where(norm > 1.0, g / np.maximum(norm, 1e-9), g)
    return spec, pos, np.zeros_like(pos), pref


def paths(step: int, repeats: int) -> dict[str, Any]:
    from solver import _kernels as K
    from solver.backends import registry
    from solver.constraints import batch_args
    from solver.neighbors import SpatialIndex
    from solver.select import (
        SwarmSelector,
        _chain_options,
        run_chain,
        select_velocities,
        swarm_args,
        swarm_batch,
    )

    spec, P, V, VP = captured(step)
    n, o = spec.n, spec.options
    R, S, prio, coop = spec.radii, spec.max_speeds, spec.priorities, spec.cooperative
    index = SpatialIndex(P, o.neighbor_distance)
    idx = index.neighbors(o.neighbor_distance, o.max_neighbors)
    none_p, none_r = np.zeros((0, 2)), np.zeros(0)
    args = batch_args(o, **swarm_args(P, V, VP, R, S, prio, coop, idx, none_p, none_r, o))
    out = K.ChainOut(np.empty((n, 2)), np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64),
                     np.empty(n))  # fmt: skip
    opt = _chain_options(o, 2, False)
    none_x = (np.zeros(n + 1, dtype=np.int64), np.empty((0, 3)), 0)  # no shapes' rows
    selector = SwarmSelector(o, 2, R, S, prio, coop, none_p, none_r, False)
    backend = registry.resolve(o.solver)
    fns = {
        "one compiled call": lambda: K.select_batch(*args, *none_x, opt, out, 1, K.SELECT_BLOCK),
        "SwarmSelector.select": lambda: selector.select(P, V, VP, idx),
        "general path (batch + chain)": lambda: run_chain(
            swarm_batch(P, V, VP, R, S, prio, coop, idx, none_p, none_r, o), o, backend),
        "select_velocities": lambda: select_velocities(P, V, VP, R, S, priorities=prio,
                                                       cooperative=coop, options=o,
                                                       neighbors=idx, validate=False),
        "neighbour query": lambda: index.neighbors(o.neighbor_distance, o.max_neighbors),
    }  # fmt: skip
    return {
        "step": step,
        "agents": n,
        "mean_neighbours": float((idx >= 0).sum(axis=1).mean()),
        "us_per_agent": {k: _median_us(f, repeats) / n for k, f in fns.items()},
    }


def crossover(repeats: int) -> list[dict[str, Any]]:
    from solver import _kernels as K
    from solver.constraints import batch_args
    from solver.neighbors import SpatialIndex, find_neighbors, grid_knn, grid_knn_parallel
    from solver.select import _chain_options, swarm_args
    from solver.types import Options

    o = Options(time_step=0.25, neighbor_distance=15.0, max_neighbors=10)
    rng = np.random.default_rng(0)
    rows = []
    for n in (32, 64, 128, 256, 512, 1024):
        side = 5.0 * np.sqrt(n)
        P = rng.uniform(0, side, (n, 2))
        V = rng.normal(0, 1, (n, 2))
        VP = rng.normal(0, 1.5, (n, 2))
        idx = find_neighbors(P, 15.0, 10)
        args = batch_args(o, **swarm_args(P, V, VP, np.full(n, 0.5), np.full(n, 2.0), np.ones(n),
                                          np.ones(n, bool), idx, np.zeros((0, 2)), np.zeros(0),
                                          o))  # fmt: skip
        opt = _chain_options(o, 2, False)
        out = K.ChainOut(np.empty((n, 2)), np.empty(n, dtype=np.int64),
                         np.empty(n, dtype=np.int64), np.empty(n))  # fmt: skip
        block = min(K.SELECT_BLOCK, max(16, -(-n // 4)))  # solver.select's rule for 2 threads
        none_x = (np.zeros(n + 1, dtype=np.int64), np.empty((0, 3)), 0)
        ix = SpatialIndex(P, 15.0)
        nb = np.empty((n, 10), dtype=np.int64)
        d2 = np.empty((n, 10))
        sel = (*args, *none_x, opt, out)
        knn = (ix.positions, *ix.grid_args(), 15.0, nb, d2)
        fns = {
            "select 1 thread": partial(K.select_batch, *sel, 1, K.SELECT_BLOCK),
            "select 2 threads": partial(K.select_batch_parallel, *sel, 2, block),
            "neighbours 1 thread": partial(grid_knn, *knn),
            "neighbours 2 threads": partial(grid_knn_parallel, *knn),
        }
        rows.append({"agents": n, **{k: _median_us(f, repeats, 100e-6) for k, f in fns.items()}})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=300)
    a = ap.parse_args()
    import numba

    from solver.sim.engine import warmup

    warmup()
    load = os.getloadavg()
    threads = numba.get_num_threads()
    numba.set_num_threads(1)  # the paths on one thread; then one thread against two
    result = {
        "command": "PYTHONPATH=. python benchmarks/swarm_kernels.py",
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "load_average_before": load[0],
        "paths": [paths(s, a.repeats) for s in (0, 700)],  # on one thread
        "crossover": (numba.set_num_threads(threads), crossover(a.repeats))[1],
    }
    out = ROOT / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "swarm_kernels.json").write_text(json.dumps(result, indent=2) + "\n")
    md = [f"# Swarm step kernels ({result['machine']}, {result['date']}, load average "
          f"{result['load_average_before']:.1f} before)", "", f"`{result['command']}`", "",
          "Circle-250 states, one thread, µs per agent (median):", ""]  # fmt: skip
    names = list(result["paths"][0]["us_per_agent"])
    md += ["| step | neighbours | " + " | ".join(names) + " |",
           "|---:|---:|" + "---:|" * len(names)]  # fmt: skip
    for p in result["paths"]:
        md.append(f"| {p['step']} | {p['mean_neighbours']:.1f} | "
                  + " | ".join(f"{p['us_per_agent'][k]:.3f}" for k in names) + " |")  # fmt: skip
    cols = [k for k in result["crossover"][0] if k != "agents"]
    md += ["", "One thread against two, µs per call (median; 100 µs of other work between "
           "calls):", "", "| agents | " + " | ".join(cols) + " |", "|---:|" + "---:|" * len(cols)]  # fmt: skip
    for r in result["crossover"]:
        md.append(f"| {r['agents']} | " + " | ".join(f"{r[k]:.1f}" for k in cols) + " |")
    (out / "swarm_kernels.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
