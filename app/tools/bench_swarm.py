"""``swarmvo bench swarm``: whole runs of RVO2's examples, against RVO2 itself.

Circle-250, Circle-1000 (2D) and Sphere-812 (3D) run from start to arrival with the
settings of ``examples/rvo2-circle-250.json`` and ``examples/rvo2-spheres.json`` and the
continuous collision check on; the 2D scenes also run through the ``pyrvo`` wheel (RVO2
2.0.3: the same agents, goals, radius, speed, neighbour distance, neighbour count, time
horizon and step, RVO2's example loop with its 1e-4 m/s perturbation), in the same
process, timing its ``do_step`` alone. Each measurement is a child process pinned to its
cores (``os.sched_setaffinity``) with numba limited to as many threads: one core, then
both. Figures per agent-step [µs]: CPU time (what a shared machine disturbs least) and
wall time, and a phase-by-phase breakdown (the step's wall-time shares applied to its CPU
time). Also: the cost per agent-step from 250 to 16,000 agents at one density, a step
in which 10 % of the agents need a fallback against one in which none does, and one
agent's local solve with 10 neighbours (the gateway's cycle).

Writes ``swarm.json`` and ``swarm.md`` under the output directory.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
#: name -> (example file, case index, parameter overrides)
SCENARIOS: dict[str, tuple[str, int, dict[str, Any]]] = {
    "circle-250": ("rvo2-circle-250.json", 0, {}),
    "circle-1000": ("rvo2-circle-250.json", 0, {"agents": 1000}),
    "sphere-812": ("rvo2-spheres.json", 0, {}),
}
SCALE_SIZES = (250, 1000, 4000, 16000)
SCALE_STEPS = 40
#: Seconds a child may take before the benchmark gives up on it.
CHILD_TIMEOUT_S = 900.0
#: Raspberry Pi 4 (Cortex-A72, 1.5 GHz) single-thread time / this machine's, for the
#: gateway figure: see docs/performance.md for where the ratio comes from.
PI4_RATIO = 4.0


def spec_of(name: str, max_steps: int | None = None) -> Any:
    """The simulator spec of a named scenario (optionally with fewer steps)."""
    from app.scenarios.format import expand, to_spec

    fname, case, params = SCENARIOS[name]
    path = EXAMPLES / fname
    if not path.exists():
        raise FileNotFoundError(f"{path}: the benchmark needs the repository's examples/")
    doc = json.loads(path.read_text())
    if params:
        doc = dict(doc, params=dict(doc.get("params", {}), **params))
    spec = to_spec(expand(doc)[case][2])
    return dataclasses.replace(spec, max_steps=max_steps) if max_steps else spec


def _per(total_s: float, agent_steps: int) -> float:
    return total_s / max(agent_steps, 1) * 1e6


def measure_swarmvo(name: str, max_steps: int | None) -> dict[str, Any]:
    from solver.sim.engine import simulate, warmup

    warmup()
    spec = spec_of(name, max_steps)
    c0, t0 = time.process_time(), time.perf_counter()
    res = simulate(spec)
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    m = res.metrics()
    agent_steps = m["steps"] * spec.n
    phases = res.extra["phase_s"]
    timed = sum(phases.values()) or 1.0
    return {
        "agents": spec.n, "dim": spec.dim, "steps": m["steps"], "all_reached": m["all_reached"],
        "collisions": m["collisions"], "status_counts": m["status_counts"],
        "cpu_us": _per(cpu, agent_steps), "wall_us": _per(wall, agent_steps),
        "step_p50_us": m["step_time_ms_p50"] * 1e3 / spec.n,
        "phases_us": {k: _per(cpu * v / timed, agent_steps) for k, v in phases.items()},
    }  # fmt: skip


def measure_pyrvo(name: str, max_steps: int | None) -> dict[str, Any] | None:
    """RVO2's Circle example loop through pyrvo on the same agents; None for 3D."""
    spec = spec_of(name, max_steps)
    if spec.dim != 2:
        return None
    import pyrvo

    o = spec.options
    sim = pyrvo.RVOSimulator()
    sim.set_time_step(spec.dt)
    r = float(spec.radii[0])
    sim.set_agent_defaults(o.neighbor_distance, o.max_neighbors, o.time_horizon,
                           o.obstacle_tau, r, float(spec.max_speeds[0]))  # fmt: skip
    for p in spec.positions:
        sim.add_agent((float(p[0]), float(p[1])))
    goals = [(float(g[0]), float(g[1])) for g in spec.goals]
    n = len(goals)
    rng = np.random.default_rng(spec.seed)
    step_cpu = step_wall = 0.0
    c_all, t_all = time.process_time(), time.perf_counter()
    steps = 0
    reached = False
    for _ in range(spec.max_steps):
        # RVO2's examples/Circle.cc: setPreferredVelocities, then doStep, until reachedGoal.
        far = False
        for i, (gx, gy) in enumerate(goals):
            px, py = sim.get_agent_position(i).to_tuple()
            dx, dy = gx - px, gy - py
            d2 = dx * dx + dy * dy
            if d2 > r * r:
                far = True
            if d2 > 1.0:
                s = 1.0 / math.sqrt(d2)
                dx, dy = dx * s, dy * s
            a, dist = rng.uniform(0.0, 2.0 * math.pi), rng.uniform(0.0, 1e-4)
            sim.set_agent_pref_velocity(i, (dx + dist * math.cos(a), dy + dist * math.sin(a)))
        if not far:
            reached = True
            break
        c, t = time.process_time(), time.perf_counter()
        sim.do_step()
        step_cpu += time.process_time() - c
        step_wall += time.perf_counter() - t
        steps += 1
    loop_cpu = time.process_time() - c_all
    loop_wall = time.perf_counter() - t_all
    agent_steps = steps * n
    return {
        "agents": n, "steps": steps, "all_reached": reached,
        "do_step_cpu_us": _per(step_cpu, agent_steps), "do_step_wall_us": _per(step_wall, agent_steps),
        "loop_cpu_us": _per(loop_cpu, agent_steps), "loop_wall_us": _per(loop_wall, agent_steps),
    }  # fmt: skip


