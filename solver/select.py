"""Velocity selection: one agent (:func:`select_velocity`) or a whole swarm
(:func:`select_velocities`, vectorised: one compiled call for all agents). A request is a
swarm of one: both paths build their rows with the same rule and run the same chain.

The fallback chain, for every answer (``fallback`` picks the middle steps):

1. the QP/SOCP on the constraint set -> ``optimal``;
2. infeasible -> grid search of candidate velocities within the limits, each tested
   exactly against every truncated VO -- for a cooperative neighbour the reciprocal VO
   of its share (it is avoiding too), for a non-cooperative one and obstacles the plain
   VO -- nearest to the preferred velocity, with halved horizons down to one time step
   when the full one leaves no candidate -> ``grid``;
3. no candidate -> least violation of the agent constraints with obstacles and limits
   kept hard (RVO2's linearProgram3) -> ``relaxed``;
4. hard constraints cannot be met -> brake towards hover within the limits -> ``stop``.

Then every answer is checked: it keeps ``optimal``/``grid`` only if it is clear of every
VO for the full horizon, else it is ``relaxed``; a weaker answer is replaced by braking
(``stop``) whenever braking stays clear for longer. ``safe_horizon_s`` says for how long
the answer is clear (see :func:`solver._geom_kernels.safe_horizon`).

An agent with turn-rate, stall-speed or climb-angle limits (``Agent.max_turn_rate`` ...,
the swarm call's ``max_turn_rates`` ...) is answered instead on the convex pieces of its
reachable set (:func:`turn_limited_answer`, solver/reachable.py), checked the same way.

A backend that fails (an exception, a non-finite or constraint-violating answer) is
logged and replaced by the built-in solver for that answer; infeasibility is never an
exception. The answer names the backend that produced it.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import _kernels as K
from ._geom_kernels import min_time_to_contact
from .backends import registry
from .backends.base import Backend, BackendResult
from .constraints import (
    METHOD_CODE,
    ConstraintBatch,
    ConstraintSet,
    batch_args,
    body_table,
    build_batch,
    build_constraints,
    check_dimensions,
    constraint_set,
    labels_of,
    limit_values,
    unit_ball_grid,
    weight_vector,
)
from .neighbors import find_neighbors, parallel_for, threads
from .obstacles import (
    add_scene_rows,
    as_scene,
    padded_radii,
    row_reach,
    scene_rows,
    split_obstacles,
)
from .reachable import TurnLimits, limits_from, select_reachable
from .types import STATUS_BY_CODE, Agent, Neighbor, Obstacle, Options, Selection

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

#: Tolerance within which a constraint counts as active at the answer [m/s].
ACTIVE_TOL = 1e-6
SPEED_UNREACHABLE = (
    "current speed exceeds max_speed + max_acceleration * time_step; braking at the limit"
)

_REACHABLE_STATUS = {
    "optimal": K.STATUS_OPTIMAL,
    "grid": K.STATUS_GRID,
    "relaxed": K.STATUS_RELAXED,
}


@dataclass(frozen=True, eq=False)
class ChainResult:
    """Outcome of the chain for a batch (struct of arrays)."""

    velocities: Array
    status: NDArray[np.int64]
    fail_row: NDArray[np.int64]
    safe_horizon: Array  # [s], see Selection.safe_horizon_s
    answered_by: NDArray[np.bool_]  # True where the external backend's answer was used


def _kernel_args(batch: ConstraintBatch) -> tuple[Any, ...]:
    return (
        K.QPArrays(batch.normals, batch.offsets, batch.count, batch.n_limits, batch.n_hard),
        K.BallArrays(batch.ball_centers, batch.ball_radii, batch.n_balls),
        K.GoalArrays(batch.weights, batch.preferred, batch.velocity),
        K.VOArrays(
            batch.vo_pos,
            batch.vo_vel,
            batch.vo_radius,
            batch.vo_tau,
            batch.vo_alpha,
            batch.vo_count,
            batch.vo_margin,
        ),  # fmt: skip
    )


def run_chain(
    batch: ConstraintBatch,
    options: Options,
    backend: Backend | None = None,
    *,
    force_grid: bool = False,
    notes: list[str] | None = None,
) -> ChainResult:
    """The chain for every agent of ``batch``: the compiled one, and where an external
    ``backend`` is asked for, its verified optimum in place of the built-in one (the one
    arbitration rule of both paths). ``notes`` collects why a backend was not used."""
    n, d = batch.n, batch.dim
    out = K.ChainOut(np.empty((n, d)), np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64),
                     np.empty(n))  # fmt: skip
    opt = _chain_options(options, d, force_grid)
    qp, balls, goal, vo = _kernel_args(batch)
    K.solve_batch(d, qp, balls, goal, vo, opt, out)
    answered = np.zeros(n, dtype=bool)
    if backend is not None and backend.name != "exact":
        for i in range(n):
            v = _backend_answer(constraint_set(batch, i), backend, notes)
            if v is not None:
                out.v[i] = v
                out.status[i] = K.STATUS_OPTIMAL
                out.fail[i] = batch.count[i]
                answered[i] = True
        if answered.any():
            # The same honesty check as the built-in answers get.
            rows = np.flatnonzero(answered)
            sub = batch_rows(batch, rows)
            h, full = safe_horizons(sub, out.v[rows], options.time_horizon)
            out.horizon[rows] = h
            out.status[rows] = np.where(full, K.STATUS_OPTIMAL, K.STATUS_RELAXED)
    if batch.scene is not None:
        _scene_horizons(batch, out, options)
    if not np.isfinite(out.v).all():
        bad = ~np.all(np.isfinite(out.v), axis=1)
        # Numerically degenerate input: never hand out NaN; brake instead.
        log.warning("non-finite answer for %d agent(s); braking", int(bad.sum()))
        for b in np.flatnonzero(bad).tolist():
            K.brake(d, batch.ball_centers[b], batch.ball_radii[b], int(batch.n_balls[b]), out.v[b])
        out.status[bad] = K.STATUS_STOP
        out.horizon[bad] = 0.0
        answered[bad] = False
    return ChainResult(out.v, out.status, out.fail, out.horizon, answered)


def _chain_options(options: Options, d: int, force_grid: bool) -> Any:
    """The compiled chain's options, built once per options value (not per call)."""
    try:
        return _chain_options_of(options, d, force_grid)
    except TypeError:  # unhashable: a list where a tuple is expected (trusted input)
        return _chain_options_of.__wrapped__(options, d, force_grid)


