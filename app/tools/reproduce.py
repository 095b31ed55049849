"""``swarmvo reproduce-report``: the source report's experiments, then ours, in one table.

Runs ``examples/report-random-pairs.json`` (10,000 random pairs per method),
``examples/report-circle.json`` (antipodal circles of 2-32 agents, 20 iterations of 1 s,
10 repetitions) and ``examples/step-time.json`` (step time for 2 to 4096 agents), then
writes ``docs/report-reproduction.md``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from app.scenarios.evaluate import evaluate

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
REPORT_PAIRS_SUCCESS = 0.9993  # section 6.3.1: 7 collisions in 10,000 (spawn grazes)


def run(out: Path, doc: Path, pairs: int = 10000, workers: int | None = None) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    started = time.strftime("%Y-%m-%d %H:%M %Z")
    src = json.loads((EXAMPLES / "report-random-pairs.json").read_text())
    src["count"] = pairs
    pairs_file = out / "random-pairs.json"
    pairs_file.write_text(json.dumps(src, indent=1))
    rp = evaluate(pairs_file, out / "random-pairs", workers=workers, force=True, plots=False)
    circ = evaluate(EXAMPLES / "report-circle.json", out / "circle", workers=workers, force=True)
    steps = evaluate(EXAMPLES / "step-time.json", out / "step-time", workers=1, force=True)

    # The report counted a pair that spawned overlapping as a collision; swarmvo counts it
    # as an initial overlap (solver/sim/collisions.py), not a collision.
    from app.scenarios.evaluate import read_records

    records = read_records(out / "random-pairs" / "runs.jsonl")
    by_method: dict[str, list[dict[str, Any]]] = {}
    for r in records:
        by_method.setdefault(r["labels"]["avoidance.method"], []).append(r)

    lines = [
        "# Reproducing the source report, then beating it",
        "",
        f"Produced by `swarmvo reproduce-report --pairs {pairs}` ({started}) on this project's "
        "2-core machine; raw results under `out/reproduce/` (`runs.jsonl`, `summary.json`, plots).",
        "The scenario files are `examples/report-random-pairs.json`, `examples/report-circle.json` "
        "and `examples/step-time.json`. `report` is the re-implementation of the report's "
        "algorithm (`solver/report.py`), `vo` and `orca` the QP methods.",
        "",
        "## 1. Random pairs (report section 6.3.1)",
        "",
        f"{pairs} pairs: positions uniform in ±10 m, velocities uniform in ±5 m/s per axis, kept as "
        "the preferred velocity, 20 iterations of 1 s, radius 0.5 m (a collision is a centre "
        "distance below 1 m). Collisions are checked continuously along each step, not only at "
        "the samples as the report did.",
        "",
        "Every method sees the same 10,000 pairs (common random numbers). Two agents placed "
        "uniformly in a 20 m square start closer than 1 m with probability about π/400 ≈ "
        "0.79 %; the report found 7 such spawn grazes in 10,000 (0.07 %), which suggests its "
        "positions were not drawn quite that way.",
        "",
        "| method | success (collision-free runs, continuous check) | runs with a collision | of which also seen at the samples | spawned overlapping | success as the report counted (samples only, spawn overlaps as failures) |",
        "|---|---:|---:|---:|---:|---:|",
        f"| report's own figure | — | — | 7 | (the 7 were spawn grazes) | {100 * REPORT_PAIRS_SUCCESS:.2f} % |",
    ]
    for m in ("report", "vo", "orca"):
        rs = by_method.get(m, [])
        if not rs:
            continue
        n = len(rs)
        coll = sum(1 for r in rs if r["collisions"] > 0)
        seen = sum(1 for r in rs if r.get("sampled_collisions", 0) > 0)
        spawn = sum(1 for r in rs if r["initial_overlaps"] > 0)
        as_report = sum(
            1 for r in rs if r.get("sampled_collisions", 0) > 0 or r["initial_overlaps"] > 0
        )
        lines.append(
            f"| `{m}` | {100 * (n - coll) / n:.2f} % | {coll} | {seen} | {spawn} | {100 * (n - as_report) / n:.2f} % |"
        )
    lines += [
        "",
        "## 2. Antipodal circle, 2 to 32 agents (report section 6.3.1, Figure 6.20)",
        "",
        "Agents on a circle of radius 10 m, each flying at 1 m/s to the antipodal point, 20 "
        "iterations of 1 s, 10 repetitions (identical, as in the report: the scene is "
        "deterministic). The report gives this only as a falling curve (Figure 6.20), without "
        "numbers in its text; success here is the share of runs without any collision.",
        "",
        "| agents | "
        + " | ".join(f"`{m}` success" for m in ("report", "vo", "orca"))
        + " | "
        + " | ".join(f"`{m}` min separation" for m in ("report", "vo", "orca"))
        + " |",
        "|---:|" + "---:|" * 6,
    ]
    groups = circ.get("groups", [])
    table: dict[int, dict[str, dict[str, Any]]] = {}
    for g in groups:
        table.setdefault(g["labels"]["params.agents"], {})[g["labels"]["avoidance.method"]] = g
    for n_agents in sorted(table):
        row = table[n_agents]
        succ = [
            f"{100 * row[m]['success_rate']:.0f} %" if m in row else "—"
            for m in ("report", "vo", "orca")
        ]
        sep = [
            f"{row[m]['min_separation_ratio']:.2f}" if m in row else "—"
            for m in ("report", "vo", "orca")
        ]
        lines.append(f"| {n_agents} | " + " | ".join(succ) + " | " + " | ".join(sep) + " |")
    lines += [
        "",
        "## 3. Time per iteration (report section 6.3.2, Figure 6.22)",
        "",
        "The report's MATLAB algorithm ran once per ordered pair, n(n-1) calls per iteration, "
        "and its time grew accordingly (Figure 6.22, values not given in its text). Here one "
        "iteration of the whole swarm is one vectorised selection (kd-tree neighbours, at "
        "most 10 per agent). Wall time per step, mean over the run:",
        "",
        "| agents | `report` ms/step (circle, 20 steps) | `orca` ms/step (circle, 20 steps) | `orca` ms/step (circle sweep, 60 steps) | `orca` µs per agent-step |",
        "|---:|---:|---:|---:|---:|",
    ]
    step_groups = {g["labels"]["params.agents"]: g for g in steps.get("groups", [])}
    for n_agents in sorted(set(step_groups) | set(table)):
        rep = table.get(n_agents, {}).get("report")
        orc = table.get(n_agents, {}).get("orca")
        sg = step_groups.get(n_agents)
        lines.append(
            f"| {n_agents} | {rep['step_time_ms']:.3f} |" if rep else f"| {n_agents} | — |"
        )
        lines[-1] += f" {orc['step_time_ms']:.3f} |" if orc else " — |"
        lines[-1] += (
            f" {sg['step_time_ms']:.3f} | {sg['agent_step_us']:.2f} |" if sg else " — | — |"
        )
    lines += [
        "",
        f"Random pairs: {rp['runs']} runs in {rp['wall_s']:.0f} s wall time. "
        f"Circle experiment: {circ['runs']} runs; step-time sweep: {steps['runs']} runs.",
        "",
    ]
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text("\n".join(lines))
    return doc