def lattice(n: int, dim: int, spacing: float = 5.0, seed: int = 3) -> tuple[np.ndarray, ...]:
    """A jittered lattice of ``spacing`` [m]: positions, unit headings, radii, speeds."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(n ** (1 / dim)))
    axes = [np.arange(side)] * dim
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim)[:n] * spacing
    P = g + rng.uniform(-1, 1, g.shape)
    VP = rng.normal(size=(n, dim))
    VP /= np.linalg.norm(VP, axis=1, keepdims=True)
    return P, VP, np.full(n, 1.0), np.full(n, 2.0)


def measure_scaling() -> list[dict[str, Any]]:
    """The same density (5 m lattice, 30 m legs in random directions) from 250 agents up."""
    from solver import Options
    from solver.sim.engine import SwarmSpec, simulate, warmup

    warmup()
    rows = []
    for n in SCALE_SIZES:
        P, VP, R, S = lattice(n, 2)
        spec = SwarmSpec(
            dt=0.25, max_steps=SCALE_STEPS, positions=P, goals=P + 30.0 * VP,
            velocities=np.zeros_like(P), preferred_velocities=np.zeros_like(P), radii=R,
            max_speeds=S, preferred_speeds=np.ones(n), priorities=np.ones(n),
            cooperative=np.ones(n, dtype=bool), goal_tolerance=R.copy(),
            obstacles=np.zeros((0, 2)), obstacle_radii=np.zeros(0),
            options=Options(time_horizon=10.0, time_step=0.25, neighbor_distance=15.0,
                            max_neighbors=10),
            right_hand_bias=0.1,
        )  # fmt: skip
        c0 = time.process_time()
        res = simulate(spec)
        cpu = time.process_time() - c0
        timed = sum(res.extra["phase_s"].values()) or 1.0
        agent_steps = res.steps * n
        rows.append({
            "agents": n, "steps": res.steps, "cpu_us": _per(cpu, agent_steps),
            "phases_us": {k: _per(cpu * v / timed, agent_steps) for k, v in res.extra["phase_s"].items()},
            "status_counts": res.status_counts,
        })  # fmt: skip
    return rows


def _cpu_per_call(fn: Any, min_s: float = 0.5) -> float:
    fn()
    calls, c0 = 0, time.process_time()
    while time.process_time() - c0 < min_s:
        fn()
        calls += 1
    return (time.process_time() - c0) / calls


def measure_fallback(n: int = 1000) -> dict[str, Any]:
    """One swarm selection with no fallback, and with 10 % of the agents cornered: pairs
    (every twentieth agent and the next) closing head-on faster than both can turn away,
    so that their QPs are infeasible."""
    from solver import Options, select_velocities
    from solver.option_table import DEFAULT_FALLBACK
    from solver.select import warmup

    warmup()
    P, VP, R, S = lattice(n, 2, spacing=6.0)
    V = VP * 0.5
    out: dict[str, Any] = {"agents": n}
    cornered = np.arange(0, n - 1, 20)
    for label, fallback in (("default", DEFAULT_FALLBACK), ("relaxed", ("relaxed",))):
        opts = Options(time_horizon=5.0, time_step=0.25, neighbor_distance=15.0,
                       max_neighbors=10, fallback=fallback)  # fmt: skip
        for case in ("clean", "10pct"):
            Vc = V.copy()
            Pc = P.copy()
            if case == "10pct":
                # Each pair: the next agent moved 2.2 m ahead of the first, both at 3 m/s
                # towards each other (max speed 2): no velocity meets their constraint.
                Pc[cornered + 1] = Pc[cornered] + VP[cornered] * 2.2
                Vc[cornered] = VP[cornered] * 3.0
                Vc[cornered + 1] = -VP[cornered] * 3.0
            sel = select_velocities(Pc, Vc, VP, R, S, options=opts)
            t = _cpu_per_call(
                lambda Pc=Pc, Vc=Vc, opts=opts: select_velocities(Pc, Vc, VP, R, S, options=opts)
            )  # noqa: E501
            out[f"{label}_{case}"] = {
                "step_us_per_agent": t * 1e6 / n,
                "status_counts": sel.status_counts(),
            }
        out[f"{label}_ratio"] = out[f"{label}_10pct"]["step_us_per_agent"] / out[f"{label}_clean"]["step_us_per_agent"]  # fmt: skip
    return out


def measure_local_solve() -> dict[str, Any]:
    """One agent, 10 neighbours, through select_velocity (the gateway's local solve)."""
    from solver import Agent, Neighbor, Options, select_velocity
    from solver.select import warmup

    warmup()
    rng = np.random.default_rng(5)
    out = {}
    for dim in (2, 3):
        z = (0.0,) * dim
        agent = Agent(z, (1.0,) + z[1:], (1.0,) + z[1:], 0.5, 2.0)
        nbs = []
        for _ in range(10):
            p = rng.normal(size=dim)
            p *= rng.uniform(2.0, 8.0) / np.linalg.norm(p)
            nbs.append(Neighbor(tuple(p), tuple(rng.normal(size=dim) * 0.5), 0.5))
        opts = Options()
        t = _cpu_per_call(lambda a=agent, b=nbs, o=opts: select_velocity(a, b, options=o))
        out[f"{dim}d_us"] = t * 1e6
        out[f"{dim}d_pi4_us"] = t * 1e6 * PI4_RATIO
    return out


def child(task: dict[str, Any]) -> dict[str, Any]:
    """One measurement in this (pinned) process."""
    kind = task["kind"]
    if kind == "scenario":
        name, steps = task["name"], task.get("max_steps")
        return {"swarmvo": measure_swarmvo(name, steps), "pyrvo": measure_pyrvo(name, steps)}
    if kind == "scaling":
        return {"rows": measure_scaling()}
    if kind == "fallback":
        return measure_fallback()
    if kind == "local":
        return measure_local_solve()
    raise ValueError(f"kind: unknown measurement {kind!r}")


def _spawn(task: dict[str, Any], cores: list[int]) -> dict[str, Any]:
    # The default settings otherwise: on two cores the per-agent kernels go parallel from
    # solver.neighbors.PARALLEL_MIN_AGENTS agents, as they would for a user.
    env = dict(os.environ, NUMBA_NUM_THREADS=str(len(cores)))
    env.pop("SWARMVO_PARALLEL_MIN_AGENTS", None)
    code = (
        "import json, os, sys\n"
        f"os.sched_setaffinity(0, {set(cores)!r})\n"
        "from app.tools.bench_swarm import child\n"
        "print(json.dumps(child(json.loads(sys.argv[1]))))\n"
    )
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    p = subprocess.run([sys.executable, "-c", code, json.dumps(task)], capture_output=True,
                       text=True, env=env, timeout=CHILD_TIMEOUT_S, cwd=root)  # fmt: skip
    if p.returncode != 0:
        tail = (p.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"benchmark child {task} failed: {tail}")
    return dict(json.loads(p.stdout.strip().splitlines()[-1]))


def run(
    out: Path,
    scenarios: tuple[str, ...] = tuple(SCENARIOS),
    max_steps: int | None = None,
    both_cores: bool = True,
    extras: bool = True,
) -> dict[str, Any]:
    from rich.console import Console
    from rich.table import Table

    from app.tools.bench_solvers import machine

    for s in scenarios:
        if s not in SCENARIOS:
            raise ValueError(f"scenarios: unknown {s!r} (known: {', '.join(SCENARIOS)})")
    avail = sorted(os.sched_getaffinity(0))
    modes = [("1 core", avail[-1:])]
    if both_cores and len(avail) >= 2:
        modes.append((f"{len(avail[-2:])} cores", avail[-2:]))
    load_before = os.getloadavg()
    rows = []
    for s in scenarios:
        for label, cores in modes:
            r = _spawn({"kind": "scenario", "name": s, "max_steps": max_steps}, cores)
            sv, rv = r["swarmvo"], r["pyrvo"]
            row = {"scenario": s, "cores": label, **{f"swarmvo_{k}": v for k, v in sv.items()}}
            if rv is not None:
                row.update({f"pyrvo_{k}": v for k, v in rv.items()})
                row["ratio_cpu"] = sv["cpu_us"] / rv["do_step_cpu_us"]
                row["ratio_wall"] = sv["wall_us"] / rv["do_step_wall_us"]
            rows.append(row)
    one = avail[-1:]
    extra: dict[str, Any] = {}
    if extras:
        extra["scaling"] = _spawn({"kind": "scaling"}, one)["rows"]
        extra["fallback"] = _spawn({"kind": "fallback"}, one)
        extra["local_solve"] = _spawn({"kind": "local"}, one)
    cmd = "swarmvo bench swarm" + (f" --max-steps {max_steps}" if max_steps else "")
    result = {
        "command": cmd, "machine": machine(), "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "load_average_before": load_before, "load_average_after": os.getloadavg(),
        "pi4_ratio": PI4_RATIO, "rows": rows, **extra,
    }  # fmt: skip
    _print(Console(), Table, result)
    out.mkdir(parents=True, exist_ok=True)
    (out / "swarm.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "swarm.md").write_text(markdown(result))
    return result


def _f(x: Any, nd: int = 2) -> str:
    return "—" if x is None else f"{x:.{nd}f}"


def _print(console: Any, Table: Any, result: dict[str, Any]) -> None:
    t = Table(title="whole runs, µs per agent-step (CPU time; wall in brackets)")
    for col in ("scenario", "cores", "steps", "swarmvo", "pyrvo do_step", "ratio", "collisions"):
        t.add_column(col, justify="right")
    for r in result["rows"]:
        t.add_row(r["scenario"], r["cores"], str(r["swarmvo_steps"]),
                  f"{r['swarmvo_cpu_us']:.2f} ({r['swarmvo_wall_us']:.2f})",
                  f"{_f(r.get('pyrvo_do_step_cpu_us'))} ({_f(r.get('pyrvo_do_step_wall_us'))})",
                  f"{_f(r.get('ratio_cpu'))}× ({_f(r.get('ratio_wall'))}×)",
                  str(r["swarmvo_collisions"]))  # fmt: skip
    console.print(t)
    p = Table(title="phases, µs per agent-step (CPU)")
    names = list(result["rows"][0]["swarmvo_phases_us"]) if result["rows"] else []
    for col in ("scenario", "cores", *names):
        p.add_column(col, justify="right")
    for r in result["rows"]:
        p.add_row(r["scenario"], r["cores"], *(f"{r['swarmvo_phases_us'][k]:.2f}" for k in names))
    console.print(p)
    if "scaling" in result:
        s = Table(title=f"same density, {SCALE_STEPS} steps, 1 core: µs per agent-step (CPU)")
        for col in ("agents", "total", *names):
            s.add_column(col, justify="right")
        for r in result["scaling"]:
            s.add_row(
                str(r["agents"]), f"{r['cpu_us']:.2f}", *(f"{r['phases_us'][k]:.2f}" for k in names)
            )
        console.print(s)
        fb = result["fallback"]
        console.print(
            f"fallback (10 % of {fb['agents']} agents cornered / none): default chain "
            f"{fb['default_ratio']:.2f}×, relaxed only {fb['relaxed_ratio']:.2f}×"
        )
        ls = result["local_solve"]
        console.print(
            f"local solve, 10 neighbours: 2D {ls['2d_us']:.1f} µs, 3D {ls['3d_us']:.1f} µs CPU "
            f"(Raspberry Pi 4 at {result['pi4_ratio']:.0f}×: {ls['2d_pi4_us']:.0f} / {ls['3d_pi4_us']:.0f} µs)"
        )


def markdown(result: dict[str, Any]) -> str:
    m = result["machine"]
    la, lb = result["load_average_before"], result["load_average_after"]
    md = [
        "# Whole-run swarm benchmark (swarmvo against RVO2 2.0.3 through pyrvo)", "",
        f"`{result['command']}` on {m['cpu']} ({m['cores']} cores), {result['date']}. "
        f"The machine was shared with other work while this ran (load average "
        f"{la[0]:.1f} before, {lb[0]:.1f} after, on {m['cores']} cores): on one core, CPU "
        "time per agent-step is the figure to compare (a shared machine disturbs it "
        "least), wall time is in brackets; on two cores, wall time is (CPU time counts "
        "both threads, and a thread waiting for the next parallel loop spins). Each row is one "
        "child process pinned to its cores, running swarmvo's whole run and then RVO2's "
        "(pyrvo's `do_step` alone is timed; RVO2-3D has no wheel, so Sphere-812 has no "
        "RVO2 column).", "",
        "| scenario | cores | steps | swarmvo µs | pyrvo `do_step` µs | ratio | collisions | statuses |",
        "|---|---|---:|---:|---:|---:|---:|---|",
    ]  # fmt: skip
    for r in result["rows"]:
        md.append(
            f"| {r['scenario']} | {r['cores']} | {r['swarmvo_steps']} | "
            f"{r['swarmvo_cpu_us']:.2f} ({r['swarmvo_wall_us']:.2f}) | "
            f"{_f(r.get('pyrvo_do_step_cpu_us'))} ({_f(r.get('pyrvo_do_step_wall_us'))}) | "
            f"{_f(r.get('ratio_cpu'))}× ({_f(r.get('ratio_wall'))}×) | {r['swarmvo_collisions']} | "
            + ", ".join(f"{k} {v}" for k, v in r["swarmvo_status_counts"].items() if v)
            + " |"
        )
    names = list(result["rows"][0]["swarmvo_phases_us"]) if result["rows"] else []
    md += ["", "Phases (µs per agent-step, CPU; each phase's share of the step's wall time "
           "applied to the CPU time): `compiled` is a step taken in one compiled call "
           "(`solver.sim.engine.CompiledStep`: the spatial index, the neighbours, the "
           "preferred velocities, the selection, the continuous collision scan and the "
           "motion), `collisions` the collision bookkeeping beside it; a step the compiled "
           "call leaves to the step-by-step path (a crowd the grid does not serve) is timed "
           "phase by phase: `index` builds the step's spatial index, `neighbors` queries it, "
           "`select` builds the constraints and runs the selection chain, `collisions` is "
           "the continuous check, `other` the rest (preferred velocities, dynamics). "
           "`simulate(spec, compiled_step=False)` takes every step that way.", "",
           "| scenario | cores | " + " | ".join(names) + " |",
           "|---|---|" + "---:|" * len(names)]  # fmt: skip
    for r in result["rows"]:
        md.append(f"| {r['scenario']} | {r['cores']} | "
                  + " | ".join(f"{r['swarmvo_phases_us'][k]:.2f}" for k in names) + " |")  # fmt: skip
    if "scaling" in result:
        md += ["", f"Same density (jittered 5 m lattice, 30 m legs in random directions), "
               f"{SCALE_STEPS} steps, 1 core, µs per agent-step (CPU):", "",
               "| agents | total | " + " | ".join(names) + " |",
               "|---:|---:|" + "---:|" * len(names)]  # fmt: skip
        for r in result["scaling"]:
            md.append(f"| {r['agents']} | {r['cpu_us']:.2f} | "
                      + " | ".join(f"{r['phases_us'][k]:.2f}" for k in names) + " |")  # fmt: skip
        fb = result["fallback"]
        md += ["", f"Fallbacks ({fb['agents']} agents, one `select_velocities` call, CPU µs "
               "per agent; 10 %: every twentieth agent and the next are put 2.2 m apart, "
               "closing at 6 m/s with max speed 2 m/s):", "",
               "| chain | no fallback | 10 % cornered | ratio | statuses (10 %) |",
               "|---|---:|---:|---:|---|"]  # fmt: skip
        for label in ("default", "relaxed"):
            c, h = fb[f"{label}_clean"], fb[f"{label}_10pct"]
            md.append(f"| {label} | {c['step_us_per_agent']:.2f} | {h['step_us_per_agent']:.2f} | "
                      f"{fb[f'{label}_ratio']:.2f}× | "
                      + ", ".join(f"{k} {v}" for k, v in h["status_counts"].items() if v) + " |")  # fmt: skip
        ls = result["local_solve"]
        md += ["", "One agent's local solve with 10 neighbours (`select_velocity`, the "
               f"gateway's cycle), CPU: 2D {ls['2d_us']:.1f} µs, 3D {ls['3d_us']:.1f} µs; "
               f"on a Raspberry Pi 4 at {result['pi4_ratio']:.0f}× this machine's "
               f"single-thread time: {ls['2d_pi4_us']:.0f} µs / {ls['3d_pi4_us']:.0f} µs."]  # fmt: skip
    return "\n".join(md) + "\n"