@lru_cache(maxsize=64)
def _chain_options_of(options: Options, d: int, force_grid: bool) -> Any:
    G = unit_ball_grid(d, options.grid_rings, options.grid_directions)
    fb = options.fallback
    return K.ChainOptions(G, options.time_step, options.time_horizon, METHOD_CODE[options.method],
                          force_grid, "shorten" in fb, "grid" in fb, "relaxed" in fb,
                          "brake" in fb)  # fmt: skip


def _scene_horizons(batch: ConstraintBatch, out: Any, options: Options) -> None:
    """:func:`shape_horizons` of a batch with shapes' rows (:func:`add_scene_rows`)."""
    assert batch.scene is not None
    assert batch.scene_pos is not None and batch.scene_radius is not None
    shape_horizons(batch.scene, batch.scene_pos, batch.scene_radius, out, options)


def shape_horizons(scene: Any, pos: Array, radius: Array, out: Any, options: Options) -> None:
    """Polygons, boxes, polytopes and the ground count in the safe horizon too: the first
    contact of each answer's straight motion with them; an ``optimal``/``grid`` answer
    that touches one before the obstacle horizon is only ``relaxed``. ``pos``/``radius``:
    the agents and their radii plus margin; ``out``: the chain's answers (a
    :class:`ChainOut`), updated.

    Every answer is checked, also one that meets all its shapes' rows: a shape within
    reach can have no row. RVO2 adds none for an edge when the velocity lies nearest a
    leg that points into the neighbouring edge (a "foreign" leg), counting on that edge's
    row, and at a convex corner both edges can defer to each other: an agent aimed at a
    block's corner then has no row at all (RVO2 2.0.3 too; see
    tests/solver/test_shape_horizon.py). Among polygons the check is exact and one compiled
    pass (:meth:`ObstacleSet2D.clip_horizons`); 3D shapes: :meth:`Scene.contact_times`."""
    short = _claim_limit(options)
    if scene.set2d is not None:
        scene.set2d.clip_horizons(pos, out.v, radius, _sweep_horizon(options), short,
                                  (K.STATUS_OPTIMAL, K.STATUS_GRID), K.STATUS_RELAXED,
                                  out.horizon, out.status)  # fmt: skip
        return
    v = out.v
    if not np.isfinite(v).all():
        v = np.where(np.isfinite(v).all(axis=1)[:, None], v, 0.0)
    t = scene.contact_times(pos, v, radius, _sweep_horizon(options))
    np.minimum(out.horizon, t, out=out.horizon)
    few = np.flatnonzero(t < short)
    if few.size:
        claims = (out.status[few] == K.STATUS_OPTIMAL) | (out.status[few] == K.STATUS_GRID)
        out.status[few[claims]] = K.STATUS_RELAXED


def _claim_limit(options: Options) -> float:
    """The contact time [s] with a shape under which an answer is no longer ``optimal`` or
    ``grid`` (the obstacle horizon, less 0.1 % for the check's rounding)."""
    return options.obstacle_tau * (1.0 - 1e-3)


def _sweep_horizon(options: Options) -> float:
    """How far [s] the shapes' contact check follows each answer: the safe horizon's cap
    (``time_horizon``) or the claim limit's (the obstacle horizon), whichever is longer
    (a contact after ``time_horizon`` does not shorten the safe horizon, which is capped
    there, but one before the obstacle horizon still takes the claim)."""
    return max(options.time_horizon, options.obstacle_tau)


def _backend_answer(cs: ConstraintSet, backend: Backend, notes: list[str] | None) -> Array | None:
    """The backend's optimum if it gives one that meets every row and ball, else None
    (and why, in ``notes``)."""
    try:
        res = backend.solve(cs)
    except Exception as exc:  # a backend bug must not reach the caller
        log.exception("backend %s raised", backend.name)
        res = BackendResult("error", None, repr(exc))
    if res.status == "optimal":
        problem = verify(cs, res.velocity, max(10 * backend.tolerance, 1e-6))
        if problem is None:
            return res.velocity
        log.warning("backend %s gave a bad answer (%s); using exact", backend.name, problem)
        note = f"backend_error: {backend.name}: {problem}"
    elif res.status == "error":
        log.warning("backend %s failed: %s; using exact", backend.name, res.message)
        note = f"backend_error: {backend.name}: {res.message}"
    else:
        note = f"backend_infeasible: {backend.name}: {res.message}"
    if notes is not None:
        notes.append(note)
    return None


def batch_rows(batch: ConstraintBatch, rows: NDArray[np.int64]) -> ConstraintBatch:
    """The agents ``rows`` of a batch, as a batch."""
    sub: dict[str, Any] = {}
    for f in fields(batch):
        val = getattr(batch, f.name)
        if isinstance(val, np.ndarray):
            sub[f.name] = val[rows]
    return replace(batch, **sub)


def safe_horizons(batch: ConstraintBatch, v: Array, tau: float) -> tuple[Array, NDArray[np.bool_]]:
    """Safe horizon [s] of velocity v[i] for each agent of the batch, and whether each is
    clear of every VO slot for its full horizon (the check every answer gets)."""
    h = np.empty(batch.n)
    full = np.empty(batch.n, dtype=bool)
    K.safe_horizons(batch.dim, np.ascontiguousarray(v, dtype=float), batch.velocity,
                    batch.vo_pos, batch.vo_vel, batch.vo_radius, batch.vo_alpha, batch.vo_tau,
                    batch.vo_count, batch.vo_margin, tau, h, full)  # fmt: skip
    return h, full


