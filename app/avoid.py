"""One /avoid decision from raw JSON-like input: the logic shared by HTTP and the CLI.

The work of a request is bounded before it starts (:func:`check_work`): the fallback
grid (or the report method's lattice) is evaluated against every neighbour and obstacle,
so candidates x (neighbours + obstacles + 1) is what a request costs at worst.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import numpy as np
from pydantic import ValidationError

from app.schemas import (
    MAX_NEIGHBORS,
    AvoidBatchRequest,
    AvoidRequest,
    ObstacleIn,
    OptionsIn,
    agent_to_domain,
    format_validation_error,
    obstacles_to_domain,
    to_domain,
    to_options,
    turn_limit_arrays,
)
from solver.backends import registry
from solver.reachable import search_size
from solver.select import select_builtin, select_velocities, select_velocity
from solver.types import STATUS_BY_CODE, Options, Status

log = logging.getLogger(__name__)

#: Default bound of :func:`check_work` (the service's is ``Settings.max_avoid_work``).
MAX_AVOID_WORK = 2e7


class BadRequest(ValueError):
    """Input that cannot be answered; the message names the field."""

    def __init__(self, message: str, status_code: int = 422) -> None:
        super().__init__(message)
        self.status_code = status_code


def candidates(dim: int, options: OptionsIn, max_speed: float) -> float:
    """Velocities a fallback search may test for one agent: the grid's centre plus rings x
    directions (solver/constraints.py unit_ball_grid), or the report method's lattice of
    ``report_grid_step`` over the speed ball (solver/report.py _lattice)."""
    if options.method == "report":
        k = math.floor(max_speed / options.report_grid_step + 1e-9)
        return float(2 * k + 1) ** dim
    directions = options.grid_directions or (64 if dim == 2 else 160)
    return 1.0 + options.grid_rings * directions


def check_work(req: AvoidRequest, limit: float = MAX_AVOID_WORK) -> float:
    """The request's worst-case work; BadRequest (413) naming the options when it is
    over limit."""
    d = len(req.agent.position)
    rows = len(req.neighbors) + len(req.obstacles) + 1
    work = candidates(d, req.options, req.agent.max_speed) * rows
    if req.agent.turn_limited:
        work += search_size(d) * rows  # the turn-limited search (solver/reachable.py)
    if work > limit:
        which = (
            "options.report_grid_step (with agent.max_speed)"
            if req.options.method == "report"
            else "options.grid_rings x options.grid_directions"
        )
        raise BadRequest(
            f"{which}: {work:.3g} candidate evaluations with {rows - 1} neighbours and "
            f"obstacles exceed the limit of {limit:.3g}; use a coarser grid or fewer neighbours",
            status_code=413,
        )
    return work


def check_count(n: int, limit: int) -> None:
    """BadRequest (413) when a request's neighbours and obstacles, ``n`` together, are
    more than ``limit`` (the service's ``max_neighbors``): the one bound of /avoid, the
    console's /constraints and ``swarmvo avoid``."""
    if n > limit:
        raise BadRequest(
            f"neighbors: {n} neighbours and obstacles exceed the limit of {limit}", status_code=413
        )


def parse_request(
    data: Any, max_neighbors: int = MAX_NEIGHBORS, max_work: float = MAX_AVOID_WORK
) -> AvoidRequest:
    """A validated request whose work is bounded, or BadRequest naming the field."""
    if not isinstance(data, dict):
        raise BadRequest("body: expected a JSON object with agent, neighbors, obstacles, options")
    # Bounded before validation (its cost grows with the lists).
    lists = [data.get(key) for key in ("neighbors", "obstacles")]
    check_count(sum(len(x) for x in lists if isinstance(x, list)), max_neighbors)
    try:
        req = AvoidRequest.model_validate(data)
    except ValidationError as exc:
        raise BadRequest(format_validation_error(exc)) from None
    check_work(req, max_work)
    return req


def answer(req: AvoidRequest) -> dict[str, Any]:
    """The /avoid response for a validated request; BadRequest for semantic errors."""
    quick = _answer_builtin(req)
    if quick is not None:
        return quick
    try:
        agent, neighbors, obstacles, options = to_domain(req)
    except ValueError as exc:
        raise BadRequest(str(exc)) from None
    try:
        return select_velocity(agent, neighbors, obstacles, options).to_dict()
    except ValueError as exc:
        raise BadRequest(str(exc)) from None
    except Exception as exc:
        # A defect, not the input's fault: answer the safe behaviour and say why.
        log.exception("selection failed; answering stop")
        return stop_answer(agent.dim, options.method, f"internal error ({type(exc).__name__})")


def _answer_builtin(req: AvoidRequest) -> dict[str, Any] | None:
    """The answer of a request for the built-in solver without shapes or turn limits
    (most of them), straight from the validated request models to the one-call selection
    (:func:`solver.select.select_builtin`) without per-neighbour value objects; None for
    any other request (and for a non-finite answer: the general path brakes)."""
    t0 = time.perf_counter()
    if not all(isinstance(ob, ObstacleIn) for ob in req.obstacles):
        return None
    try:
        options = to_options(req.options)
        backend = registry.resolve(options.solver)
        if backend is None or backend.name != "exact":
            return None
        # select_builtin hands over turn-limited agents and the report's method itself.
        sel = select_builtin(agent_to_domain(req.agent), req.neighbors, req.obstacles, options,
                             t0)  # fmt: skip
    except Exception:  # bad input or a defect: the general path answers and reports it
        return None
    return None if sel is None else sel.to_dict()


def stop_answer(dim: int, method: str, reason: str) -> dict[str, Any]:
    """Hover, for when no selection could be made (the caller logs why)."""
    return {
        "velocity": [0.0] * dim,
        "status": Status.STOP.value,
        "solver": "none",
        "method": method,
        "solve_time_us": 0.0,
        "n_constraints": 0,
        "safe_horizon_s": 0.0,
        "active": [],
        "min_time_to_collision": None,
        "diagnostics": {"error": f"{reason}; hover"},
    }


def avoid(
    data: Any, max_neighbors: int = MAX_NEIGHBORS, max_work: float = MAX_AVOID_WORK
) -> dict[str, Any]:
    return answer(parse_request(data, max_neighbors, max_work))


#: Backends answered within the work limits (the others also get a time budget).
BUILTIN_SOLVERS = ("auto", "exact", "grid")


def prepare_json(
    raw: bytes, max_neighbors: int, max_work: float, method: str, solver: str
) -> tuple[int, dict[str, Any] | None, AvoidRequest | None, float]:
    """POST /avoid's raw body, parsed (by pydantic's own JSON parser) and bounded:
    ``(0, None, request, work)`` to answer, ``(code, body, None, 0)`` for a 4xx, or
    ``(0, None, None, 0)`` when the request names an external backend (the route answers
    it under its time budget). ``method``/``solver``: the service defaults."""
    try:
        req = AvoidRequest.model_validate_json(raw)
    except ValidationError as exc:
        return 422, {"detail": format_validation_error(exc)}, None, 0.0
    with_defaults(req.options, method, solver)  # the request is this call's own
    if req.options.solver not in BUILTIN_SOLVERS:
        return 0, None, None, 0.0
    try:
        check_count(len(req.neighbors) + len(req.obstacles), max_neighbors)
        return 0, None, req, check_work(req, max_work)
    except BadRequest as exc:
        return exc.status_code, {"detail": str(exc)}, None, 0.0


def answer_or_error(req: AvoidRequest) -> tuple[int, dict[str, Any]]:
    """(200, the answer) or (4xx, the error) of a prepared request."""
    try:
        return 200, answer(req)
    except BadRequest as exc:
        return exc.status_code, {"detail": str(exc)}


def decide_json(
    raw: bytes, max_neighbors: int, max_work: float, method: str, solver: str
) -> tuple[int, dict[str, Any] | None]:
    """(HTTP status, body) of POST /avoid for a raw body, parsed here rather than on the
    service's event loop (app/service/pool.py runs it in a worker process for large
    bodies); ``(0, None)`` when the request names an external backend, which the route
    answers under its time budget instead."""
    code, body, req, _work = prepare_json(raw, max_neighbors, max_work, method, solver)
    if req is None:
        return code, body
    return answer_or_error(req)


def with_defaults(options: OptionsIn, method: str, solver: str) -> OptionsIn:
    """The service's default method and solver where a request names none, set in place
    (the request is the caller's own)."""
    given = options.model_fields_set
    if "method" not in given:
        options.method = method  # type: ignore[assignment]
    if "solver" not in given:
        options.solver = solver
    return options


def check_batch(
    req: AvoidBatchRequest,
    max_agents: int,
    max_neighbors: int,
    max_work: float,
    method: str,
    solver: str,
) -> tuple[Options, float]:
    """POST /avoid/batch's bounds and options for a validated request: (options, work),
    or BadRequest (413/422) naming the field. ``method``/``solver``: the service defaults."""
    if len(req.agents) > max_agents:
        raise BadRequest(f"agents: {len(req.agents)} agents exceed the limit of {max_agents}", 413)
    if len(req.obstacles) > max_neighbors:
        raise BadRequest(
            f"obstacles: {len(req.obstacles)} exceed the limit of {max_neighbors}", 413
        )
    try:
        opts = to_options(with_defaults(req.options, method, solver))
        registry.resolve(opts.solver)
    except ValueError as exc:
        raise BadRequest(str(exc)) from None
    work = batch_work(req, opts)
    if work > max_work:
        raise BadRequest(
            f"agents: {len(req.agents)} agents x options.max_neighbors x the fallback grid "
            f"(options.grid_rings x options.grid_directions) is {work:.3g} candidate "
            f"evaluations, over the limit of {max_work:.3g}",
            413,
        )
    return opts, work


def prepare_batch_json(
    raw: bytes, max_agents: int, max_neighbors: int, max_work: float, method: str, solver: str
) -> tuple[int, dict[str, Any] | None, AvoidBatchRequest | None, Options | None, float]:
    """POST /avoid/batch's raw body, parsed by pydantic's own JSON parser (no Python
    objects in between) and bounded as the route bounds it: ``(0, None, request, options,
    work)`` to answer, or ``(code, {"detail": ...}, None, None, 0)`` for a 4xx."""
    try:
        req = AvoidBatchRequest.model_validate_json(raw)
    except ValidationError as exc:
        return 422, {"detail": format_validation_error(exc)}, None, None, 0.0
    try:
        opts, work = check_batch(req, max_agents, max_neighbors, max_work, method, solver)
    except BadRequest as exc:
        return exc.status_code, {"detail": str(exc)}, None, None, 0.0
    return 0, None, req, opts, work


def batch_work(req: AvoidBatchRequest, opts: Options) -> float:
    """Worst-case cost of a swarm request: every agent searching its fallback grid."""
    n = len(req.agents)
    d = len(req.agents[0].position)
    k = min(opts.max_neighbors, n - 1)
    rows = k + len(req.obstacles) + 1
    top = max(a.max_speed for a in req.agents)
    limited = sum(1 for a in req.agents if a.turn_limited)
    return (n * candidates(d, req.options, top) + limited * search_size(d)) * rows


#: Status names by code (solver.types.STATUS_BY_CODE), for answers by the thousand.
_STATUS_NAMES = [s.value for s in STATUS_BY_CODE]


def answer_swarm(req: AvoidBatchRequest, opts: Options) -> dict[str, Any]:
    """The /avoid/batch body (AvoidBatchResponse), inline or in a worker process."""
    d = len(req.agents[0].position)
    zero = [0.0] * d
    t0 = time.perf_counter()
    try:
        circles, scene = obstacles_to_domain(req.obstacles, d)  # app/schemas.py
    except ValueError as exc:
        raise BadRequest(str(exc)) from None
    try:
        res = select_velocities(
            [a.position for a in req.agents], [a.velocity or zero for a in req.agents],
            [a.preferred_velocity for a in req.agents], [a.radius for a in req.agents],
            [a.max_speed for a in req.agents], priorities=[a.priority for a in req.agents],
            cooperative=[a.cooperative for a in req.agents],
            obstacles=[o.position for o in circles] or None,
            obstacle_radii=[o.radius for o in circles] or None, options=opts, shapes=scene,
            **turn_limit_arrays(req.agents),
        )  # fmt: skip
        velocities = res.velocities
        names = [_STATUS_NAMES[c] for c in res.status.tolist()]
        horizons = res.safe_horizon.tolist()
        solver_name = res.solver
        counts = res.status_counts()
        nb_us, build_us = res.neighbor_us, res.build_us
    except ValueError as exc:
        raise BadRequest(str(exc)) from None
    except Exception:
        log.exception("swarm selection failed; every agent answers stop")
        velocities = np.zeros((len(req.agents), d))
        names = [Status.STOP.value] * len(req.agents)
        horizons = [0.0] * len(req.agents)
        solver_name = "none"
        counts = {s.value: 0 for s in Status} | {Status.STOP.value: len(req.agents)}
        nb_us = build_us = 0.0
    elapsed = (time.perf_counter() - t0) * 1e6
    vel = (np.asarray(velocities, dtype=float) + 0.0).tolist()  # + 0.0: no -0.0 in JSON
    return {
        "answers": [
            {"id": a.id, "velocity": v, "status": s, "safe_horizon_s": h}
            for a, v, s, h in zip(req.agents, vel, names, horizons, strict=True)
        ],
        "status_counts": counts,
        "solver": solver_name,
        "method": opts.method,
        "solve_time_us": elapsed,
        "neighbor_us": nb_us,
        "build_us": build_us,
    }
