"""The simulator's compiled step (solver.sim.engine.CompiledStep) against the
step-by-step path: the same run, bit for bit, whichever path takes each step."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from app.scenarios.format import to_spec
from solver import neighbors
from solver._jit import NUMBA_AVAILABLE
from solver.select import swarm_selector, work_split
from solver.sim import simulate
from solver.sim._kernels import STEP_CROWDED, STEP_DONE
from solver.sim.collisions import ContactTracker
from solver.sim.engine import CompiledStep, SwarmSpec
from solver.sim.generators import circle, sphere


def _both(spec: SwarmSpec, frames: int | None = None) -> tuple[object, object]:
    frames = spec.max_steps if frames is None else frames  # default: every step's positions
    fast = simulate(spec, record_frames=frames)
    slow = simulate(spec, record_frames=frames, compiled_step=False)
    return fast, slow


def _assert_same_run(fast, slow) -> None:  # type: ignore[no-untyped-def]
    assert fast.steps == slow.steps
    assert np.array_equal(fast.trajectory, slow.trajectory)
    assert np.array_equal(fast.frame_times, slow.frame_times)
    assert fast.step_times_ms.shape == slow.step_times_ms.shape == (fast.steps,)
    assert np.array_equal(fast.separation_trace, slow.separation_trace)
    assert np.array_equal(fast.path_ratio, slow.path_ratio, equal_nan=True)
    assert fast.status_counts == slow.status_counts
    for key in ("collisions", "obstacle_collisions", "initial_overlaps", "min_separation_ratio",
                "makespan_s", "all_reached", "first_collision_s"):  # fmt: skip
        assert getattr(fast, key) == getattr(slow, key), key
    assert fast.extra["worst_pairs"] == slow.extra["worst_pairs"]
    assert fast.extra["sampled_collisions"] == slow.extra["sampled_collisions"]
    assert fast.extra["min_separation_ratio_apart"] == slow.extra["min_separation_ratio_apart"]
    assert slow.extra["phase_s"]["compiled"] == 0.0


def _circle(n: int, steps: int, **kw: object) -> SwarmSpec:
    spec = to_spec(circle(agents=n, max_steps=steps))
    return dataclasses.replace(spec, **kw) if kw else spec


@pytest.mark.parametrize(
    "spec",
    [
        _circle(40, 160),  # the right-hand remedy on (the generator's default)
        _circle(40, 160, right_hand_bias=0.0, perturbation=1e-3, seed=5),
        _circle(150, 60),  # from PARALLEL_MIN_AGENTS: the parallel kernels where allowed
        to_spec(sphere(agents=60, radius=12.0, max_steps=80)),
    ],
    ids=["circle-40", "circle-40-noise", "circle-150", "sphere-60"],
)
def test_the_compiled_step_is_the_step_by_step_run(spec: SwarmSpec) -> None:
    fast, slow = _both(spec)
    assert fast.extra["phase_s"]["compiled"] > 0.0  # it did take the steps
    _assert_same_run(fast, slow)


def test_collisions_and_non_cooperative_agents_count_the_same() -> None:
    # Every other agent flies straight through the middle: contacts happen, and the
    # tracker's pair keys come from the compiled step's grid.
    spec = _circle(40, 200)
    coop = np.arange(spec.n) % 2 == 0
    fast, slow = _both(dataclasses.replace(spec, cooperative=coop))
    assert fast.collisions > 0
    _assert_same_run(fast, slow)


def _compiled(s: SwarmSpec) -> CompiledStep | None:
    sel = swarm_selector(s.options, s.radii, s.max_speeds, dim=s.dim)
    tracker = ContactTracker(s.radii, s.obstacles, s.obstacle_radii, s.shapes)
    return CompiledStep.of(s, sel, tracker, ~np.isnan(s.goals[:, 0]))


def test_a_crowd_the_grid_does_not_serve_goes_step_by_step() -> None:
    # 200 agents packed into one cell of 15 m (the neighbour distance; more than
    # GRID_MAX_OCCUPANCY): the kd-tree's case. The compiled step declines such a step,
    # changing nothing, and the step-by-step path takes it.
    rng = np.random.default_rng(3)
    P = rng.uniform(0.5, 3.5, (200, 2))
    spec = dataclasses.replace(_circle(200, 20), positions=P, goals=-P, velocities=np.zeros_like(P))
    step = _compiled(spec)
    assert step is not None
    blocked, path, totals = np.zeros(200), np.zeros(200), np.zeros(4, dtype=np.int64)
    assert step.step(P, np.zeros_like(P), None, blocked, path, totals) is None
    assert not blocked.any() and not path.any() and not totals.any()
    fast, slow = _both(spec)
    # The first steps went step by step; as the crowd spread, the grid served it.
    assert fast.extra["phase_s"]["index"] > 0.0 and fast.extra["phase_s"]["compiled"] > 0.0
    _assert_same_run(fast, slow)


def test_scenarios_the_kernels_do_not_cover_take_the_step_by_step_path() -> None:
    spec = _circle(20, 10)
    compiled = _compiled
    assert compiled(spec) is not None
    with_obstacle = dataclasses.replace(spec, obstacles=np.zeros((1, 2)), obstacle_radii=np.ones(1))
    assert compiled(with_obstacle) is None
    assert compiled(dataclasses.replace(spec, model="acceleration", max_acceleration=1.0)) is None
    few = to_spec(circle(agents=8, max_steps=10))
    assert compiled(few) is None


def test_arrays_of_other_types_give_the_same_run() -> None:
    # float32 radii and a 0/1 cooperative column: read alike by every kernel of both paths.
    spec = _circle(40, 120)
    coop = (np.arange(spec.n) % 3 != 0).astype(np.int64)
    odd = dataclasses.replace(spec, radii=spec.radii.astype(np.float32), cooperative=coop)
    fast, slow = _both(odd)
    _assert_same_run(fast, slow)
    ref = simulate(dataclasses.replace(spec, cooperative=coop.astype(bool)), record_frames=120)
    assert fast.status_counts == ref.status_counts


def _intruder(spec: SwarmSpec) -> SwarmSpec:
    # Agent 0 non-cooperative at 80 m/s: the contact reach outgrows the grid.
    goals = spec.goals.copy()
    goals[0] = np.nan
    fixed = np.zeros_like(spec.positions)
    fixed[0] = (80.0, 0.0)
    coop = np.ones(spec.n, dtype=bool)
    coop[0] = False
    return dataclasses.replace(spec, goals=goals, preferred_velocities=fixed, cooperative=coop)


def test_a_speed_beyond_the_grid_leaves_the_run_to_the_step_by_step_path() -> None:
    # One non-cooperative intruder at 80 m/s: the contact reach outgrows the grid, which
    # the compiled step finds after the selection; it declines, then stops trying.
    fast_spec = _intruder(_circle(60, 40))
    step = _compiled(fast_spec)
    assert step is not None
    fast, slow = _both(fast_spec)
    _assert_same_run(fast, slow)
    assert fast.extra["phase_s"]["compiled"] == 0.0


def _max_threads() -> int:
    import numba

    return int(numba.config.NUMBA_NUM_THREADS)


@pytest.mark.skipif(
    not NUMBA_AVAILABLE or _max_threads() < 2, reason="the parallel step needs two threads"
)
@pytest.mark.parametrize(
    ("spec", "expect"),
    [
        (_circle(40, 160), "compiled"),  # the right-hand remedy on
        # Blocks of 16, 16 and 9 agents, noise, no right-hand remedy.
        (_circle(41, 120, right_hand_bias=0.0, perturbation=1e-3, seed=5), "compiled"),
        (dataclasses.replace(_circle(40, 200), cooperative=np.arange(40) % 2 == 0), "contacts"),
        (to_spec(sphere(agents=60, radius=12.0, max_steps=80)), "compiled"),
        (_intruder(_circle(60, 40)), "declined"),  # after the selection, every step
    ],
    ids=["circle-40", "circle-41-noise", "circle-40-half-cooperative", "sphere-60", "intruder"],
)
def test_the_parallel_step_is_the_step_by_step_run(
    spec: SwarmSpec, expect: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Small swarms on both threads (the parallel loops start at 16 agents here, not at
    # PARALLEL_MIN_AGENTS): each thread's agents are taken from the neighbours to the
    # answers in one loop (solver.sim._kernels._swarm_front), the same run bit for bit.
    import numba

    monkeypatch.setattr(neighbors, "PARALLEL_MIN_AGENTS", 16)
    was = numba.get_num_threads()
    numba.set_num_threads(2)
    try:
        assert work_split(spec.n)[0] == 2
        # A frame every step (one step a call), then none (runs of steps).
        runs = [_both(spec), _both(spec, frames=0)]
    finally:
        numba.set_num_threads(was)
    for fast, slow in runs:
        compiled = fast.extra["phase_s"]["compiled"]
        assert compiled == 0.0 if expect == "declined" else compiled > 0.0
        if expect == "contacts":
            assert fast.collisions > 0
        _assert_same_run(fast, slow)


@pytest.mark.parametrize("frames", [0, 7])
@pytest.mark.parametrize(
    "spec",
    [
        _circle(40, 160, perturbation=1e-3, seed=5),  # right-hand remedy and noise
        dataclasses.replace(_circle(40, 200), cooperative=np.arange(40) % 2 == 0),  # contacts
        to_spec(sphere(agents=60, radius=12.0, max_steps=80)),
        _circle(150, 60),
    ],
    ids=["circle-40-noise", "circle-40-half-cooperative", "sphere-60", "circle-150"],
)
def test_runs_of_compiled_steps_are_the_step_by_step_run(
    spec: SwarmSpec, frames: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Without a frame every step, the compiled steps go in runs of several per call
    # (CompiledStep.run), each run ending at a contact, a frame or the arrival: the noise,
    # the contact bookkeeping, the separation trace and the progress calls are the same.
    taken: list[int] = []
    run = CompiledStep.run

    def counted(self, *args):  # type: ignore[no-untyped-def]
        out = run(self, *args)
        taken.append(out.taken)
        return out

    monkeypatch.setattr(CompiledStep, "run", counted)
    calls: list[list[int]] = [[], []]
    fast = simulate(spec, record_frames=frames, progress=calls[0].append)
    assert max(taken) > 1 and sum(taken) == fast.steps
    slow = simulate(spec, record_frames=frames, progress=calls[1].append, compiled_step=False)
    assert calls[0] == calls[1] == list(range(1, fast.steps + 1))
    if frames == 0:
        assert fast.trajectory is None and slow.trajectory is None
    _assert_same_run(fast, slow)
    assert fast.extra["phase_s"]["compiled"] > 0.0
    if not spec.cooperative.all():
        assert fast.collisions > 0


def test_a_run_of_compiled_steps_stops_where_one_needs_python() -> None:
    spec = _circle(40, 200)
    step = _compiled(spec)
    assert step is not None
    pos, vel = spec.positions.astype(float), spec.velocities.astype(float)
    blocked, path, totals = np.zeros(spec.n), np.zeros(spec.n), np.zeros(4, dtype=np.int64)
    run = step.run(pos, vel, None, blocked, path, totals, 5, True)
    assert run.taken == 5 and run.code == STEP_DONE and not (run.hits or run.ends)
    assert totals.sum() == 5 * spec.n
    # The same five steps one at a time.
    p, v = pos, vel
    blocked2, path2, totals2 = np.zeros(spec.n), np.zeros(spec.n), np.zeros(4, dtype=np.int64)
    for _ in range(5):
        one = step.step(p, v, None, blocked2, path2, totals2)
        assert one is not None
        v, p = one[0], one[1]
    assert np.array_equal(p, run.pos) and np.array_equal(v, run.vel)
    assert np.array_equal(path, path2) and np.array_equal(blocked, blocked2)
    assert np.array_equal(totals, totals2)
    # Overlapping agents: the run stops after the first step, whose pairs in contact the
    # caller's tracker must key.
    P = np.random.default_rng(3).uniform(0.5, 3.5, (40, 2))
    touching = step.run(P, np.zeros_like(P), None, blocked, path, totals, 5, True)
    assert touching.taken == 1 and touching.code == STEP_DONE and touching.hits > 0
    assert np.array_equal(touching.start, P)
    # A position the grid cannot hold: declined at once, nothing changed.
    P[0, 0] = np.nan
    before = (blocked.copy(), path.copy(), totals.copy())
    declined = step.run(P, np.zeros_like(P), None, blocked, path, totals, 5, True)
    assert declined.taken == 0 and declined.code == STEP_CROWDED
    for a, b in zip(before, (blocked, path, totals), strict=True):
        assert np.array_equal(a, b)