def verify(cs: ConstraintSet, v: Array | None, tol: float) -> str | None:
    """None if ``v`` meets every row and ball within ``tol`` [m/s], else what it breaks."""
    if v is None or v.shape != (cs.dim,) or not np.all(np.isfinite(v)):
        return "no finite answer"
    viol = cs.violations(v)
    worst = int(np.argmax(viol)) if viol.size else -1
    if worst >= 0 and viol[worst] > tol:
        return f"violates {cs.labels[worst]} by {viol[worst]:.3g} m/s"
    if np.linalg.norm(v) > cs.speed_radius + tol:
        return f"exceeds the speed limit by {np.linalg.norm(v) - cs.speed_radius:.3g} m/s"
    if cs.accel_center is not None and cs.accel_radius is not None:
        excess = np.linalg.norm(v - np.asarray(cs.accel_center)) - cs.accel_radius
        if excess > tol:
            return f"exceeds the acceleration limit by {excess:.3g} m/s"
    return None


def _active(cs: ConstraintSet, v: Array) -> tuple[str, ...]:
    """Labels of the rows in use (and balls) tight at ``v`` (:func:`solver._kernels.tight`,
    the rule of both paths)."""
    b = cs.batch
    K_ = b.normals.shape[1]
    used = np.empty(K_, dtype=bool)
    at = np.empty(K_, dtype=bool)
    speed_at, accel_at = K.tight(b.normals[0], b.offsets[0], np.ascontiguousarray(v, dtype=float),
                                 b.ball_centers[0], b.ball_radii[0], int(b.n_balls[0]), ACTIVE_TOL,
                                 used, at)  # fmt: skip
    labels = [cs.labels[i] for i in np.flatnonzero(at).tolist()]
    if speed_at:
        labels.append("speed")
    if accel_at:
        labels.append("acceleration")
    return tuple(labels)


def min_time_to_collision(batch: ConstraintBatch, i: int, v: Array) -> float | None:
    """Earliest contact of agent i at velocity v [s] if the others keep their velocities
    (physical radii: the safety margin is taken off); None if there is none."""
    t = min_time_to_contact(batch.vo_pos[i], batch.vo_vel[i], batch.vo_radius[i],
                            batch.vo_margin[i], np.ascontiguousarray(v, dtype=float))  # fmt: skip
    return None if math.isinf(t) else float(t)


@dataclass(frozen=True, eq=False)
class TurnAnswer:
    """A turn-limited agent's answer: velocity [m/s], status code, safe horizon [s]."""

    velocity: Array
    status: int
    safe_horizon: float
    diagnostics: dict[str, Any]


def turn_limited_answer(
    cs: ConstraintSet, limits: TurnLimits, options: Options, backend: Backend | None
) -> TurnAnswer:
    """The answer of an agent with turn/stall/climb limits (solver/reachable.py) on its
    constraint set, solved piece by piece with the built-in exact solver, and checked
    like every other answer: ``optimal``/``grid`` only if clear for the full horizon."""
    from .backends.exact import ExactBackend

    exact = ExactBackend()

    def solve(piece: ConstraintSet) -> Array | None:
        res = exact.solve(piece)
        return res.velocity if res.status == "optimal" else None

    batch = cs.batch

    def ttc(v: Array) -> float:
        t = min_time_to_collision(batch, 0, v)
        return math.inf if t is None else t

    v_current = np.asarray(batch.velocity[0], dtype=float)
    ans = select_reachable(cs, v_current, limits, options.time_step, solve, ttc)
    diag: dict[str, Any] = dict(ans.diagnostics)
    if backend is None or backend.name != "exact":
        asked = "grid" if backend is None else backend.name
        diag["reachable_solver"] = f"solver {asked!r} does not do turn limits; answered by exact"
    v = np.asarray(ans.velocity, dtype=float)
    h, full = safe_horizons(batch, v[None, :], options.time_horizon)
    code = _REACHABLE_STATUS[ans.status]
    if code != K.STATUS_RELAXED and not bool(full[0]):
        code = K.STATUS_RELAXED
    return TurnAnswer(v, code, float(h[0]), diag)


def select_velocity(
    agent: Agent,
    neighbors: Sequence[Neighbor] = (),
    obstacles: Sequence[Obstacle] = (),
    options: Options | None = None,
) -> Selection:
    """A safe velocity for one agent.

    Args:
        agent: the agent (its dimension fixes the problem's).
        neighbors: other agents, in the order their constraints are added (matters only
            for the relaxed answer; RVO2 orders them nearest first).
        obstacles: static circles/spheres (hard constraints).
        options: method, solver, horizons and limits.

    Returns:
        The :class:`Selection`; infeasible situations give status grid/relaxed/stop.

    Raises:
        ValueError: bad input, with the field named.
    """
    t0 = time.perf_counter()
    opts = options or Options()
    registry.check_name(opts.solver)
    if opts.weights is not None and len(opts.weights) != agent.dim:
        raise ValueError(
            f"options.weights: has {len(opts.weights)} components, agent is {agent.dim}D"
        )
    if opts.method == "report" and agent.turn_limited:
        raise ValueError("options.method: 'report' does not take turn/stall/climb limits")
    if opts.method == "report":
        from .report import select_report

        if split_obstacles(obstacles)[1]:
            raise ValueError("options.method: 'report' takes circle/sphere obstacles only")
        return select_report(agent, neighbors, obstacles, opts, t0)

    backend: Backend | None = registry.resolve(opts.solver)
    if backend is not None and backend.name == "exact":
        circles, shapes = split_obstacles(obstacles)
        if not shapes:
            answer = select_builtin(agent, neighbors, circles, opts, t0)
            if answer is not None:
                return answer
    cs = build_constraints(agent, neighbors, obstacles, opts)
    if agent.turn_limited:
        limits = TurnLimits(agent.max_turn_rate, agent.min_speed, agent.max_climb_angle)
        turn = turn_limited_answer(cs, limits, opts, backend)
        return Selection(
            velocity=tuple(float(x) + 0.0 for x in turn.velocity),
            status=STATUS_BY_CODE[turn.status],
            solver="exact",
            method=opts.method,
            solve_time_us=(time.perf_counter() - t0) * 1e6,
            n_constraints=cs.n_constraints,
            safe_horizon_s=turn.safe_horizon,
            active=_active(cs, turn.velocity),
            min_time_to_collision=min_time_to_collision(cs.batch, 0, turn.velocity),
            diagnostics=turn.diagnostics,
        )
    notes: list[str] = []
    chain = run_chain(cs.batch, opts, backend, force_grid=backend is None, notes=notes)
    v = chain.velocities[0]
    status = STATUS_BY_CODE[int(chain.status[0])]
    fail = int(chain.fail_row[0])
    diag: dict[str, Any] = dict(note.split(": ", 1) for note in notes)
    if fail == K.FAIL_REGION:
        diag["infeasible"] = "speed and acceleration balls do not meet"
    elif fail < int(cs.batch.count[0]):
        diag["first_infeasible"] = cs.labels[fail]
    if bool(cs.batch.speed_raised[0]):
        diag["speed_limit_unreachable"] = SPEED_UNREACHABLE
    active = _active(cs, v)
    elapsed_us = (time.perf_counter() - t0) * 1e6
    return Selection(
        velocity=tuple(x + 0.0 for x in v.tolist()),  # + 0.0 turns -0.0 into 0.0
        status=status,
        solver=_solver_name(backend, bool(chain.answered_by[0])),
        method=opts.method,
        solve_time_us=elapsed_us,
        n_constraints=cs.n_constraints,
        safe_horizon_s=float(chain.safe_horizon[0]),
        active=active,
        min_time_to_collision=min_time_to_collision(cs.batch, 0, v),
        diagnostics=diag,
    )


