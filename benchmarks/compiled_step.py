"""Whole runs with the compiled step against the step-by-step path, timed alternately.

The same scenario of ``swarmvo bench swarm`` (Circle-250 by default) is run to arrival
with :func:`solver.sim.engine.simulate` twice per round: once as it comes (each step one
compiled call, :class:`solver.sim.engine.CompiledStep`) and once with
``compiled_step=False`` (index, neighbours, selection, collision check and the rest as
separate calls), for one numba thread and for all of them. Both runs must give the same
steps and statuses (the test suite holds them equal bit for bit); the medians of the
rounds' wall times per agent-step and their ratio are reported.

Run: ``PYTHONPATH=. python benchmarks/compiled_step.py [--scenario circle-250]
[--rounds 5]``; writes benchmarks/results/compiled_step.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numba
import numpy as np

from app.tools.bench_swarm import spec_of
from solver.sim.engine import simulate, warmup

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="circle-250")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    warmup()
    spec = spec_of(args.scenario)
    simulate(spec)  # loads the scenario's kernels
    rows = []
    load = os.getloadavg()[0]
    for threads in sorted({1, numba.config.NUMBA_NUM_THREADS}):
        numba.set_num_threads(threads)
        times: dict[bool, list[float]] = {True: [], False: []}
        outcome: dict[bool, tuple[int, dict[str, int]]] = {}
        for _ in range(args.rounds):
            for compiled in (True, False):
                t0 = time.perf_counter()
                res = simulate(spec, compiled_step=compiled)
                wall = time.perf_counter() - t0
                times[compiled].append(wall / (res.steps * spec.n) * 1e6)
                outcome[compiled] = (res.steps, res.status_counts)
        if outcome[True] != outcome[False]:
            raise SystemExit(f"the two paths differ: {outcome}")
        fast, slow = float(np.median(times[True])), float(np.median(times[False]))
        rows.append({"threads": threads, "compiled_us": fast, "stepwise_us": slow,
                     "ratio": fast / slow, "compiled_runs": times[True],
                     "stepwise_runs": times[False], "steps": outcome[True][0]})  # fmt: skip
    out = ROOT / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    doc = {"scenario": args.scenario, "rounds": args.rounds, "agents": spec.n,
           "machine": platform.processor() or platform.machine(), "cores": os.cpu_count(),
           "load_average_before": load, "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           "rows": rows}  # fmt: skip
    (out / "compiled_step.json").write_text(json.dumps(doc, indent=1) + "\n")
    md = [
        f"# The compiled step against the step-by-step path ({args.scenario}, {spec.n} agents)",
        "",
        f"`PYTHONPATH=. python benchmarks/compiled_step.py --scenario {args.scenario} "
        f"--rounds {args.rounds}`, {doc['date']}, {os.cpu_count()} cores (load average "
        f"{load:.1f} before). Whole runs to arrival, the two paths alternately; wall time "
        "per agent-step, median of the rounds (each round's figure in the JSON file).",
        "",
        "| numba threads | steps | compiled step µs | step by step µs | ratio |",
        "|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        md.append(f"| {r['threads']} | {r['steps']} | {r['compiled_us']:.3f} | "
                  f"{r['stepwise_us']:.3f} | {r['ratio']:.2f}× |")  # fmt: skip
    (out / "compiled_step.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
