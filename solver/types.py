"""Value types of the velocity selection core: agents, neighbours, options, answers.

Units: positions [m], velocities [m/s], times [s], accelerations [m/s^2]. The dimension
of a problem is the length of its vectors, 2 or 3; in 3D the third axis is up (z up).
Every constructor validates its input and raises ``ValueError`` naming the field.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

# Defaults and bounds of Options (and METHODS/FALLBACKS) are defined in option_table.py.
from .option_table import FALLBACKS, METHODS, OPTION, OPTIONS, default


class Status(str, Enum):
    """How an answer was obtained, from best to worst."""

    # Each answer is checked before it is labelled: optimal and grid answers are clear of
    # every VO (reciprocal for cooperative neighbours) for the full horizon.
    OPTIMAL = "optimal"  # the QP/SOCP was feasible: nearest velocity to the preferred one
    GRID = "grid"  # QP infeasible; a grid candidate clear of every VO for the full horizon
    RELAXED = "relaxed"  # anything weaker: a shorter safe horizon or a least-violation answer
    STOP = "stop"  # brake towards hover as hard as the limits allow (nothing safer found)


STATUS_BY_CODE = (Status.OPTIMAL, Status.GRID, Status.RELAXED, Status.STOP)


def trusted(cls: Any, **fields: Any) -> Any:
    """An instance of a frozen value class from fields already validated elsewhere (the
    HTTP edge validates with pydantic): skips ``__post_init__``'s checks. Vectors must be
    tuples of floats of one dimension; numbers in range."""
    obj = object.__new__(cls)
    values = _defaults_of(cls).copy()
    values.update(fields)
    if hasattr(obj, "__dict__"):
        # A frozen dataclass's fields live in its __dict__: one fresh dict, set as it is.
        object.__setattr__(obj, "__dict__", values)
    else:  # pragma: no cover - slotted classes
        for name, value in values.items():
            object.__setattr__(obj, name, value)
    return obj


@functools.cache
def _defaults_of(cls: Any) -> dict[str, Any]:
    """{name: default} of every field of a dataclass (the request path builds many;
    callers copy it)."""
    return {f.name: f.default for f in dataclasses.fields(cls)}


def vector(value: Any, name: str, dim: int | None = None) -> tuple[float, ...]:
    """A tuple of 2 or 3 finite floats, or ValueError naming ``name``."""
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        try:
            value = list(value)
        except TypeError:
            raise ValueError(f"{name}: expected a list of 2 or 3 numbers") from None
    if len(value) not in (2, 3):
        raise ValueError(f"{name}: expected 2 or 3 numbers, got {len(value)}")
    out = []
    for i, item in enumerate(value):
        if isinstance(item, bool) or not isinstance(item, (int, float)):
            try:
                item = float(item)
            except (TypeError, ValueError):
                raise ValueError(f"{name}[{i}]: not a number") from None
        f = float(item)
        if not math.isfinite(f):
            raise ValueError(f"{name}[{i}]: must be finite, got {f}")
        out.append(f)
    if dim is not None and len(out) != dim:
        raise ValueError(f"{name}: has {len(out)} components but the problem is {dim}D")
    return tuple(out)


def positive(value: Any, name: str, *, allow_zero: bool = False, allow_inf: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name}: not a number")
    f = float(value)
    if math.isnan(f) or (math.isinf(f) and not (allow_inf and f > 0)):
        raise ValueError(f"{name}: must be finite, got {f}")
    if f < 0.0 or (f == 0.0 and not allow_zero):
        raise ValueError(f"{name}: must be {'non-negative' if allow_zero else 'positive'}, got {f}")
    return f


def _optional_positive(value: Any, name: str) -> float | None:
    return None if value is None else positive(value, name)


@dataclass(frozen=True)
class Agent:
    """The agent choosing a velocity.

    Attributes:
        position: [m].
        velocity: current velocity [m/s].
        preferred_velocity: where it wants to go [m/s].
        radius: physical radius [m].
        max_speed: speed limit [m/s].
        priority: relative priority (> 0, default 1); of a pair, the agent with the
            higher priority takes the smaller share of the avoiding (rescue runs first).
        max_turn_rate: heading change bound [rad/s] (fixed-wing); None for none.
        min_speed: stall speed [m/s] (0, the default, for none); at most max_speed.
        max_climb_angle: flight-path angle bound [rad] in (0, pi/2], 3D only; None for none.
    """

    position: tuple[float, ...]
    velocity: tuple[float, ...]
    preferred_velocity: tuple[float, ...]
    radius: float
    max_speed: float
    priority: float = 1.0
    max_turn_rate: float | None = None
    min_speed: float = 0.0
    max_climb_angle: float | None = None

    def __post_init__(self) -> None:
        pos = vector(self.position, "agent.position")
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "velocity", vector(self.velocity, "agent.velocity", len(pos)))
        object.__setattr__(
            self,
            "preferred_velocity",
            vector(self.preferred_velocity, "agent.preferred_velocity", len(pos)),
        )
        object.__setattr__(self, "radius", positive(self.radius, "agent.radius"))
        object.__setattr__(self, "max_speed", positive(self.max_speed, "agent.max_speed"))
        object.__setattr__(self, "priority", positive(self.priority, "agent.priority"))
        object.__setattr__(
            self, "max_turn_rate", _optional_positive(self.max_turn_rate, "agent.max_turn_rate")
        )
        stall = positive(self.min_speed, "agent.min_speed", allow_zero=True)
        if stall > self.max_speed:
            raise ValueError(f"agent.min_speed: {stall} exceeds agent.max_speed {self.max_speed}")
        object.__setattr__(self, "min_speed", stall)
        climb = _optional_positive(self.max_climb_angle, "agent.max_climb_angle")
        if climb is not None and len(pos) != 3:
            raise ValueError("agent.max_climb_angle: only for 3D agents")
        if climb is not None and climb > math.pi / 2:
            raise ValueError(f"agent.max_climb_angle: must be at most pi/2 rad, got {climb}")
        object.__setattr__(self, "max_climb_angle", climb)

    @property
    def dim(self) -> int:
        return len(self.position)

    @property
    def turn_limited(self) -> bool:
        """Whether any of the turn-rate, stall-speed or climb-angle limits is set."""
        return (
            self.max_turn_rate is not None or self.min_speed > 0 or self.max_climb_angle is not None
        )


@dataclass(frozen=True)
class Neighbor:
    """Another agent (disc/sphere) nearby.

    Attributes:
        position: [m]. velocity: [m/s]. radius: [m].
        cooperative: whether it runs the same avoidance (then each side takes a share
            of the avoiding); a non-cooperative one is avoided entirely by the agent.
        priority: its priority (see :class:`Agent`), default 1.
        responsibility: explicit share of the avoiding taken by the agent for this pair
            (0 < r <= 1); overrides cooperative/priority.
        max_speed: its speed limit [m/s], for the pair's default safety margin; None:
            taken as the agent's own.
    """

    position: tuple[float, ...]
    velocity: tuple[float, ...]
    radius: float
    cooperative: bool = True
    priority: float = 1.0
    responsibility: float | None = None
    max_speed: float | None = None

    def __post_init__(self) -> None:
        pos = vector(self.position, "neighbor.position")
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "velocity", vector(self.velocity, "neighbor.velocity", len(pos)))
        object.__setattr__(self, "radius", positive(self.radius, "neighbor.radius"))
        object.__setattr__(self, "priority", positive(self.priority, "neighbor.priority"))
        if self.responsibility is not None:
            r = positive(self.responsibility, "neighbor.responsibility")
            if r > 1.0:
                raise ValueError(f"neighbor.responsibility: must be in (0, 1], got {r}")
            object.__setattr__(self, "responsibility", r)
        if self.max_speed is not None:
            object.__setattr__(self, "max_speed", positive(self.max_speed, "neighbor.max_speed"))


@dataclass(frozen=True)
class Obstacle:
    """A static circle (2D) or sphere (3D): a hard constraint, never relaxed."""

    position: tuple[float, ...]
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", vector(self.position, "obstacle.position"))
        object.__setattr__(self, "radius", positive(self.radius, "obstacle.radius"))


@dataclass(frozen=True)
class Options:
    """How to select a velocity.

    Attributes:
        method: ``orca`` (default), ``vo``, ``rvo`` or ``report``.
        solver: a backend name or ``auto`` (see ``swarmvo solvers``).
        time_horizon: tau of the agent VOs [s].
        obstacle_time_horizon: tau of the static obstacle VOs [s]; default time_horizon.
        time_step: control period [s]: the cut-off used once two agents overlap, and the
            step over which max_acceleration applies.
        safety_margin: added to every combined radius [m], used exactly when given; None
            (default) derives it from the time step, speed limits, radii and dimension (see
            :func:`solver.constraints.discretisation_margin`).
        max_acceleration: bound on |v - v_current| / time_step [m/s^2] (a ball around
            the current velocity); None for no bound.
        max_vertical_speed: bound on |v_z| in 3D [m/s].
        altitude_min, altitude_max: keep z + v_z * time_horizon within these [m] (3D).
        weights: per-axis weights of the distance to the preferred velocity.
        fallback: the steps tried when the QP is infeasible, always in the order
            ``shorten`` (the QP with halved horizons down to one time step), ``grid``,
            ``relaxed`` (RVO2's least violation), then braking; ``brake`` also replaces
            any answer that is not clear for the full horizon by braking when braking
            stays clear longer. ``("relaxed",)`` is RVO2's rule; the default
            (``DEFAULT_FALLBACK``) was chosen from benchmarks/safety/defaults.md.
        grid_rings, grid_directions: resolution of the fallback grid search.
        neighbor_distance [m] (inf: unlimited), max_neighbors: neighbour search of the
            swarm path.
        report_radius_factor, report_extension [m/s], report_grid_step [m/s]: the source
            report's 1.5x radius, cone extension and candidate spacing.
    """

    method: str = default("method")
    solver: str = default("solver")
    time_horizon: float = default("time_horizon")
    obstacle_time_horizon: float | None = default("obstacle_time_horizon")
    time_step: float = default("time_step")
    safety_margin: float | None = default("safety_margin")
    max_acceleration: float | None = default("max_acceleration")
    max_vertical_speed: float | None = default("max_vertical_speed")
    altitude_min: float | None = default("altitude_min")
    altitude_max: float | None = default("altitude_max")
    weights: tuple[float, ...] | None = default("weights")
    fallback: tuple[str, ...] = default("fallback")
    grid_rings: int = default("grid_rings")
    grid_directions: int = default("grid_directions")
    neighbor_distance: float = default("neighbor_distance")
    max_neighbors: int = default("max_neighbors")
    report_radius_factor: float = default("report_radius_factor")
    report_extension: float = default("report_extension")
    report_grid_step: float = default("report_grid_step")

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"options.method: unknown method {self.method!r}; one of {METHODS}")
        if not isinstance(self.solver, str) or not self.solver:
            raise ValueError("options.solver: expected a backend name")
        for name in ("time_horizon", "time_step"):
            object.__setattr__(self, name, positive(getattr(self, name), f"options.{name}"))
        object.__setattr__(
            self,
            "neighbor_distance",
            positive(self.neighbor_distance, "options.neighbor_distance", allow_inf=True),
        )
        for name in ("obstacle_time_horizon", "max_acceleration", "max_vertical_speed"):
            object.__setattr__(
                self, name, _optional_positive(getattr(self, name), f"options.{name}")
            )
        for name in ("report_radius_factor", "report_grid_step"):
            object.__setattr__(self, name, positive(getattr(self, name), f"options.{name}"))
        object.__setattr__(
            self,
            "report_extension",
            positive(self.report_extension, "options.report_extension", allow_zero=True),
        )
        if self.safety_margin is not None:
            object.__setattr__(
                self,
                "safety_margin",
                positive(self.safety_margin, "options.safety_margin", allow_zero=True),
            )
        for name in ("altitude_min", "altitude_max"):
            v = getattr(self, name)
            if v is not None:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ValueError(f"options.{name}: must be a finite number")
                object.__setattr__(self, name, float(v))
        if (
            self.altitude_min is not None
            and self.altitude_max is not None
            and self.altitude_min >= self.altitude_max
        ):
            raise ValueError("options.altitude_min: must be below options.altitude_max")
        if self.weights is not None:
            w = vector(self.weights, "options.weights")
            if any(x <= 0.0 for x in w):
                raise ValueError("options.weights: every weight must be positive")
            object.__setattr__(self, "weights", w)
        fb = tuple(self.fallback)
        for f in fb:
            if f not in FALLBACKS:
                raise ValueError(f"options.fallback: unknown step {f!r}; use {FALLBACKS}")
        if len(set(fb)) != len(fb):
            raise ValueError("options.fallback: a step is listed twice")
        object.__setattr__(self, "fallback", fb)
        for name in ("grid_rings", "grid_directions", "max_neighbors"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"options.{name}: must be an integer in {OPTION[name].interval()}")
        for spec in OPTIONS:  # the bounds of every number: solver/option_table.py
            spec.check(getattr(self, spec.name))

    @property
    def obstacle_tau(self) -> float:
        return self.obstacle_time_horizon if self.obstacle_time_horizon else self.time_horizon


@dataclass(frozen=True)
class Selection:
    """One agent's answer.

    Attributes:
        velocity: the selected velocity [m/s].
        status: how it was obtained (:class:`Status`).
        solver: the backend asked for the QP (``exact`` when the built-in solver stood in
            for a failed or wrong external one; ``grid`` for the grid-first mode); the
            status says which step of the fallback chain produced the velocity.
        method: the VO method used.
        solve_time_us: wall time of the selection, constraint building included [us].
        n_constraints: half-spaces in the problem (limits, obstacles, neighbours).
        active: labels of the constraints tight at the answer (``neighbor:2``, ``speed``...).
        safe_horizon_s: how long the answer is collision-free [s] if non-cooperative
            neighbours (and obstacles) keep their velocity and cooperative ones take their
            share of the avoiding, capped at the time horizon (equal to it for
            optimal/grid answers).
        min_time_to_collision: earliest collision at this velocity if everything else
            keeps its velocity [s]; None when there is none.
        diagnostics: anything else worth knowing (backend notes, first infeasible row).
    """

    velocity: tuple[float, ...]
    status: Status
    solver: str
    method: str
    solve_time_us: float
    n_constraints: int
    safe_horizon_s: float
    active: tuple[str, ...] = ()
    min_time_to_collision: float | None = None
    diagnostics: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "velocity": list(self.velocity),
            "status": self.status.value,
            "solver": self.solver,
            "method": self.method,
            "solve_time_us": round(self.solve_time_us, 3),
            "n_constraints": self.n_constraints,
            "safe_horizon_s": self.safe_horizon_s,
            "active": list(self.active),
            "min_time_to_collision": self.min_time_to_collision,
            "diagnostics": self.diagnostics,
        }