#: A request without circles/spheres: its (empty) obstacle arrays, per dimension.
_NO_CIRCLES = {d: (np.zeros((1, 0, d)), np.zeros((1, 0))) for d in (2, 3)}


def select_builtin(
    agent: Agent,
    neighbors: Sequence[Any],
    circles: Sequence[Any],
    opts: Options,
    t0: float | None = None,
) -> Selection | None:
    """:func:`select_velocity` with the built-in solver and no shapes or turn limits, in one
    compiled call (:func:`solver._kernels.select_one`: the same batch builder, chain and
    tightness test as the general path); None for a non-finite answer (the general path
    brakes, and for a turn-limited agent or the report's method). ``neighbors``/``circles``:
    :class:`Neighbor`/:class:`Obstacle` or validated objects with their fields (the service
    passes its request models); ``t0``: when the selection started (``time.perf_counter``),
    for ``solve_time_us``."""
    if t0 is None:
        t0 = time.perf_counter()
    if agent.turn_limited or opts.method not in METHOD_CODE:
        return None  # the general path: the reachable set, or the report's method
    d = check_dimensions(agent, neighbors, circles)
    if opts.weights is not None and len(opts.weights) != d:
        raise ValueError(f"options.weights: has {len(opts.weights)} components, agent is {d}D")
    O = len(circles)
    if O:
        obs_pos = np.asarray([ob.position for ob in circles], dtype=float).reshape(1, O, d)
        obs_radius = np.array([[ob.radius for ob in circles]], dtype=float).reshape(1, O)
    else:
        obs_pos, obs_radius = _NO_CIRCLES[d]
    method, margin, limits, tau, obstacle_tau, dt, accel, weights, chain = _one_args(opts, d)
    v_, code, fail, horizon, count, n_limits, raised, in_use, at, speed_at, accel_at, mttc = K.select_one(
        method, body_table(agent, neighbors, d), obs_pos, obs_radius, margin, limits, tau,
        obstacle_tau, dt, accel, weights, chain, ACTIVE_TOL,
    )  # fmt: skip
    v = v_.tolist()
    if not all(map(math.isfinite, v)):
        return None
    labels = labels_of(d, n_limits, O, len(neighbors))
    diag: dict[str, Any] = {}
    if fail == K.FAIL_REGION:
        diag["infeasible"] = "speed and acceleration balls do not meet"
    elif fail < count:
        diag["first_infeasible"] = labels[fail]
    if raised:
        diag["speed_limit_unreachable"] = SPEED_UNREACHABLE
    active = [label for label, tight in zip(labels, at.tolist(), strict=False) if tight]
    if speed_at:
        active.append("speed")
    if accel_at:
        active.append("acceleration")
    return Selection(
        velocity=tuple(x + 0.0 for x in v),  # + 0.0 turns -0.0 into 0.0
        status=STATUS_BY_CODE[code],
        solver="exact",
        method=opts.method,
        solve_time_us=(time.perf_counter() - t0) * 1e6,
        n_constraints=int(np.count_nonzero(in_use)),
        safe_horizon_s=float(horizon),
        active=tuple(active),
        min_time_to_collision=None if math.isinf(mttc) else float(mttc),
        diagnostics=diag,
    )


#: :func:`_one_args` of recent options objects: (the options, d) by the options' id.
_ONE_ARGS: dict[tuple[int, int], tuple[Options, tuple[Any, ...]]] = {}


def _one_args(opts: Options, d: int) -> tuple[Any, ...]:
    """:func:`solver._kernels.select_one`'s arguments that the options alone give (method,
    pair margin, 3D limits, horizons, time step, acceleration, axis weights, the chain's
    options), built once per options object: a service's requests mostly share one
    (``app.schemas.to_options`` caches them by value)."""
    hit = _ONE_ARGS.get((id(opts), d))
    if hit is not None and hit[0] is opts:
        return hit[1]
    args = (METHOD_CODE[opts.method],
            math.nan if opts.safety_margin is None else float(opts.safety_margin),
            limit_values(opts), opts.time_horizon, opts.obstacle_tau, opts.time_step,
            math.nan if opts.max_acceleration is None else float(opts.max_acceleration),
            weight_vector(opts, d), _chain_options(opts, d, False))  # fmt: skip
    if len(_ONE_ARGS) >= 256:
        _ONE_ARGS.clear()
    _ONE_ARGS[(id(opts), d)] = (opts, args)  # the entry keeps the options (and their id)
    return args


