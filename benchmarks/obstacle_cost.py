"""Per-agent cost of one swarm step with polygon obstacles in the scene vs without.

A 2D swarm (1,000 agents in a 400 m x 400 m square, random velocities and preferred
velocities) among E/4 small squares (E polygon edges); the same selection
(:func:`solver.select.select_velocities`) is timed with and without the squares, and the
difference (what the obstacles add per agent) reported with the ratio.

Run: ``PYTHONPATH=. python benchmarks/obstacle_cost.py [--edges 1000 10000] [--repeats R]``;
writes benchmarks/results/obstacle_cost.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from solver.obstacles import Polygon, Scene
from solver.select import select_velocities
from solver.types import Options

ROOT = Path(__file__).resolve().parents[1]


def scene(edges: int, n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    side = 400.0
    centers = rng.uniform(0, side, (edges // 4, 2))
    squares = [Polygon(((c[0] + 1, c[1] - 1), (c[0] + 1, c[1] + 1), (c[0] - 1, c[1] + 1),
                        (c[0] - 1, c[1] - 1))) for c in centers]  # fmt: skip
    P = []
    while len(P) < n:
        p = rng.uniform(0, side, 2)
        if len(centers) == 0 or np.min(np.abs(centers - p).max(axis=1)) > 2.0:
            P.append(p)
    P = np.array(P)
    return squares, P, rng.normal(0, 1, (n, 2)), rng.normal(0, 1.5, (n, 2))


def time_steps(P, V, VP, shapes, repeats: int, rounds: int = 5) -> tuple[float, float]:
    """Time [us per agent] of the step without and with ``shapes``: the two timed
    alternately (a shared machine's load then weighs on both alike), in ``rounds`` rounds
    a moment apart; the median over the rounds of each round's median (a burst of load
    from other work spoils a round, not the figure)."""
    n = len(P)
    opts = Options(time_horizon=5.0, time_step=0.25, neighbor_distance=15.0, max_neighbors=10)
    R, S = np.full(n, 0.5), np.full(n, 2.0)
    for sc in (None, shapes):  # compiled code loaded
        select_velocities(P, V, VP, R, S, options=opts, shapes=sc)
    medians: tuple[list[float], list[float]] = ([], [])
    for _ in range(rounds):
        runs: tuple[list[float], list[float]] = ([], [])
        for _ in range(max(repeats // rounds, 1)):
            for sc, out in ((None, runs[0]), (shapes, runs[1])):
                t0 = time.perf_counter()
                select_velocities(P, V, VP, R, S, options=opts, shapes=sc)
                out.append(time.perf_counter() - t0)
        for m, r in zip(medians, runs, strict=True):
            m.append(float(np.median(r)))
        time.sleep(0.5)
    return float(np.median(medians[0])) * 1e6 / n, float(np.median(medians[1])) * 1e6 / n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--edges", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--agents", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=100)
    a = ap.parse_args()
    load = os.getloadavg()[0]
    rows = []
    for e in a.edges:
        squares, P, V, VP = scene(e, a.agents)
        sc = Scene(squares, 2)
        without, with_ = time_steps(P, V, VP, sc, a.repeats)
        rows.append({"edges": e, "agents": a.agents, "us_per_agent_without": without,
                     "us_per_agent_with": with_, "us_per_agent_added": with_ - without,
                     "ratio": with_ / without})  # fmt: skip
    out = ROOT / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "obstacle_cost.json").write_text(json.dumps(rows, indent=1) + "\n")
    import numba  # the threads the parallel kernels may use (solver/neighbors.py)

    lines = ["# Swarm step cost with polygon obstacles (2-core AMD EPYC, load average "
             f"{load:.1f} before; {numba.get_num_threads()} numba threads; {a.repeats} steps "
             "each, with and without timed alternately, median of 5 rounds' medians)",
             "", "`PYTHONPATH=. python benchmarks/obstacle_cost.py`", "",
             "| edges | agents | us/agent without | us/agent with | us/agent added | ratio |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        lines.append(f"| {r['edges']} | {r['agents']} | {r['us_per_agent_without']:.2f} | "
                     f"{r['us_per_agent_with']:.2f} | {r['us_per_agent_added']:.2f} | "
                     f"{r['ratio']:.2f} |")  # fmt: skip
    (out / "obstacle_cost.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
