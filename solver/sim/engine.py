"""The swarm simulator: arrays in, one vectorised velocity selection per step.

Each step: preferred velocities toward the goals (arriving smoothly: the goal vector,
scaled down to ``preferred_speed`` when longer, as in the RVO2 examples), an optional
deadlock remedy, one spatial index (solver/neighbors.py) for the neighbours and the
collision check, one batch selection (:func:`solver.select.select_velocities`), the
dynamics, and the continuous collision check of the straight motion over the step.

Deadlock remedies (symmetric scenes freeze with plain ORCA; the steering policy itself,
shared with the drone gateway, is :mod:`solver.steering`):

* ``right_hand_bias`` [rad]: when a neighbour is within ``bias_distance`` ahead, the
  preferred velocity turns right (horizontally in 3D) by this angle, plus up to a right
  angle in proportion to how *blocked* the agent is: the share of its preferred speed it
  has not been making, smoothed over ``block_time`` [s]. A free agent barely turns; a
  jammed one sidesteps to its right, and straightens out again once moving. Every agent
  turns the same way, so converging flows become a roundabout, as in the rules of the air.
  Agents at their goals do not trigger it (:func:`solver.steering.turn_right`'s ``parked``).
* ``perturbation`` [m/s]: a tiny random vector added to the preferred velocity each step
  (RVO2's examples use 1e-4), drawn from the run's seed: runs stay deterministic.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from .. import _kernels as K
from ..neighbors import (
    GRID_MAX_OCCUPANCY,
    GRID_MAX_RINGS,
    GRID_MIN_AGENTS,
    SpatialIndex,
    find_neighbors,
    grid_buffers,
)
from ..reachable import TurnLimits, contains, limits_from, project
from ..select import SwarmSelector, select_velocities, swarm_selector, work_split
from ..steering import smoothing, toward, turn_angle, turn_right, update_blocked
from ..types import STATUS_BY_CODE, Options
from ._kernels import (
    STEP_DONE,
    STEP_UNSERVED,
    advance,
    all_arrived,
    at_goals,
    nearest_ratio,
    swarm_step,
    swarm_steps,
)
from .collisions import CONTACT_TOL, ContactTracker
from .sensing import Sensing, SensingConfig

Array = NDArray[np.float64]

#: The phases of a step timed in ``SimResult.extra["phase_s"]`` (seconds over the run):
#: on the step-by-step path the index build, the neighbour query, the selection, the
#: collision check and the rest; a compiled step (:class:`CompiledStep`) is one phase,
#: with the collision bookkeeping and the rest beside it.
PHASES = ("index", "neighbors", "select", "collisions", "compiled", "other")


@dataclass(frozen=True, eq=False)
class SwarmSpec:
    """One explicit scenario, as arrays.

    Agents: ``positions``, ``goals`` (NaN rows: no goal, fly ``preferred_velocities``),
    ``velocities`` (n, d); optional ``waypoints`` (n, W, d), NaN-padded, visited in order
    (the goal is the last one), ``waypoint_count`` (n,); ``radii``, ``max_speeds``,
    ``preferred_speeds``, ``priorities`` (n,); ``cooperative`` (n,) bool (a non-cooperative agent flies its
    preferred velocity and does not avoid). Units m, m/s, s.
    """

    dt: float
    max_steps: int
    positions: Array
    goals: Array
    velocities: Array
    preferred_velocities: Array
    radii: Array
    max_speeds: Array
    preferred_speeds: Array
    priorities: Array
    cooperative: NDArray[np.bool_]
    goal_tolerance: Array
    obstacles: Array
    obstacle_radii: Array
    options: Options
    model: str = "velocity"
    max_acceleration: float | None = None
    right_hand_bias: float = 0.0
    bias_distance: float | None = None
    block_time: float = 2.0
    perturbation: float = 0.0
    seed: int = 0
    ids: tuple[str, ...] = ()
    stop_when_arrived: bool = True
    waypoints: Array | None = None
    waypoint_count: NDArray[np.int64] | None = None
    shapes: Any = None  # polygons / boxes / polytopes / ground: a solver.obstacles.Scene
    # Turn-rate [rad/s], stall-speed [m/s], climb-angle [rad] limits (n,), NaN / 0 = none:
    # honoured by the selection; the "turn-limited" model also applies them to the motion.
    max_turn_rates: Array | None = None
    min_speeds: Array | None = None
    max_climb_angles: Array | None = None
    # What the agents perceive of each other (solver/sim/sensing.py); None: the truth.
    sensing: SensingConfig | None = None

    @property
    def n(self) -> int:
        return int(self.positions.shape[0])

    @property
    def dim(self) -> int:
        return int(self.positions.shape[1])


@dataclass
class SimResult:
    steps: int
    time_s: float
    collisions: int
    obstacle_collisions: int
    initial_overlaps: int
    min_separation_ratio: float
    all_reached: bool
    makespan_s: float | None
    reached: NDArray[np.bool_]
    path_ratio: Array
    step_times_ms: Array
    status_counts: dict[str, int]
    first_collision_s: float | None
    separation_trace: Array  # per step: smallest distance / sum of radii seen that step
    trajectory: Array | None = None  # (frames, n, d) when recorded
    frame_times: Array | None = None
    has_goals: bool = True
    extra: dict[str, Any] = field(default_factory=dict)

    def metrics(self) -> dict[str, Any]:
        st = self.step_times_ms
        n = int(self.reached.shape[0])
        finite = self.path_ratio[np.isfinite(self.path_ratio)]
        return {
            "agents": n,
            "steps": self.steps,
            "time_s": self.time_s,
            "collisions": self.collisions,
            "obstacle_collisions": self.obstacle_collisions,
            "sampled_collisions": self.extra.get("sampled_collisions", 0),
            "initial_overlaps": self.initial_overlaps,
            "min_separation_ratio": _finite(self.min_separation_ratio),
            # Every pair outside its initial-overlap episode (solver/sim/collisions.py).
            "min_separation_ratio_apart": _finite(
                self.extra.get("min_separation_ratio_apart", self.min_separation_ratio)
            ),
            "has_goals": self.has_goals,
            "all_reached": self.all_reached,
            "reached": int(self.reached.sum()),
            "makespan_s": self.makespan_s,
            "mean_path_ratio": float(finite.mean()) if finite.size else None,
            "first_collision_s": self.first_collision_s,
            "step_time_ms": float(st.mean()) if st.size else 0.0,
            "step_time_ms_p50": float(np.percentile(st, 50)) if st.size else 0.0,
            "step_time_ms_p99": float(np.percentile(st, 99)) if st.size else 0.0,
            "agent_step_us": float(st.mean() * 1e3 / n) if st.size and n else 0.0,
            "status_counts": self.status_counts,
            "worst_pairs": self.extra.get("worst_pairs", []),
            "unreachable_answers": self.extra.get("unreachable_answers", 0),
            **({"sensing": self.extra["sensing"]} if "sensing" in self.extra else {}),
        }


def _finite(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


def preferred_toward_goals(spec: SwarmSpec, pos: Array, target: Array | None = None) -> Array:
    """Vector to the target (default the goal), scaled to preferred_speed when longer;
    the fixed preferred velocity for agents without a goal."""
    out = np.empty_like(pos)
    toward(np.ascontiguousarray(spec.goals if target is None else target), pos,
           spec.preferred_speeds, ~np.isnan(spec.goals[:, 0]), spec.preferred_velocities, out)  # fmt: skip
    return out


class StepRecorder(Protocol):
    """Receives every step of a simulation (e.g. app/scenarios/trajectories.py)."""

    def begin(self, positions: Array, velocities: Array) -> None: ...

    def step(self, positions: Array, velocities: Array, preferred: Array, status: Any) -> None:
        """After a step: the new positions [m], the velocities flown over it [m/s], the
        preferred velocities it started from [m/s] and the status code per agent."""


#: Steps at most in one :meth:`CompiledStep.run` call (fewer where one needs Python).
RUN_AHEAD_STEPS = 64


class CompiledStep:
    """A whole step in one compiled call (:func:`solver.sim._kernels.swarm_step`) for a
    swarm whose step needs nothing but the kernels (see :meth:`of`); the buffers it
    reuses between steps. Its answers are the step-by-step path's, bit for bit
    (tests/solver/test_compiled_step.py); a step it cannot take (a crowd the grid does
    not serve, an answer that is not finite, a contact reach beyond the grid) it leaves
    to that path, having changed nothing. The last two are found after the selection,
    which the step-by-step path then does again: after ``GIVE_UP`` such steps in a row
    (a run whose speeds outgrow the grid) it leaves the rest of the run to that path.
    :meth:`run` takes several steps in one call while nothing between them needs Python
    (no pair in contact, no arrival): the same steps, without the call's cost per step."""

    GIVE_UP = 3

    def __init__(self, spec: SwarmSpec, selector: SwarmSelector, tracker: ContactTracker,
                 has_goal: NDArray[np.bool_], J: int) -> None:  # fmt: skip
        n, d = spec.n, spec.dim
        opts = spec.options
        self.n, self.d, self.J = n, d, J
        self.cell = float(opts.neighbor_distance)
        self.grid = grid_buffers(n)
        no_wp = np.zeros(0, dtype=np.int64)
        reach = spec.bias_distance if spec.bias_distance is not None else opts.neighbor_distance
        f64 = np.ascontiguousarray
        # swarm_step's steering arguments around the blocked shares and the noise.
        self.goals = (f64(spec.goals, dtype=float), f64(spec.preferred_speeds, dtype=float), has_goal,
                      f64(spec.preferred_velocities, dtype=float), f64(spec.goal_tolerance, dtype=float),
                      float(spec.right_hand_bias), float(reach))  # fmt: skip
        self.waypoints = (np.zeros(n, dtype=np.int64), no_wp)
        self.smooth = smoothing(spec.dt, spec.block_time)
        self.no_noise = np.zeros((0, d))
        self.no_noise3 = np.zeros((0, n, d))
        self.idx = np.empty((n, J), dtype=np.int64)
        self.d2 = np.empty((n, J))
        self.contact = (np.ascontiguousarray(spec.radii, dtype=float), tracker._rmax, float(spec.dt),
                        CONTACT_TOL, GRID_MAX_RINGS * self.cell, np.empty(n),
                        np.empty((n, 2), dtype=np.int64))  # fmt: skip
        self.goal_pref = np.empty((n, d))
        self.unserved = 0  # steps in a row declined after the selection
        # The threads' share of the work, read once: numba's thread count as the run
        # starts (reading it costs microseconds a step; any count gives the same answers).
        self.split = work_split(n)
        sel = selector.step_args(J, *self.split)
        assert sel is not None  # of() checked
        self._sel = sel
        self.par = self.split[0] > 1
        # swarm_step's grid and neighbour arguments (the buffers, refilled every step).
        self._grid_args = (*self.grid, self.cell, GRID_MAX_OCCUPANCY)
        self._nbrs = (self.cell, self.idx, self.d2)

    def _chain_out(self) -> Any:
        """A step's selection answers (:class:`solver._kernels.ChainOut`), fresh."""
        n, d = self.n, self.d
        return K.ChainOut(np.empty((n, d)), np.empty(n, dtype=np.int64),
                          np.empty(n, dtype=np.int64), np.empty(n))  # fmt: skip

    @classmethod
    def of(cls, spec: SwarmSpec, selector: SwarmSelector | None, tracker: ContactTracker,
           has_goal: NDArray[np.bool_]) -> CompiledStep | None:  # fmt: skip
        """The compiled step of ``spec``, or None when its step needs more than the kernels:
        no compiled selection (shapes, turn limits, an external solver), obstacles,
        sensing, waypoints, turn-limited or acceleration dynamics, fewer agents than the
        grid serves, no neighbours."""
        opts = spec.options
        n = spec.n
        J = min(opts.max_neighbors, max(n - 1, 0))
        cell = float(opts.neighbor_distance)
        if (selector is None or spec.sensing is not None or spec.waypoints is not None
                or spec.model != "velocity" or n < GRID_MIN_AGENTS or J < 1
                or not (math.isfinite(cell) and cell > 0.0) or tracker.obs_tree is not None
                or tracker.shapes is not None or selector.step_args(J, 1, 1) is None):  # fmt: skip
            return None
        return cls(spec, selector, tracker, has_goal, J)

    def step(self, pos: Array, vel: Array, noise: Array | None, blocked: Array, path: Array,
             status_totals: NDArray[np.int64]) -> tuple[Any, ...] | None:  # fmt: skip
        """One step: (new velocities, new positions, preferred velocities, statuses,
        nearest-neighbour ratio, the contact scan's totals, every goal reached, the index
        of ``pos`` the kernel built, or None when the scan found no pair in contact), or
        None when the step-by-step path must take it (nothing has changed)."""
        n, d = self.n, self.d
        if self.unserved >= self.GIVE_UP:
            return None
        steer = (*self.goals, blocked, self.smooth, self.no_noise if noise is None else noise,
                 *self.waypoints)  # fmt: skip
        out = self._chain_out()
        pref, new_v, moved = np.empty((n, d)), np.empty((n, d)), np.empty((n, d))
        code, nearest, hits, ends, smallest, done = swarm_step(
            pos, vel, steer, self._grid_args, self._nbrs, self._sel, self.contact, out,
            self.goal_pref, pref, new_v, moved, path, status_totals, self.par,
        )  # fmt: skip
        if code != STEP_DONE:
            self.unserved = self.unserved + 1 if code == STEP_UNSERVED else 0
            return None
        self.unserved = 0
        # The tracker reads the grid only for the keys of pairs in contact.
        index = SpatialIndex.of_grid(pos, self.cell, self.grid) if hits or ends else None
        return (new_v, moved, pref, out.status, nearest, (hits, ends, smallest), done, index)

    def run(self, pos: Array, vel: Array, noise: Array | None, blocked: Array, path: Array,
            status_totals: NDArray[np.int64], m_max: int, stop_on_done: bool) -> StepRun:  # fmt: skip
        """Up to ``m_max`` steps in one call (:func:`solver.sim._kernels.swarm_steps`),
        while they are uneventful: it stops after a step with a pair in contact, after the
        step every agent with a goal arrived in (``stop_on_done``), or at a step it
        declines (which the step-by-step path then takes; nothing has changed for it).
        Once :meth:`step`'s ``GIVE_UP`` rule holds, it takes none (``STEP_UNSERVED``).
        ``noise``: (m_max, n, d), the steps' perturbations, or None."""
        n, d = self.n, self.d
        if self.unserved >= self.GIVE_UP:
            none = np.zeros(0)
            return StepRun(0, STEP_UNSERVED, pos, vel, pos, none, none,
                           np.zeros(0, dtype=np.int64), 0, 0, False, 0)  # fmt: skip
        out = self._chain_out()
        pos_out, vel_out, start = np.empty((n, d)), np.empty((n, d)), np.empty((n, d))
        nearest, smallest = np.empty(m_max), np.empty(m_max)
        ticks = np.zeros(m_max, dtype=np.int64)
        taken, code, hits, ends, done, tail = swarm_steps(
            m_max, stop_on_done, pos, vel, self.goals, blocked, self.smooth,
            self.no_noise3 if noise is None else noise, self.waypoints, self._grid_args,
            self._nbrs, self._sel, self.contact, out, self.goal_pref, np.empty((n, d)), path,
            status_totals, self.par, pos_out, vel_out, start, nearest, smallest, ticks,
        )  # fmt: skip
        if taken:
            self.unserved = 0
        if code != STEP_DONE:
            self.unserved = self.unserved + 1 if code == STEP_UNSERVED else 0
        return StepRun(taken, code, pos_out, vel_out, start, nearest[:taken], smallest[:taken],
                       ticks[:taken], hits, ends, done, tail)  # fmt: skip