def _solver_name(backend: Backend | None, answered: bool) -> str:
    """The backend that produced an answer: the external one only where its answer was
    used; else the built-in chain (``grid`` in the grid-first mode)."""
    if backend is None:
        return "grid"
    return backend.name if answered else "exact"


_WARM = False


def warmup() -> None:
    """Load (or compile) every kernel once, so the first real answer is not the one that
    pays for it: a 2D and a 3D problem through the whole chain. Later calls return at once."""
    global _WARM
    if _WARM:
        return
    from .obstacles import Box, Ground, Polygon

    for d in (2, 3):
        z = (0.0,) * d
        ahead = (1.0,) + (0.0,) * (d - 1)
        agent = Agent(z, ahead, ahead, 0.5, 1.0)
        near = Neighbor((1.1,) + (0.0,) * (d - 1), tuple(-x for x in ahead), 0.5, cooperative=False)
        far = Neighbor((5.0,) + (0.0,) * (d - 1), z, 0.5)
        for nbs in ([far], [near, far]):
            select_velocity(agent, nbs, [Obstacle((0.0, 3.0) + (0.0,) * (d - 2), 0.5)])
            select_velocity(agent, nbs, options=Options(solver="grid"))
        # The shapes' kernels of one agent (a gateway's geofence: no control cycle pays
        # for them). A swarm among polygons compiles its one-call kernel on first use
        # (about two minutes more here on a first start, for scenario runs and batches).
        shapes: list[Any] = (
            [Polygon(((2.0, -1.0), (3.0, -1.0), (3.0, 1.0), (2.0, 1.0))),
             Polygon(((-2.0, -3.0), (2.0, -3.0)), closed=False)]
            if d == 2 else [Box((2.5, 0.0, 0.0), (0.5, 1.0, 1.0), 0.3), Ground(-2.0)]
        )  # fmt: skip
        select_velocity(agent, [far], shapes)
    _WARM = True


@dataclass(frozen=True, eq=False)
class SwarmSelection:
    """Answers for a whole swarm (struct of arrays).

    ``safe_horizon`` (n,) [s] as :attr:`Selection.safe_horizon_s`; ``solvers`` the
    backend that produced each answer."""

    velocities: Array
    status: NDArray[np.int64]
    fail_row: NDArray[np.int64]
    neighbors: NDArray[np.int64]
    neighbor_us: float
    build_us: float
    solve_us: float
    safe_horizon: Array
    solvers: tuple[str, ...]

    @property
    def status_names(self) -> list[str]:
        return [STATUS_BY_CODE[int(c)].value for c in self.status]

    def status_counts(self) -> dict[str, int]:
        counts = np.bincount(self.status, minlength=len(STATUS_BY_CODE))
        return {s.value: int(c) for s, c in zip(STATUS_BY_CODE, counts, strict=True)}

    @property
    def solver(self) -> str:
        """The backends that answered, ``+``-joined (one name when one answered all)."""
        return "+".join(sorted(set(self.solvers))) or "none"


def _as_array(x: Any, shape: tuple[int, ...], name: str) -> Array:
    a = np.asarray(x, dtype=float)
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: must be finite")
    return a


def _no_check(x: Any, shape: tuple[int, ...], name: str) -> Array:
    return np.asarray(x, dtype=float)


def _limit_array(x: Any, n: int, name: str, validate: bool) -> Array:
    """(n,) limits with NaN / 0 meaning none (a zero array when absent)."""
    if x is None:
        return np.zeros(n)
    a = np.asarray(x, dtype=float)
    a = np.where(np.isnan(a), 0.0, a)
    if validate:
        if a.shape != (n,):
            raise ValueError(f"{name}: expected shape ({n},), got {a.shape}")
        if not np.all(np.isfinite(a)) or np.any(a < 0):
            raise ValueError(f"{name}: must be finite and non-negative (NaN or 0 for none)")
    return a


