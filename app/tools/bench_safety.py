"""``swarmvo bench safety``: the default avoidance settings against the safety targets.

Every case runs with the *default* avoidance settings: the scenario gives only what
RVO2's examples give (``method``, ``time_horizon``, ``neighbor_distance``,
``max_neighbors``, plus the vehicle limits of the example files); no ``fallback`` and no
``safety_margin``, so the chain and the margin are the library's defaults. Targets: no
collision episode, every agent arriving, minimum separation >= 0.999 of the sum of
radii after t = 0, makespan no worse than RVO2's where it is known.

Writes ``safety.json`` and ``safety.md`` under the output directory; a run with
``--only`` updates those cases in an existing ``safety.json`` and keeps the others.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from app.scenarios.evaluate import run_chunk, summarise
from app.scenarios.format import expand
from app.tools.bench_solvers import machine

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"

#: RVO2's makespan on the same setting [s] (issue 9's measurements of RVO2 2.0.3 / RVO2-3D).
RVO2_MAKESPAN = {"circle-250": 886.75, "sphere-812": 291.4}

#: Settings that are the user's to leave out: the defaults must be safe without them.
SAFETY_KEYS = ("fallback", "safety_margin")

TAU = 10.0
RVO2_AVOIDANCE = {"method": "orca", "time_horizon": TAU, "neighbor_distance": 15.0,
                  "max_neighbors": 10}  # fmt: skip


def _circle(n: int) -> dict[str, Any]:
    # RVO2's Circle setting scaled: radius 200 N / 250, at least 20 m.
    return {
        "name": f"circle-{n}",
        "generator": "circle",
        "params": {
            "agents": n,
            "radius": max(20.0, 200.0 * n / 250.0),
            "agent_radius": 1.5,
            "max_speed": 2.0,
            "preferred_speed": 1.0,
            "dt": 0.25,
            "max_steps": 10000,
        },  # fmt: skip
        "avoidance": dict(RVO2_AVOIDANCE),
    }


def _antipodal(n: int) -> dict[str, Any]:
    # The generator's tight circle (1 m gaps, at least 10 m), small agents.
    return {
        "name": f"antipodal-{n}",
        "generator": "circle",
        "params": {"agents": n, "dt": 0.25, "max_steps": 10000},
        "avoidance": dict(RVO2_AVOIDANCE),
    }


def _example(file: str, name: str, **over: Any) -> dict[str, Any]:
    doc = json.loads((EXAMPLES / file).read_text())
    doc["avoidance"] = {k: v for k, v in doc.get("avoidance", {}).items() if k not in SAFETY_KEYS}
    doc.pop("sweep", None)
    doc.update(over)
    doc["name"] = name
    return doc


def cases(pairs: int = 10000) -> dict[str, Callable[[], dict[str, Any]]]:
    """Case name -> scenario document (a scenario file's content), in run order."""
    out: dict[str, Callable[[], dict[str, Any]]] = {}
    for n in (4, 16, 64, 128, 250, 1000):
        out[f"circle-{n}"] = lambda n=n: _circle(n)  # type: ignore[misc]
    for n in (8, 16, 24, 32):
        out[f"antipodal-{n}"] = lambda n=n: _antipodal(n)  # type: ignore[misc]

    def sphere(i: int, name: str) -> dict[str, Any]:
        doc = _example("rvo2-spheres.json", name)
        case = doc.pop("cases")[i]
        doc["params"] = {**doc["params"], **case.get("params", {})}
        return doc

    out["sphere-100"] = lambda: sphere(1, "sphere-100")
    out["sphere-812"] = lambda: sphere(0, "sphere-812")
    out["crossing-flows"] = lambda: _example("crossing-flows.json", "crossing-flows")
    out["sar-sweep"] = lambda: _example("sar-sweep.json", "sar-sweep")

    def random_pairs() -> dict[str, Any]:
        doc = _example("report-random-pairs.json", "random-pairs", count=pairs)
        doc["avoidance"]["method"] = "orca"
        return doc

    out["random-pairs"] = random_pairs
    return out


def run_case(doc: dict[str, Any], workers: int) -> dict[str, Any]:
    """Simulate every run of one scenario document; its summary plus the wall time."""
    runs = expand(doc)
    t0 = time.perf_counter()
    if workers <= 1 or len(runs) == 1:
        records = run_chunk(runs)
    else:
        size = max(1, math.ceil(len(runs) / (workers * 4)))
        chunks = [runs[i : i + size] for i in range(0, len(runs), size)]
        # spawn, not fork: GNU OpenMP (numba's parallel kernels) is not fork-safe.
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            records = [r for part in pool.map(run_chunk, chunks) for r in part]
    s = summarise(records, runs)
    s["wall_s"] = time.perf_counter() - t0
    # Separation outside initial-overlap episodes (random pairs and the 812-agent Sphere's
    # layout start some pairs overlapping): summarise's min_separation_ratio_apart.
    s["runs_starting_apart"] = sum(1 for r in records if r.get("initial_overlaps") == 0)
    s["steps_max"] = max((r.get("steps", 0) for r in records), default=0)
    return s


def verdict(name: str, s: dict[str, Any]) -> dict[str, Any]:
    """The targets of one case and whether each holds."""
    sep = s.get("min_separation_ratio_apart", s.get("min_separation_ratio"))
    ref = RVO2_MAKESPAN.get(name)
    make = s.get("makespan_s_max")
    checks = {
        "no_collisions": s["collisions"] == 0 and s.get("obstacle_collisions", 0) == 0,
        "all_arrive": s.get("all_reached_rate") in (None, 1.0),
        "separation": sep is None or sep >= 0.999,
    }
    if ref is not None:
        checks["makespan_vs_rvo2"] = make is not None and make <= ref
    return checks


def run(
    out: Path,
    only: list[str] | None = None,
    workers: int = 1,
    pairs: int = 10000,
    echo: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run the cases (all, or ``only``), write safety.json/.md; the results by case."""
    table = cases(pairs)
    names = only if only else list(table)
    unknown = [n for n in names if n not in table]
    if unknown:
        raise ValueError(f"--only: unknown case(s) {unknown}; one of {list(table)}")
    out.mkdir(parents=True, exist_ok=True)
    path = out / "safety.json"
    old = json.loads(path.read_text()) if only and path.exists() else {}
    results: dict[str, Any] = dict(old.get("cases", {}))
    for name in names:
        s = run_case(table[name](), workers)
        s["targets"] = verdict(name, s)
        s["rvo2_makespan_s"] = RVO2_MAKESPAN.get(name)
        results[name] = s
        echo(f"{name}: collisions {s['collisions']}, min separation "
             f"{s['min_separation_ratio']}, all reached {s['all_reached_rate']}, makespan "
             f"{s['makespan_s_max']}, {s['wall_s']:.1f} s")  # fmt: skip
        ordered = {k: results[k] for k in table if k in results}
        doc = {"machine": machine(), "settings": "defaults (no fallback, no safety_margin)",
               "workers": workers, "cases": ordered}  # fmt: skip
        path.write_text(json.dumps(doc, indent=1) + "\n")
        (out / "safety.md").write_text(markdown(doc))
    return results


def _fmt(x: Any, nd: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{nd}f}"
    return str(x)


def markdown(doc: dict[str, Any]) -> str:
    lines = [
        "# Safety with the default settings",
        "",
        "Written by `swarmvo bench safety` (no `fallback`, no `safety_margin` in any case;",
        f"workers {doc['workers']}). Machine: {doc['machine']} (shared: wall times are indicative).",
        "",
        "Min sep: over every pair outside its initial-overlap episode (random pairs and the",
        "812-agent Sphere's layout start some pairs overlapping: those count in",
        "`initial_overlaps`, not as collisions; a later contact of such a pair is one).",
        "",
        "| case | runs | agents | collisions | min sep / (ri+rj) | all arrive | makespan s "
        "| RVO2 makespan s | steps | statuses (optimal/grid/relaxed/stop) | targets | wall s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---|---:|",
    ]
    for name, s in doc["cases"].items():
        st = s.get("status_counts", {})
        counts = "/".join(str(st.get(k, 0)) for k in ("optimal", "grid", "relaxed", "stop"))
        ok = all(s["targets"].values())
        failed = [k for k, v in s["targets"].items() if not v]
        lines.append(
            f"| {name} | {s['runs']} | {s['agents']} | {s['collisions']} "
            f"| {_fmt(s.get('min_separation_ratio_apart', s.get('min_separation_ratio')), 4)} "
            f"| {_fmt(s.get('all_reached_rate'), 3)} "
            f"| {_fmt(s.get('makespan_s_max'), 2)} | {_fmt(s.get('rvo2_makespan_s'), 2)} "
            f"| {s.get('steps_max')} | {counts} | {'met' if ok else 'NOT met: ' + ', '.join(failed)} "
            f"| {s['wall_s']:.1f} |"
        )
    return "\n".join(lines) + "\n"