@dataclass(frozen=True)
class StepRun:
    """What :meth:`CompiledStep.run` did: ``taken`` steps (then ``code``: ``STEP_DONE``,
    or the code of the step it declined); the state after them (``pos``, ``vel``) and the
    last one's starting positions (``start``); per step its nearest-neighbour ratio, the
    contact scan's smallest gap ratio and its ticks (:func:`solver._jit.ticks`); the
    last step's pairs in contact during it and at its end (``hits``, ``ends``: only the
    last can have any), whether every agent with a goal had arrived after it, and the
    ticks of the declined attempt (``tail``)."""

    taken: int
    code: int
    pos: Array
    vel: Array
    start: Array
    nearest: Array
    smallest: Array
    ticks: NDArray[np.int64]
    hits: int
    ends: int
    done: bool
    tail: int


def simulate(
    spec: SwarmSpec,
    record_frames: int = 0,
    progress: Any = None,
    recorder: StepRecorder | None = None,
    compiled_step: bool = True,
) -> SimResult:
    """Run the scenario until every agent is at its goal at once, or max_steps.

    Args:
        spec: the scenario.
        record_frames: keep about this many position frames (for plots); 0 for none.
        progress: optional callable(step) called after each step.
        recorder: optional; handed the initial state and every step, as simulated.
        compiled_step: take each step in one compiled call where the scenario allows
            (:class:`CompiledStep`), and without a ``recorder`` runs of up to
            ``RUN_AHEAD_STEPS`` steps in one call (:meth:`CompiledStep.run`; each step's
            time in ``step_times_ms`` is its share of the call by the CPU's time-stamp
            counter, :func:`solver._jit.ticks`, or an equal share without one); False:
            always step by step (the same answers, and each phase timed on its own in
            ``extra["phase_s"]``).
    """
    # The arrays every kernel reads, in the kernels' types (a float32 or 0/1 array would
    # otherwise be read as given by some and converted by others).
    spec = replace(spec, radii=np.ascontiguousarray(spec.radii, dtype=float),
                   cooperative=np.ascontiguousarray(spec.cooperative, dtype=bool))  # fmt: skip
    opts = spec.options
    n = spec.n
    rng = np.random.default_rng(spec.seed)
    pos = spec.positions.astype(float).copy()
    vel = spec.velocities.astype(float).copy()
    start = pos.copy()
    path = np.zeros(n)
    has_goal = ~np.isnan(spec.goals[:, 0])
    tracker = ContactTracker(spec.radii, spec.obstacles, spec.obstacle_radii, spec.shapes)
    tracker.start(pos)
    status_totals = np.zeros(len(STATUS_BY_CODE), dtype=np.int64)
    step_ms: list[float] = []
    trace: list[float] = []
    every = max(1, spec.max_steps // record_frames) if record_frames else 0
    frames: list[Array] = [pos.copy()] if every else []
    frame_t: list[float] = [0.0] if every else []
    reach = spec.bias_distance if spec.bias_distance is not None else opts.neighbor_distance
    makespan: float | None = None
    dv = spec.max_acceleration * spec.dt if spec.max_acceleration else None
    blocked = np.zeros(n)  # smoothed share of preferred progress not made, in [0, 1]
    smooth = smoothing(spec.dt, spec.block_time)
    steps = 0

    rows = np.arange(n)
    wp = spec.waypoints
    last = spec.waypoint_count - 1 if wp is not None and spec.waypoint_count is not None else None
    cur = np.zeros(n, dtype=np.int64)
    limits = turn_limits(spec)
    turn_model = spec.model == "turn-limited"
    latched = np.zeros(n, dtype=bool)  # turn-limited agents cannot stop: arrival latches
    unreachable = 0
    sensing = None if spec.sensing is None else Sensing(spec.sensing, n, spec.dim, spec.seed)

    def target() -> Array:
        return spec.goals if wp is None else wp[rows, cur]

    no_goal = ~has_goal
    at = np.empty(n, dtype=bool)
    tolerance = np.ascontiguousarray(spec.goal_tolerance, dtype=float)

    def arrived(p: Array) -> NDArray[np.bool_]:
        # At the goal (and the last waypoint); agents without a goal count as arrived.
        at_goals(spec.goals, p, tolerance, has_goal, cur, last_or_none, at)
        if turn_model:
            latched[:] |= at
            return latched | no_goal
        return at | no_goal

    any_goal = bool(has_goal.any())
    last_or_none = last if last is not None else np.zeros(0, dtype=np.int64)
    all_coop = bool(spec.cooperative.all())
    coop_col = spec.cooperative[:, None]
    # Seconds per phase over the run: index build, neighbour query, selection (rows and
    # the chain: the compiled swarm path builds and solves block by block), collision
    # check, the rest of the step (preferred velocities, dynamics).
    phase = np.zeros(len(PHASES))
    # The compiled selection with the swarm's fixed arguments prepared once (None when
    # the scenario needs the general path: shapes, turn limits, an external solver).
    selector = swarm_selector(
        opts, spec.radii, spec.max_speeds, dim=spec.dim, priorities=spec.priorities,
        cooperative=spec.cooperative, obstacles=spec.obstacles, obstacle_radii=spec.obstacle_radii,
        shapes=spec.shapes, max_turn_rates=spec.max_turn_rates, min_speeds=spec.min_speeds,
        max_climb_angles=spec.max_climb_angles,
    )  # fmt: skip
    compiled = CompiledStep.of(spec, selector, tracker, has_goal) if compiled_step else None
    if any_goal and arrived(pos).all():
        makespan = 0.0
    if recorder is not None:
        recorder.begin(pos, vel)
    # The perturbations of the steps' preferred velocities, drawn ahead of the steps that
    # use them (a run of compiled steps takes several at once) in blocks of up to
    # RUN_AHEAD_STEPS steps and 2^22 numbers: whichever path takes each step, the run's
    # stream is the same (a block is the same stream as row after row).
    queued = np.zeros((0, n, spec.dim))
    block_rows = max(1, min(RUN_AHEAD_STEPS, (1 << 22) // max(1, n * spec.dim)))

    def noise_rows() -> Array:
        """The queued perturbations (at least one step's), drawn when none are left."""
        nonlocal queued
        if not len(queued):
            queued = rng.normal(scale=spec.perturbation, size=(block_rows, n, spec.dim))
        return queued

    # Runs of compiled steps in one call (CompiledStep.run) where nothing between the
    # steps needs Python: no recorder, no initial overlap still running (tracker.quiet).
    ahead = compiled is not None and recorder is None
    retry = False  # the step a run declined (or gave up) goes step by step
    carry = 0.0  # [s] of that declined attempt, counted in that step's time
    step = 0
    while step < spec.max_steps:
        if makespan is not None and spec.stop_when_arrived:
            break
        if ahead and not retry and compiled is not None and tracker.quiet:
            m_max = min(RUN_AHEAD_STEPS, spec.max_steps - step)
            if every:
                m_max = min(m_max, every - step % every)  # a frame's step ends a run
            ahead_noise = None
            if spec.perturbation:
                ahead_noise = noise_rows()[:m_max]
                m_max = len(ahead_noise)
            t_run = time.perf_counter()
            run = compiled.run(pos, vel, ahead_noise, blocked, path, status_totals, m_max,
                               any_goal and makespan is None)  # fmt: skip
            t_ran = time.perf_counter()
            m = run.taken
            queued = queued[m:]
            touched = m > 0 and bool(run.hits or run.ends)
            q = m - 1 if touched else m
            ratios = tracker.quiet_steps(run.nearest[:q], run.smallest[:q])
            if touched:
                # Its pairs' keys come from its grid, as for a single compiled step.
                index = SpatialIndex.of_grid(run.start, compiled.cell, compiled.grid)
                tracker.step(run.start, run.vel, spec.dt, (step + q) * spec.dt,
                             float(run.nearest[q]), index,
                             (run.hits, run.ends, float(run.smallest[q])))  # fmt: skip
                ratios.append(tracker.last_ratio)
            t_tracked = time.perf_counter()
            # Each step's share of the call by its ticks (without a tick counter, an equal
            # share); the declined attempt's is the next step's, as for a single step.
            call = t_ran - t_run
            spent = int(run.ticks.sum()) + run.tail
            if run.code == STEP_DONE:
                carry = 0.0
            else:
                carry = call if not m else (run.tail * call / spent if spent > 0 else 0.0)
            shares = (run.ticks * ((call - carry) / spent) if spent > 0
                      else np.full(m, (call - carry) / max(m, 1)))  # fmt: skip
            phase[4] += call - carry
            phase[5] += carry
            phase[3] += t_tracked - t_ran
            tracked = (t_tracked - t_ran) / max(m, 1)
            if m:
                pos, vel = run.pos, run.vel
            for k in range(m):
                step_ms.append((float(shares[k]) + tracked) * 1e3)
                trace.append(ratios[k])
                steps = step + k + 1
                if k == m - 1:
                    # Only a run's last step can be a frame's (m_max) or the arrival.
                    if every and steps % every == 0:
                        frames.append(pos.copy())
                        frame_t.append(steps * spec.dt)
                    if makespan is None and any_goal and run.done:
                        makespan = steps * spec.dt
                if progress is not None:
                    progress(steps)
            step += m
            retry = run.code != STEP_DONE
            continue
        retrying, retry = retry, False
        t0 = t_step = time.perf_counter()
        noise = noise_rows()[0] if spec.perturbation else None
        queued = queued[1:]
        fast = None if compiled is None or retrying else compiled.step(
            pos, vel, noise, blocked, path, status_totals
        )  # fmt: skip
        t_tried = time.perf_counter()
        if fast is not None:
            new_v, moved, pref, status, nearest, scanned, done, grid = fast
            tracker.step(pos, new_v, spec.dt, step * spec.dt, nearest, grid, scanned)
            vel, pos = new_v, moved
            phase[3] += time.perf_counter() - t_tried
            phase[4] += t_tried - t0
            done = any_goal and done
        else:
            # The noise and a declined compiled attempt count as "other".
            phase[5] += t_tried - t0
            t0 = t_tried
            index = SpatialIndex(pos, opts.neighbor_distance)
            t1 = time.perf_counter()
            idx = find_neighbors(pos, opts.neighbor_distance, opts.max_neighbors, index=index)
            t2 = time.perf_counter()
            goal_pref = np.empty_like(pos)
            toward(
                target(), pos, spec.preferred_speeds, has_goal, spec.preferred_velocities, goal_pref
            )
            pref = goal_pref
            if spec.right_hand_bias:
                # Agents holding at their goals are not traffic: no roundabout around them.
                parked = arrived(pos) & has_goal if any_goal else None
                pref = turn_right(pref, pos, idx, turn_angle(spec.right_hand_bias, blocked), reach,
                                  parked)  # fmt: skip
            if noise is not None:
                pref = pref + noise
            own_p, own_v, nbrs, perceived = pos, vel, idx, None
            if sensing is not None:
                # The avoidance sees beacons and tracks; collisions stay on the true states.
                per = sensing.perceive(step * spec.dt, pos, vel, idx)
                own_p, own_v, nbrs = per.own_position, per.own_velocity, per.neighbors
                perceived = (per.position, per.velocity, per.margin_m)
            t3 = time.perf_counter()
            sel = None if selector is None or perceived is not None else (
                selector.select(own_p, own_v, pref, nbrs)
            )  # fmt: skip
            if sel is None:
                sel = select_velocities(
                    own_p, own_v, pref, spec.radii, spec.max_speeds, priorities=spec.priorities,
                    cooperative=spec.cooperative, obstacles=spec.obstacles,
                    obstacle_radii=spec.obstacle_radii, options=opts, neighbors=nbrs,
                    validate=False, shapes=spec.shapes, max_turn_rates=spec.max_turn_rates,
                    min_speeds=spec.min_speeds, max_climb_angles=spec.max_climb_angles,
                    neighbor_states=perceived,
                )  # fmt: skip
            t4 = time.perf_counter()
            new_v = sel.velocities if all_coop else np.where(coop_col, sel.velocities, pref)
            if turn_model:
                new_v = new_v.copy()
                for i, lim in limits:
                    # Every answer is checked against the true reachable set, then flown
                    # through the dynamics (the identity on reachable velocities).
                    if spec.cooperative[i] and not contains(
                        new_v[i], vel[i], float(spec.max_speeds[i]), lim, spec.dt, tol=1e-6
                    ):
                        unreachable += 1
                    new_v[i] = project(new_v[i], vel[i], float(spec.max_speeds[i]), lim, spec.dt)
            if spec.model == "acceleration" and dv is not None:
                change = new_v - vel
                norm = np.linalg.norm(change, axis=1, keepdims=True)
                new_v = vel + np.where(
                    norm > dv, change * (dv / np.where(norm > 0, norm, 1.0)), change
                )
            if spec.right_hand_bias:
                update_blocked(blocked, goal_pref, new_v, smooth)
            codes = sel.status if all_coop else sel.status[spec.cooperative]
            status_totals += np.bincount(codes, minlength=len(STATUS_BY_CODE))
            t5 = time.perf_counter()
            nearest = nearest_ratio(pos, idx, spec.radii)
            tracker.step(pos, new_v, spec.dt, step * spec.dt, nearest, index)
            t6 = time.perf_counter()
            vel = new_v
            moved = np.empty_like(pos)
            advance(pos, vel, spec.dt, path, moved)
            pos = moved
            if last is not None:
                # Next waypoint once within tolerance of the current one.
                near = np.linalg.norm(target() - pos, axis=1) <= spec.goal_tolerance
                cur = np.where(near & (cur < last), cur + 1, cur)
            t7 = time.perf_counter()
            phase += (t1 - t0, t2 - t1, (sel.build_us + sel.solve_us) * 1e-6, t6 - t5, 0.0,
                      (t3 - t2) + (t4 - t3 - (sel.build_us + sel.solve_us) * 1e-6) + (t5 - t4) + (t7 - t6))  # fmt: skip
            if turn_model:
                done = any_goal and bool(arrived(pos).all())
            else:
                done = any_goal and all_arrived(spec.goals, pos, spec.goal_tolerance, has_goal, cur,
                                                last_or_none)  # fmt: skip
            status = sel.status
        step_ms.append((time.perf_counter() - t_step + carry) * 1e3)
        carry = 0.0
        if recorder is not None:
            recorder.step(pos, vel, pref, status)
        trace.append(tracker.last_ratio)
        steps = step + 1
        if every and steps % every == 0:
            frames.append(pos.copy())
            frame_t.append(steps * spec.dt)
        if makespan is None and done:
            makespan = steps * spec.dt
        if progress is not None:
            progress(steps)
        step += 1
    if every and (not frame_t or frame_t[-1] != steps * spec.dt):
        frames.append(pos.copy())
        frame_t.append(steps * spec.dt)
    reached = arrived(pos) & has_goal
    if wp is None:
        straight = np.linalg.norm(spec.goals - start, axis=1)
    else:
        legs = np.concatenate([start[:, None, :], wp], axis=1)
        seg = np.nan_to_num(np.linalg.norm(np.diff(legs, axis=1), axis=2))
        straight = seg.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(has_goal & reached & (straight > 0), path / straight, np.nan)
    return SimResult(
        steps=steps,
        time_s=steps * spec.dt,
        collisions=tracker.collisions,
        obstacle_collisions=tracker.obstacle_collisions,
        initial_overlaps=tracker.initial_overlaps,
        min_separation_ratio=tracker.min_ratio,
        all_reached=makespan is not None,
        makespan_s=makespan,
        reached=reached,
        path_ratio=ratio,
        step_times_ms=np.asarray(step_ms),
        status_counts={s.value: int(c) for s, c in zip(STATUS_BY_CODE, status_totals, strict=True)},
        first_collision_s=tracker.first_collision_time,
        separation_trace=np.asarray(trace),
        has_goals=bool(has_goal.any()),
        extra={
            "worst_pairs": tracker.worst_pairs(spec.ids),
            "sampled_collisions": tracker.sampled_collisions,
            "min_separation_ratio_apart": tracker.min_ratio_apart,
            "phase_s": dict(zip(PHASES, phase.tolist(), strict=True)),
            "unreachable_answers": unreachable,
            **({"sensing": sensing.metrics()} if sensing is not None else {}),
        },  # fmt: skip
        trajectory=np.asarray(frames) if every else None,
        frame_times=np.asarray(frame_t) if every else None,
    )


def turn_limits(spec: SwarmSpec) -> list[tuple[int, TurnLimits]]:
    """(agent, limits) of every agent of ``spec`` with a turn/stall/climb limit."""
    n = spec.n

    def col(a: Array | None) -> Array:
        return np.zeros(n) if a is None else np.where(np.isnan(a), 0.0, np.asarray(a, float))

    turn, stall, climb = col(spec.max_turn_rates), col(spec.min_speeds), col(spec.max_climb_angles)
    out = []
    for i in np.flatnonzero((turn > 0) | (stall > 0) | (climb > 0)).tolist():
        lim = limits_from(turn[i], stall[i], climb[i])
        if lim is not None:
            out.append((i, lim))
    return out


_WARM = False


def warmup() -> None:
    """Load every compiled kernel a simulation uses (once per process), so that no run's
    step times include it: a few steps of a tiny 2D and 3D scene with an obstacle, and of
    one the hashed grid serves (the grid and the compiled step: in runs of steps, and one
    step a call as with a recorder)."""
    global _WARM
    if _WARM:
        return
    from ..select import warmup as warm_select

    warm_select()
    for d in (2, 3):
        for n in (3, GRID_MIN_AGENTS):
            P = np.zeros((n, d))
            P[:, 0] = np.arange(n) * 2.0 - n
            P[2, 1] = 1.5
            spec = SwarmSpec(
                dt=0.1, max_steps=3, positions=P, goals=-P, velocities=np.zeros_like(P),
                preferred_velocities=np.zeros_like(P), radii=np.full(n, 0.4), max_speeds=np.ones(n),
                preferred_speeds=np.ones(n), priorities=np.ones(n), cooperative=np.ones(n, dtype=bool),
                goal_tolerance=np.full(n, 0.4),
                obstacles=np.full((1, d), 5.0) if n == 3 else np.zeros((0, d)),
                obstacle_radii=np.ones(1) if n == 3 else np.zeros(0),
                options=Options(time_step=0.1), right_hand_bias=0.1,
            )  # fmt: skip
            simulate(spec)
            if n == GRID_MIN_AGENTS:
                # With a recorder each compiled step is one call (CompiledStep.step).
                simulate(spec, recorder=_Discard())
    _WARM = True


class _Discard:
    """A :class:`StepRecorder` that keeps nothing (for :func:`warmup`)."""

    def begin(self, positions: Array, velocities: Array) -> None:
        pass

    def step(self, positions: Array, velocities: Array, preferred: Array, status: Any) -> None:
        pass