def select_velocities(
    positions: Any,
    velocities: Any,
    preferred: Any,
    radii: Any,
    max_speeds: Any,
    *,
    priorities: Any = None,
    cooperative: Any = None,
    obstacles: Any = None,
    obstacle_radii: Any = None,
    options: Options | None = None,
    neighbors: NDArray[np.int64] | None = None,
    validate: bool = True,
    shapes: Any = None,
    max_turn_rates: Any = None,
    min_speeds: Any = None,
    max_climb_angles: Any = None,
    neighbor_states: tuple[Array, Array, Array] | None = None,
) -> SwarmSelection:
    """Safe velocities for a whole swarm in one vectorised pass.

    Args:
        positions, velocities, preferred: (n, d) arrays [m], [m/s].
        radii, max_speeds: (n,) [m], [m/s]; priorities (n,) optional (default 1).
        cooperative: (n,) bools; others take all of the avoiding of a non-cooperative one.
        obstacles, obstacle_radii: (O, d) and (O,) static circles/spheres.
        shapes: polygons / boxes / polytopes / ground, as a list or a preprocessed
            :class:`solver.obstacles.Scene` (reuse one across steps).
        options: as for :func:`select_velocity`; ``neighbor_distance`` and
            ``max_neighbors`` drive the kd-tree search.
        neighbors: precomputed (n, J) neighbour indices (-1 pads), else searched here.
        validate: check shapes and finiteness (the simulator, whose arrays are its own,
            skips it on its per-step calls).
        max_turn_rates, min_speeds, max_climb_angles: (n,) turn/stall/climb limits
            [rad/s], [m/s], [rad] (NaN or 0 for none; climb 3D only); agents with any
            get the turn-limited answer (:func:`turn_limited_answer`) on their own
            constraint set after the chain, as a request would.
        neighbor_states: what each agent perceives of its neighbours instead of their
            true states (the simulator's sensing model, solver/sim/sensing.py): per slot
            of ``neighbors`` (required), ``(positions (n, J, d), velocities (n, J, d),
            extra_radius (n, J))``; the extra radius is the uncertainty margin.
    """
    opts = options or Options()
    registry.check_name(opts.solver)
    P = np.asarray(positions, dtype=float)
    if P.ndim != 2 or P.shape[1] not in (2, 3):
        raise ValueError(f"positions: expected shape (n, 2) or (n, 3), got {P.shape}")
    n, d = P.shape
    check = _as_array if validate else _no_check
    P = check(P, (n, d), "positions")
    V = check(velocities, (n, d), "velocities")
    VP = check(preferred, (n, d), "preferred")
    Rr = check(radii, (n,), "radii")
    S = check(max_speeds, (n,), "max_speeds")
    if validate and np.any(Rr <= 0):
        raise ValueError("radii: must be positive")
    if validate and np.any(S <= 0):
        raise ValueError("max_speeds: must be positive")
    prio = np.ones(n) if priorities is None else check(priorities, (n,), "priorities")
    if validate and np.any(prio <= 0):
        raise ValueError("priorities: must be positive")
    coop = np.ones(n, dtype=bool) if cooperative is None else np.asarray(cooperative, dtype=bool)
    if coop.shape != (n,):
        raise ValueError(f"cooperative: expected shape ({n},), got {coop.shape}")
    if opts.weights is not None and len(opts.weights) != d:
        raise ValueError(f"options.weights: has {len(opts.weights)} components, problem is {d}D")
    no_limits = max_turn_rates is None and min_speeds is None and max_climb_angles is None
    turn = _limit_array(max_turn_rates, n, "max_turn_rates", validate)
    stall = _limit_array(min_speeds, n, "min_speeds", validate)
    climb = _limit_array(max_climb_angles, n, "max_climb_angles", validate)
    if validate and np.any(stall > S):
        raise ValueError("min_speeds: must not exceed max_speeds")
    if validate and np.any(climb > 0) and d != 3:
        raise ValueError("max_climb_angles: only for 3D agents")
    if validate and np.any(climb > math.pi / 2):
        raise ValueError("max_climb_angles: must be at most pi/2 rad")
    limited = (np.zeros(0, dtype=np.int64) if no_limits
               else np.flatnonzero((turn > 0) | (stall > 0) | (climb > 0)))  # fmt: skip
    if obstacles is None or len(obstacles) == 0:
        OP = np.zeros((0, d))
        OR = np.zeros(0)
    else:
        OP = np.asarray(obstacles, dtype=float)
        OP = _as_array(OP, (OP.shape[0], d), "obstacles")
        OR = _as_array(obstacle_radii, (OP.shape[0],), "obstacle_radii")

    t0 = time.perf_counter()
    idx = (
        find_neighbors(P, opts.neighbor_distance, opts.max_neighbors)
        if neighbors is None
        else np.asarray(neighbors, dtype=np.int64)
    )
    t1 = time.perf_counter()
    if neighbor_states is not None and (neighbors is None or opts.method == "report"):
        raise ValueError("neighbor_states: needs neighbors, and a half-space method")
    if opts.method == "report" and limited.size:
        raise ValueError("options.method: 'report' does not take turn/stall/climb limits")
    if opts.method == "report":
        from .report import report_batch

        if as_scene(shapes, d) is not None:
            raise ValueError("options.method: 'report' takes circle/sphere obstacles only")

        v, codes, horizon = report_batch(P, V, VP, Rr, S, idx, OP, OR, opts)
        t2 = time.perf_counter()
        return SwarmSelection(v, codes, np.zeros(n, dtype=np.int64), idx, (t1 - t0) * 1e6, 0.0,
                              (t2 - t1) * 1e6, horizon, ("report",) * n)  # fmt: skip

    scene = as_scene(shapes, d)
    backend = registry.resolve(opts.solver)
    if _compiled_path(opts, bool(limited.size), backend):
        # The built-in chain alone: one compiled call builds and solves block by block.
        if neighbor_states is None and scene is None:
            selector = SwarmSelector(opts, d, Rr, S, prio, coop, OP, OR, backend is None)
            sel = selector.select(P, V, VP, idx)
        else:
            t2 = time.perf_counter()
            kw = swarm_args(P, V, VP, Rr, S, prio, coop, idx, OP, OR, opts, neighbor_states)
            sel = _compiled_selection(batch_args(opts, **kw), opts, idx, n, d, t2,
                                      _prepared(opts, n, d, backend is None),
                                      None if scene is None else (scene, P, V, Rr, S))  # fmt: skip
        if sel is not None:  # else the general path below brakes where an answer is not finite
            return replace(sel, neighbor_us=(t1 - t0) * 1e6)
    batch = swarm_batch(P, V, VP, Rr, S, prio, coop, idx, OP, OR, opts, neighbor_states)
    batch = add_scene_rows(batch, P, V, Rr, S, scene, opts)  # solver/obstacles.py
    t2 = time.perf_counter()
    chain = run_chain(batch, opts, backend, force_grid=backend is None)
    if chain.answered_by.any():
        names_l = [_solver_name(backend, bool(a)) for a in chain.answered_by]
    else:
        names_l = [_solver_name(backend, False)] * n
    for i in limited.tolist():
        lim = limits_from(turn[i], stall[i], climb[i])
        if lim is None:
            continue
        ans = turn_limited_answer(constraint_set(batch, i), lim, opts, backend)
        chain.velocities[i] = ans.velocity
        chain.status[i] = ans.status
        chain.fail_row[i] = batch.count[i]
        chain.safe_horizon[i] = ans.safe_horizon
        names_l[i] = "exact"
    t3 = time.perf_counter()
    names = tuple(names_l)
    return SwarmSelection(chain.velocities, chain.status, chain.fail_row, idx, (t1 - t0) * 1e6,
                          (t2 - t1) * 1e6, (t3 - t2) * 1e6, chain.safe_horizon, names)  # fmt: skip


