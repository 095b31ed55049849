"""Cost of the touching-shape check (``Scene.touching``) in 2D: the compiled grid kernel
(``solver._obstacle_kernels.polygon_touching``) against the brute-force path it replaced
(``ShapeContacts.ratios`` at zero velocity: a k-d tree of the agents against the shapes'
bounds on every call), on the scene of ``benchmarks/obstacle_cost.py`` (1,000 agents, 1,000
polygon edges). Reports the check alone [us per agent] and the swarm step's with/without
ratio of obstacle_cost.py with either check (timed under the same load, alternately).

Run: ``PYTHONPATH=. python benchmarks/touching_cost.py``; writes
benchmarks/results/touching_cost.json and .md.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from obstacle_cost import scene, time_steps  # noqa: E402

from solver.obstacles import Scene  # noqa: E402

COMPILED = Scene.touching


def brute(self: Scene, P: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Scene.touching as it was: the continuous contact check at zero velocity."""
    hit = np.zeros(len(P), dtype=np.bool_)
    if len(P) == 0 or self.empty:
        return hit
    P = np.ascontiguousarray(P, dtype=float)
    R = np.ascontiguousarray(radius, dtype=float)
    ai, _si, ratio, _end = self.contacts.ratios(P, np.zeros_like(P), 1.0, R, ends=False)
    hit[ai[ratio < 1.0 - 1e-9]] = True
    return hit


def per_agent(f, sc: Scene, P: np.ndarray, R: np.ndarray, calls: int = 300) -> float:
    f(sc, P, R)
    runs = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(calls // 5):
            f(sc, P, R)
        runs.append((time.perf_counter() - t0) / (calls // 5))
    return float(np.median(runs)) * 1e6 / len(P)


def main() -> None:
    squares, P, V, VP = scene(1000, 1000)
    sc = Scene(squares, 2)
    R = np.full(len(P), 0.5)
    assert np.array_equal(COMPILED(sc, P, R), brute(sc, P, R))
    rows = []
    for rnd in range(2):
        for name, f in (("compiled", COMPILED), ("brute force", brute)):
            check = per_agent(f, sc, P, R)
            Scene.touching = f  # type: ignore[method-assign]
            try:
                without, with_ = time_steps(P, V, VP, sc, 100)
            finally:
                Scene.touching = COMPILED  # type: ignore[method-assign]
            rows.append({"round": rnd + 1, "check": name, "us_per_agent_check": check,
                         "us_per_agent_without": without, "us_per_agent_with": with_,
                         "ratio": with_ / without})  # fmt: skip
    out = ROOT / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "touching_cost.json").write_text(json.dumps(rows, indent=1) + "\n")
    lines = ["# Touching-shape check: compiled grid kernel vs the former brute force (2-core AMD "
             "EPYC, shared with other work while measured)", "",
             "`PYTHONPATH=. python benchmarks/touching_cost.py` (1,000 agents, 1,000 polygon "
             "edges: the scene of obstacle_cost.py; the check alone, median of 5 x 60 calls; "
             "the step's ratio as obstacle_cost.py times it, with either check)", "",
             "| round | check | us/agent (check) | step us/agent without | with | ratio |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        lines.append(f"| {r['round']} | {r['check']} | {r['us_per_agent_check']:.3f} | "
                     f"{r['us_per_agent_without']:.2f} | {r['us_per_agent_with']:.2f} | "
                     f"{r['ratio']:.2f} |")  # fmt: skip
    (out / "touching_cost.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