def _compiled_path(opts: Options, limited: bool, backend: Backend | None) -> bool:
    """Whether a swarm's selection is the compiled one-call kind: the built-in chain (or
    the grid-first one) on half-space rows, without turn-limited agents."""
    return (not limited and opts.method in METHOD_CODE
            and (backend is None or backend.name == "exact"))  # fmt: skip


def _compiled_selection(args: tuple[Any, ...], opts: Options, idx: NDArray[np.int64], n: int,
                        d: int, t0: float, prepared: tuple[Any, ...],
                        shapes: tuple[Any, ...] | None = None) -> SwarmSelection | None:  # fmt: skip
    """:func:`solver._kernels.select_batch` on :func:`batch_args`'s ``args`` (on all of
    numba's threads from ``PARALLEL_MIN_AGENTS`` agents), with the rows of the static
    shapes of ``shapes`` = (scene, positions, velocities, radii, speed limits) and their
    safe-horizon check (:func:`shape_horizons`; among polygons, from
    ``ObstacleSet2D.GRID_MIN_AGENTS`` agents, rows, blocks and check are one call:
    :func:`solver._kernels.select_batch_polygons`); None when an answer is not finite
    (numerically degenerate input: the general path brakes those agents). ``prepared``:
    :func:`_prepared` of these options."""
    out = K.ChainOut(np.empty((n, d)), np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64),
                     np.empty(n))  # fmt: skip
    tasks, block = work_split(n)
    kernel = K.select_batch_parallel if tasks > 1 else K.select_batch
    chain_opt, grid_first, x_start, x_rows = prepared
    X = 0
    polygons = None
    if shapes is not None:
        scene, P, V, Rr, S = shapes
        if scene.set2d is not None:
            # The rows, the blocks and the contact check in one compiled call.
            padded = padded_radii(opts, Rr, S, d)
            # (args[5]: the speed limits, of the neighbours' bodies too when perceived
            # states are given: the agents' are the first n)
            polygons = scene.set2d.fused_args(row_reach(opts.obstacle_tau, args[5][:n], padded),
                                                  padded)  # fmt: skip
        if polygons is None:
            x_start, x_rows, padded = scene_rows(scene, P, V, Rr, S, opts)
            X = int(np.diff(x_start).max(initial=0))
    if polygons is not None:
        fused = K.select_batch_polygons_parallel if tasks > 1 else K.select_batch_polygons
        fused(*args, polygons, padded, _sweep_horizon(opts), _claim_limit(opts), chain_opt, out,
              tasks, block)  # fmt: skip
    else:
        kernel(*args, x_start, x_rows, X, chain_opt, out, tasks, block)
    if not np.isfinite(out.v).all():
        return None
    if shapes is not None and polygons is None:
        shape_horizons(scene, np.asarray(P, dtype=float).reshape(n, d), padded, out, opts)
    return SwarmSelection(out.v, out.status, out.fail, idx, 0.0, 0.0,
                          (time.perf_counter() - t0) * 1e6, out.horizon,
                          ("grid" if grid_first else "exact",) * n)  # fmt: skip


def work_split(n: int) -> tuple[int, int]:
    """(tasks, agents per block) of the whole-swarm selection of n agents: one task on
    one thread (below ``PARALLEL_MIN_AGENTS`` agents, or one thread allowed), else one
    per thread with blocks small enough for two per thread (load balance)."""
    tasks = threads() if parallel_for(n) else 1
    block = K.SELECT_BLOCK if tasks == 1 else min(K.SELECT_BLOCK, max(16, -(-n // (2 * tasks))))
    return tasks, block


def _prepared(opts: Options, n: int, d: int,
              grid_first: bool) -> tuple[Any, bool, NDArray[np.int64], Array]:  # fmt: skip
    """What :func:`_compiled_selection` derives from the options alone: the chain's options,
    whether the grid goes first (the ``grid`` backend), and the empty shapes' row lists of
    n agents."""
    return (_chain_options(opts, d, grid_first), grid_first, np.zeros(n + 1, dtype=np.int64),
            np.empty((0, d + 1)))  # fmt: skip


class SwarmSelector:
    """A swarm's compiled selection with what does not change between steps (radii,
    speed limits, priorities, obstacles, options) prepared once: the simulator's step
    passes positions, velocities, preferred velocities and neighbour indices only.
    Build one with :func:`swarm_selector` (which says whether the swarm qualifies)."""

    def __init__(self, opts: Options, d: int, radii: Array, max_speeds: Array,
                 priorities: Array, cooperative: NDArray[np.bool_], OP: Array, OR: Array,
                 grid_first: bool) -> None:  # fmt: skip
        n = len(radii)
        self.opts, self.n, self.d = opts, n, d
        self._static = (np.ascontiguousarray(radii, dtype=float),
                        np.ascontiguousarray(max_speeds, dtype=float),
                        np.ascontiguousarray(priorities, dtype=float),
                        np.ascontiguousarray(cooperative, dtype=np.bool_))  # fmt: skip
        self._obstacles = (np.ascontiguousarray(OP, dtype=float).reshape(-1, d),
                           np.ascontiguousarray(OR, dtype=float).reshape(-1))  # fmt: skip
        self._args: dict[int, list[Any]] = {}
        self._prepared = _prepared(opts, n, d, grid_first)

    def _base(self, J: int) -> list[Any]:
        args = self._args.get(J)
        if args is None:
            n, d = self.n, self.d
            Rr, S, prio, coop = self._static
            OP, OR = self._obstacles
            zeros = np.zeros((n, d))
            kw = swarm_args(zeros, zeros, zeros, Rr, S, prio, coop,
                            np.full((n, J), -1, dtype=np.int64), OP, OR, self.opts)  # fmt: skip
            args = self._args[J] = list(batch_args(self.opts, **kw))
        return args

    def step_args(self, J: int, tasks: int, block: int) -> tuple[Any, ...] | None:
        """The selection's arguments for :func:`solver.sim._kernels.swarm_step` with J
        neighbours per agent: :func:`solver._kernels.select_batch`'s but the positions,
        velocities, preferred velocities and neighbours (the step's own), then whether
        every agent is cooperative; None when the swarm has obstacles (their reach is
        computed per step, in Python)."""
        if len(self._obstacles[0]):
            return None
        args = self._base(J)
        chain_opt, _, x_start, x_rows = self._prepared
        return (args[0], *args[4:10], *args[11:], x_start, x_rows, 0, chain_opt, tasks, block,
                bool(self._static[3].all()))  # fmt: skip

    def select(self, P: Array, V: Array, VP: Array,
               idx: NDArray[np.int64]) -> SwarmSelection | None:  # fmt: skip
        """The swarm's answers (see :func:`select_velocities`), or None when one is not
        finite (then :func:`select_velocities` brakes those agents)."""
        t0 = time.perf_counter()
        idx = np.ascontiguousarray(idx, dtype=np.int64)
        args = self._base(idx.shape[1]).copy()
        P = np.ascontiguousarray(P, dtype=float)
        args[1] = P
        args[2] = np.ascontiguousarray(V, dtype=float)
        args[3] = np.ascontiguousarray(VP, dtype=float)
        args[10] = idx
        OP, OR = self._obstacles
        if len(OP):
            Rr, S = self._static[:2]
            args[13] = obstacle_reach(P, OP, OR, S, Rr, self.opts)
        return _compiled_selection(tuple(args), self.opts, idx, self.n, self.d, t0,
                                   self._prepared)  # fmt: skip


def swarm_selector(
    options: Options,
    radii: Any,
    max_speeds: Any,
    *,
    dim: int,
    priorities: Any = None,
    cooperative: Any = None,
    obstacles: Any = None,
    obstacle_radii: Any = None,
    shapes: Any = None,
    max_turn_rates: Any = None,
    min_speeds: Any = None,
    max_climb_angles: Any = None,
) -> SwarmSelector | None:
    """A :class:`SwarmSelector` for a swarm whose every step :func:`select_velocities`
    would answer by the compiled path (same arguments, trusted), else None."""
    n = len(radii)
    limits = [np.nan_to_num(np.asarray(a, dtype=float)) for a in
              (max_turn_rates, min_speeds, max_climb_angles) if a is not None]  # fmt: skip
    limited = any(bool(np.any(a > 0)) for a in limits)
    backend = registry.resolve(options.solver)
    if as_scene(shapes, dim) is not None or not _compiled_path(options, limited, backend):
        return None
    no_obstacles = obstacles is None or len(obstacles) == 0
    return SwarmSelector(
        options, dim, radii, max_speeds,
        np.ones(n) if priorities is None else priorities,
        np.ones(n, dtype=bool) if cooperative is None else cooperative,
        np.zeros((0, dim)) if no_obstacles else obstacles,
        np.zeros(0) if no_obstacles else obstacle_radii, backend is None,
    )  # fmt: skip


def obstacle_reach(P: Array, OP: Array, OR: Array, S: Array, Rr: Array,
                   opts: Options) -> NDArray[np.bool_]:  # fmt: skip
    """(n, O): the circles/spheres within reach of each agent over the obstacle horizon
    at full speed (RVO2's range); the others get no row."""
    gap = np.linalg.norm(OP[None, :, :] - P[:, None, :], axis=2) - OR[None, :]
    out: NDArray[np.bool_] = gap <= (opts.obstacle_tau * S + Rr)[:, None]
    return out


def swarm_batch(
    P: Array,
    V: Array,
    VP: Array,
    Rr: Array,
    S: Array,
    prio: Array,
    coop: NDArray[np.bool_],
    idx: NDArray[np.int64],
    OP: Array,
    OR: Array,
    opts: Options,
    neighbor_states: tuple[Array, Array, Array] | None = None,
) -> ConstraintBatch:
    """Constraints of every agent of a swarm from its neighbour indices; with
    ``neighbor_states`` (see :func:`select_velocities`) each neighbour slot is a body of
    its own, at its perceived state."""
    return build_batch(opts, **swarm_args(P, V, VP, Rr, S, prio, coop, idx, OP, OR, opts,
                                          neighbor_states))  # fmt: skip


def swarm_args(
    P: Array,
    V: Array,
    VP: Array,
    Rr: Array,
    S: Array,
    prio: Array,
    coop: NDArray[np.bool_],
    idx: NDArray[np.int64],
    OP: Array,
    OR: Array,
    opts: Options,
    neighbor_states: tuple[Array, Array, Array] | None = None,
) -> dict[str, Any]:
    """:func:`swarm_batch`'s bodies and obstacles, as :func:`build_batch`'s keywords."""
    n, d = P.shape
    O = OP.shape[0]
    bodies = (P, V, VP, Rr, S, prio, coop, idx)
    if neighbor_states is not None:
        bp, bv, extra = neighbor_states
        J = idx.shape[1]
        k = np.where(idx >= 0, idx, 0).ravel()
        bodies = (
            np.concatenate([P, np.asarray(bp, dtype=float).reshape(n * J, d)]),
            np.concatenate([V, np.asarray(bv, dtype=float).reshape(n * J, d)]),
            np.concatenate([VP, VP[k]]),
            np.concatenate([Rr, Rr[k] + np.asarray(extra, dtype=float).ravel()]),
            np.concatenate([S, S[k]]),
            np.concatenate([prio, prio[k]]),
            np.concatenate([coop, coop[k]]),
            np.where(idx >= 0, n + np.arange(n * J, dtype=np.int64).reshape(n, J), -1),
        )
    obs_valid = obstacle_reach(P, OP, OR, S, Rr, opts) if O else np.zeros((n, 0), dtype=bool)
    return {
        "position": bodies[0],
        "velocity": bodies[1],
        "preferred": bodies[2],
        "radius": bodies[3],
        "max_speed": bodies[4],
        "priority": bodies[5],
        "cooperative": bodies[6],
        "nbr_index": bodies[7],
        "obs_pos": np.broadcast_to(OP, (n, O, d)) if O else np.empty((n, 0, d)),
        "obs_radius": np.broadcast_to(OR, (n, O)) if O else np.empty((n, 0)),
        "obs_valid": obs_valid,
    }
