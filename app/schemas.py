"""HTTP/CLI schemas (pydantic v2) and their conversion to the solver's value types.

Validation happens here, at the edge: finite numbers only, vectors of 2 or 3 numbers,
one dimension per request, positive radii and speeds, bounded list sizes. Errors are
reported as ``field.path: message`` strings.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Iterable, Sequence
from functools import lru_cache
from typing import Annotated, Any, Literal

import numpy as np
import orjson
from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    model_validator,
)

from solver.option_table import LIMIT, OPTION
from solver.types import Agent, Neighbor, Obstacle, Options, Status, trusted

# Strict numbers: JSON true/false and numeric strings are refused, integers are accepted.
Finite = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-LIMIT, le=LIMIT)]
Vec = Annotated[list[Finite], Field(min_length=2, max_length=3)]
PosFloat = Annotated[float, Field(strict=True, gt=0, le=LIMIT, allow_inf_nan=False)]
StrictInt = Annotated[int, Field(strict=True)]
StrictBool = Annotated[bool, Field(strict=True)]

#: Default cap on neighbours + obstacles of one request (the service's is a setting).
MAX_NEIGHBORS = 1000

#: The methods of solver/option_table.py METHODS, spelled for the type checker and the
#: schema; tests/app/test_options_drift.py checks that the two agree.
Method = Literal["orca", "vo", "rvo", "report"]
Fallback = Literal["shorten", "grid", "relaxed", "brake"]


def option(name: str) -> Any:
    """The pydantic Field of option ``name``: default, bounds and description from
    solver/option_table.py (the one definition)."""
    spec = OPTION[name]
    bounds: dict[str, Any] = {}
    if spec.kind in ("float", "int", "floats"):
        if spec.lo is not None:
            bounds["gt" if spec.lo_open else "ge"] = spec.lo
        if spec.hi is not None:
            bounds["le"] = spec.hi
    doc = f"{spec.doc} {spec.unit}".strip() + (" (3D only)" if spec.only_3d else "")
    default = list(spec.default) if isinstance(spec.default, tuple) else spec.default
    if spec.kind == "floats":
        # Bounds apply to each weight (see OptionsIn.weights), not to the list.
        return Field(default, description=doc, min_length=2, max_length=3)
    if spec.kind == "choices":
        return Field(default, description=doc, max_length=len(spec.choices))
    if spec.kind == "str":
        return Field(default, description=doc, max_length=64, min_length=1)
    return Field(default, description=doc, **bounds)


def check_dimension(
    d: int, ref: str, vectors: Iterable[tuple[str, Sequence[float] | None]]
) -> None:
    """ValueError naming the first vector whose length is not the dimension d (of ref)."""
    for name, vec in vectors:
        if vec is not None and len(vec) != d:
            raise ValueError(f"{name}: has {len(vec)} components but {ref} has {d}")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


TurnRate = Annotated[float, Field(strict=True, gt=0, le=LIMIT, allow_inf_nan=False)]
StallSpeed = Annotated[float, Field(strict=True, ge=0, le=LIMIT, allow_inf_nan=False)]
ClimbAngle = Annotated[float, Field(strict=True, gt=0, le=math.pi / 2, allow_inf_nan=False)]


class TurnLimitsIn(_Model):
    """Fixed-wing limits of an agent (solver/reachable.py); all absent: a holonomic agent."""

    max_turn_rate: TurnRate | None = Field(None, description="[rad/s] heading change bound")
    min_speed: StallSpeed = Field(0.0, description="[m/s] stall speed, at most max_speed")
    max_climb_angle: ClimbAngle | None = Field(
        None, description="[rad] flight-path angle bound, in (0, pi/2] (3D only)"
    )

    @model_validator(mode="after")
    def _turn_limits(self) -> TurnLimitsIn:
        if not self.min_speed and self.max_climb_angle is None:
            return self  # nothing to check (the usual agent)
        max_speed = getattr(self, "max_speed", math.inf)
        if self.min_speed > max_speed:
            raise ValueError(f"min_speed: {self.min_speed} exceeds max_speed {max_speed}")
        position = getattr(self, "position", ())
        if self.max_climb_angle is not None and len(position) != 3:
            raise ValueError("max_climb_angle: only for 3D agents")
        return self

    @property
    def turn_limited(self) -> bool:
        return bool(self.max_turn_rate or self.min_speed or self.max_climb_angle)


def turn_limit_arrays(agents: Sequence[TurnLimitsIn]) -> dict[str, Any]:
    """The swarm call's (select_velocities, SwarmSpec) turn/stall/climb arrays, NaN for
    none; empty when no agent has any, so that holonomic swarms take the unchanged path."""
    if not any(a.max_turn_rate or a.min_speed or a.max_climb_angle for a in agents):
        return {}
    nan = math.nan
    return {
        "max_turn_rates": np.array([a.max_turn_rate or nan for a in agents]),
        "min_speeds": np.array([a.min_speed for a in agents]),
        "max_climb_angles": np.array([a.max_climb_angle or nan for a in agents]),
    }


class AgentIn(TurnLimitsIn):
    position: Vec = Field(description="[m]", examples=[[0.0, 0.0]])
    velocity: Vec | None = Field(None, description="current velocity [m/s]; default zero")
    preferred_velocity: Vec = Field(description="[m/s]", examples=[[1.0, 0.0]])
    radius: PosFloat = Field(description="[m]", examples=[0.5])
    max_speed: PosFloat = Field(description="[m/s]", examples=[2.0])
    priority: PosFloat = Field(1.0, description="higher takes less of the avoiding")


class NeighborIn(_Model):
    position: Vec = Field(description="[m]")
    velocity: Vec | None = Field(None, description="[m/s]; default zero")
    radius: PosFloat = Field(description="[m]")
    cooperative: StrictBool = True
    priority: PosFloat = 1.0
    responsibility: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] | None = Field(
        None, description="agent's share of the avoiding for this pair; overrides the rest"
    )
    max_speed: PosFloat | None = Field(
        None, description="[m/s] its speed limit, for the default margin; default the agent's"
    )


class ObstacleIn(_Model):
    type: Literal["circle", "sphere"] | None = Field(None, description="absent: circle/sphere")
    position: Vec = Field(description="[m]")
    radius: PosFloat = Field(description="[m]")


# ---------------------------------------------------------------------------------------
# Obstacle shapes (solver/obstacles.py): polygons (2D), boxes, polytopes, ground (3D).
# The request's `obstacles` is a union discriminated by `type` (absent = circle/sphere).

#: Largest vertex / half-space count of one obstacle.
MAX_SHAPE_POINTS = 1000
#: Largest total of polygon/polytope vertices and half-spaces in one request (RVO2's
#: obstacle tree is built per request; its build is cubic in the worst case, ~1 s here).
MAX_REQUEST_SHAPE_POINTS = 500
Vec2 = Annotated[list[Finite], Field(min_length=2, max_length=2)]
Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
Row4 = Annotated[list[Finite], Field(min_length=4, max_length=4)]


class PolygonIn(_Model):
    type: Literal["polygon"]
    vertices: Annotated[list[Vec2], Field(min_length=2, max_length=MAX_SHAPE_POINTS)] = Field(
        description="[m], counter-clockwise as in RVO2's addObstacle"
    )
    closed: StrictBool = Field(
        True, description="false: an open polyline (a wall, both sides solid)"
    )


class BoxIn(_Model):
    type: Literal["box"]
    center: Vec3 = Field(description="[m]")
    half_size: Annotated[list[PosFloat], Field(min_length=3, max_length=3)] = Field(
        description="[m]"
    )
    yaw: Finite = Field(0.0, description="rotation about z [rad]")


class PolytopeIn(_Model):
    type: Literal["polytope"]
    vertices: Annotated[list[Vec3], Field(min_length=4, max_length=MAX_SHAPE_POINTS)] | None = (
        Field(None, description="[m]; the convex hull")
    )
    halfspaces: Annotated[list[Row4], Field(min_length=4, max_length=MAX_SHAPE_POINTS)] | None = (
        Field(None, description="rows [a, b, c, d]: a x + b y + c z <= d")
    )

    @model_validator(mode="after")
    def _one_form(self) -> PolytopeIn:
        if (self.vertices is None) == (self.halfspaces is None):
            raise ValueError("give exactly one of vertices or halfspaces")
        return self


class GroundIn(_Model):
    type: Literal["ground"]
    height: Finite = Field(0.0, description="floor z >= height [m]")


def _obstacle_tag(v: Any) -> str:
    t = v.get("type") if isinstance(v, dict) else getattr(v, "type", None)
    return "circle" if t in (None, "circle", "sphere") else str(t)


ObstacleAny = Annotated[
    Annotated[ObstacleIn, Tag("circle")]
    | Annotated[PolygonIn, Tag("polygon")]
    | Annotated[BoxIn, Tag("box")]
    | Annotated[PolytopeIn, Tag("polytope")]
    | Annotated[GroundIn, Tag("ground")],
    Discriminator(_obstacle_tag),
]
_SHAPE_DIM = {"polygon": 2, "box": 3, "polytope": 3, "ground": 3}


def shape_points(obstacles: Sequence[Any]) -> int:
    """Vertices and half-spaces of all the shapes (the work of preprocessing them)."""
    total = 0
    for ob in obstacles:
        for name in ("vertices", "halfspaces"):
            total += len(getattr(ob, name, None) or ())
    return total


def shape_dimension_errors(
    obstacles: Sequence[Any], d: int, limit: int = MAX_REQUEST_SHAPE_POINTS
) -> list[tuple[str, Any]]:
    """(field, vector) pairs of the circle obstacles for check_dimension; raises
    ValueError for a shape of the other dimension or too many shape vertices."""
    total = shape_points(obstacles)
    if total > limit:
        raise ValueError(
            f"obstacles: {total} polygon/polytope vertices and half-spaces exceed the limit of {limit}"
        )
    vecs: list[tuple[str, Any]] = []
    for i, ob in enumerate(obstacles):
        if isinstance(ob, ObstacleIn):
            vecs.append((f"obstacles.{i}.position", ob.position))
        elif _SHAPE_DIM[ob.type] != d:
            raise ValueError(
                f"obstacles.{i}.type: a {ob.type} is {_SHAPE_DIM[ob.type]}D, the problem is {d}D"
            )
    return vecs


def obstacle_to_domain(ob: Any) -> Any:
    """A solver obstacle (solver.types.Obstacle or a solver.obstacles shape); ValueError
    naming the field for geometry pydantic cannot check (flat or unbounded polytopes)."""
    from solver.obstacles import Box, Ground, Polygon, Polytope

    if isinstance(ob, ObstacleIn):
        return trusted(Obstacle, position=tuple(ob.position), radius=ob.radius)
    if isinstance(ob, PolygonIn):
        return Polygon(tuple(tuple(v) for v in ob.vertices), ob.closed)
    if isinstance(ob, BoxIn):
        return Box(tuple(ob.center), tuple(ob.half_size), ob.yaw)
    if isinstance(ob, PolytopeIn):
        if ob.vertices is not None:
            return Polytope(vertices=tuple(tuple(v) for v in ob.vertices))
        return Polytope(halfspaces=tuple(tuple(r) for r in ob.halfspaces or ()))
    return Ground(ob.height)


def obstacles_to_domain(obstacles: Sequence[Any], dim: int) -> tuple[list[Any], Any]:
    """Circle obstacles and a preprocessed solver.obstacles.Scene (None without shapes)."""
    from solver.obstacles import Scene, split_obstacles

    circles, shapes = split_obstacles([obstacle_to_domain(o) for o in obstacles])
    try:
        scene = Scene(shapes, dim) if shapes else None
    except ValueError as exc:
        raise ValueError(str(exc).replace("obstacle:", "obstacles:")) from None
    return circles, scene


# ---------------------------------------------------------------------------------------

_Weight = Annotated[float, Field(strict=True, gt=0, le=LIMIT, allow_inf_nan=False)]
_Num = Annotated[float, Field(strict=True, allow_inf_nan=False)]


class OptionsIn(_Model):
    """Selection options; every default and bound comes from solver/option_table.py."""

    method: Method = option("method")
    solver: str = option("solver")
    time_horizon: _Num = option("time_horizon")
    obstacle_time_horizon: _Num | None = option("obstacle_time_horizon")
    time_step: _Num = option("time_step")
    safety_margin: _Num | None = option("safety_margin")
    max_acceleration: _Num | None = option("max_acceleration")
    max_vertical_speed: _Num | None = option("max_vertical_speed")
    altitude_min: _Num | None = option("altitude_min")
    altitude_max: _Num | None = option("altitude_max")
    weights: list[_Weight] | None = option("weights")
    fallback: list[Fallback] = option("fallback")
    grid_rings: StrictInt = option("grid_rings")
    grid_directions: StrictInt = option("grid_directions")
    report_radius_factor: _Num = option("report_radius_factor")
    report_extension: _Num = option("report_extension")
    report_grid_step: _Num = option("report_grid_step")

    def check_dimension(self, d: int, ref: str) -> None:
        """ValueError naming the first 3D-only option set in a 2D problem."""
        if d == 3:
            return
        for name in ONLY_3D:
            if getattr(self, name) is not None:
                raise ValueError(
                    f"options.{name}: only meaningful in 3D, but {ref} has {d} components"
                )


ONLY_3D = tuple(o.name for o in OPTION.values() if o.only_3d)


class AvoidRequest(_Model):
    agent: AgentIn
    neighbors: list[NeighborIn] = Field(default_factory=list)
    obstacles: list[ObstacleAny] = Field(default_factory=list)
    options: OptionsIn = Field(default_factory=OptionsIn)

    @model_validator(mode="after")
    def _one_dimension(self) -> AvoidRequest:
        d = len(self.agent.position)
        a = self.agent
        if (
            not self.obstacles
            and (a.velocity is None or len(a.velocity) == d)
            and len(a.preferred_velocity) == d
            and (self.options.weights is None or len(self.options.weights) == d)
            and all(
                len(nb.position) == d and (nb.velocity is None or len(nb.velocity) == d)
                for nb in self.neighbors
            )
        ):
            # The usual request, all of one dimension: no field names to build.
            self.options.check_dimension(d, "agent.position")
            return self
        vecs: list[tuple[str, Sequence[float] | None]] = [
            ("agent.velocity", self.agent.velocity),
            ("agent.preferred_velocity", self.agent.preferred_velocity),
        ]
        for i, nb in enumerate(self.neighbors):
            vecs += [
                (f"neighbors.{i}.position", nb.position),
                (f"neighbors.{i}.velocity", nb.velocity),
            ]
        vecs += shape_dimension_errors(self.obstacles, len(self.agent.position))
        vecs.append(("options.weights", self.options.weights))
        check_dimension(len(self.agent.position), "agent.position", vecs)
        self.options.check_dimension(len(self.agent.position), "agent.position")
        return self

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "agent": {
                        "position": [0.0, 0.0],
                        "velocity": [1.0, 0.0],
                        "preferred_velocity": [1.0, 0.0],
                        "radius": 0.5,
                        "max_speed": 2.0,
                    },
                    "neighbors": [{"position": [5.0, 0.0], "velocity": [-1.0, 0.0], "radius": 0.5}],
                    "options": {"method": "orca", "time_horizon": 5.0},
                }
            ]
        },
    )


class AvoidResponse(BaseModel):
    velocity: list[float] = Field(description="selected velocity [m/s]")
    status: Status
    solver: str
    method: str
    solve_time_us: float
    n_constraints: int
    safe_horizon_s: float = Field(
        description="[s] collision-free for this long if non-cooperative neighbours keep "
        "their velocity and cooperative ones take their share; the time horizon for "
        "optimal/grid answers"
    )
    active: list[str]
    min_time_to_collision: float | None = Field(description="[s]; null when none")
    diagnostics: dict[str, Any]


def agent_to_domain(a: AgentIn) -> Agent:
    """The solver Agent of a validated request agent."""
    return trusted(
        Agent,
        position=tuple(a.position),
        velocity=tuple(a.velocity) if a.velocity else (0.0,) * len(a.position),
        preferred_velocity=tuple(a.preferred_velocity),
        radius=a.radius,
        max_speed=a.max_speed,
        priority=a.priority,
        max_turn_rate=a.max_turn_rate,
        min_speed=a.min_speed,
        max_climb_angle=a.max_climb_angle,
    )


def to_domain(req: AvoidRequest) -> tuple[Agent, list[Neighbor], list[Any], Options]:
    """Solver value types from a validated request (may raise ValueError naming a field).

    The request was validated by pydantic (finite, in range, one dimension), so the value
    objects are built without re-checking every number (``solver.types.trusted``)."""
    agent = agent_to_domain(req.agent)
    zero = (0.0,) * agent.dim
    neighbors = [
        trusted(
            Neighbor,
            position=tuple(nb.position),
            velocity=tuple(nb.velocity) if nb.velocity else zero,
            radius=nb.radius,
            cooperative=nb.cooperative,
            priority=nb.priority,
            responsibility=nb.responsibility,
            max_speed=nb.max_speed,
        )
        for nb in req.neighbors
    ]
    obstacles = [obstacle_to_domain(ob) for ob in req.obstacles]  # circles and shapes
    return agent, neighbors, obstacles, to_options(req.options)


def to_options(o: OptionsIn) -> Options:
    """Solver options from request options (swarm options carry the neighbour search).

    Most requests repeat the same options: the validated Options are cached by value,
    looked up by the JSON of the fields' values in their declared order (a model's
    ``__dict__``; finite numbers, strings and lists of them, so equal JSON is equal
    values)."""
    swarm = isinstance(o, SwarmOptionsIn)
    try:
        key = (orjson.dumps(o.__dict__), swarm)
    except TypeError:  # not JSON (an integer beyond 64 bits): by value alone
        key = None
    hit = None if key is None else _BY_JSON.get(key)
    if hit is None:
        items = tuple((k, tuple(v) if isinstance(v, list) else v) for k, v in o.__dict__.items())
        hit = _options(items, swarm)
        if key is not None:
            if len(_BY_JSON) >= 256:
                _BY_JSON.clear()
            _BY_JSON[key] = hit
    return hit


#: :func:`to_options`' lookup: (the fields' JSON, swarm options) -> Options.
_BY_JSON: dict[tuple[bytes, bool], Options] = {}


@lru_cache(maxsize=256)
def _options(items: tuple[tuple[str, Any], ...], swarm: bool) -> Options:
    o = dict(items)
    keys = {f.name for f in dataclasses.fields(Options)}
    if not swarm:
        o.pop("neighbor_distance", None)
        o.pop("max_neighbors", None)
    return Options(**{k: v for k, v in o.items() if k in keys})


_FIELD_MSG = re.compile(r"^(max_turn_rate|min_speed|max_climb_angle): ")


def format_errors(errors: Iterable[Any]) -> str:
    """``field.path: message; ...`` from pydantic's (or FastAPI's) error list."""
    parts = []
    for err in errors:
        if err.get("type") == "json_invalid":
            parts.append(
                f"body: not valid JSON ({err.get('ctx', {}).get('error', 'decode error')})"
            )
            continue
        loc = ".".join(str(x) for x in err.get("loc", ()) if x != "body")
        if not loc and err.get("type") != "value_error":
            loc = "body"  # the body itself has the wrong type
        # A model-level check (no location) names its field in its own message.
        msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
        if loc and _FIELD_MSG.match(msg):
            # A model check naming one of the model's own fields: "agent.min_speed: ...".
            parts.append(f"{loc}.{msg}")
            continue
        parts.append(f"{loc}: {msg}" if loc and not msg.startswith(loc) else msg)
    return "; ".join(parts) or "invalid body"


def format_validation_error(exc: ValidationError) -> str:
    return format_errors(exc.errors())


class SwarmAgentIn(TurnLimitsIn):
    id: str | StrictInt  # strict: JSON true/false and 1.0 are not ids
    position: Vec
    velocity: Vec | None = None
    preferred_velocity: Vec
    radius: PosFloat
    max_speed: PosFloat
    cooperative: StrictBool = True
    priority: PosFloat = 1.0


class SwarmOptionsIn(OptionsIn):
    """Request options plus the server-side neighbour search."""

    neighbor_distance: _Num = option("neighbor_distance")
    max_neighbors: StrictInt = option("max_neighbors")


class AvoidBatchRequest(_Model):
    agents: Annotated[list[SwarmAgentIn], Field(min_length=1)]
    obstacles: list[ObstacleAny] = Field(default_factory=list)
    options: SwarmOptionsIn = Field(default_factory=SwarmOptionsIn)

    @model_validator(mode="after")
    def _one_dimension(self) -> AvoidBatchRequest:
        d = len(self.agents[0].position)
        ids = {str(a.id) for a in self.agents}
        if (
            len(ids) == len(self.agents)
            and not self.obstacles
            and (self.options.weights is None or len(self.options.weights) == d)
            and all(
                len(a.position) == d
                and len(a.preferred_velocity) == d
                and (a.velocity is None or len(a.velocity) == d)
                for a in self.agents
            )
        ):
            # The usual swarm, ids unique and all of one dimension: no field names to build.
            self.options.check_dimension(d, "agents.0.position")
            return self
        seen: set[str] = set()
        vecs: list[tuple[str, Sequence[float] | None]] = []
        for i, a in enumerate(self.agents):
            if str(a.id) in seen:
                raise ValueError(f"agents.{i}.id: duplicate id {a.id!r}")
            seen.add(str(a.id))
            vecs += [(f"agents.{i}.position", a.position), (f"agents.{i}.velocity", a.velocity),
                     (f"agents.{i}.preferred_velocity", a.preferred_velocity)]  # fmt: skip
        vecs += shape_dimension_errors(self.obstacles, len(self.agents[0].position))
        vecs.append(("options.weights", self.options.weights))
        check_dimension(len(self.agents[0].position), "agents.0.position", vecs)
        self.options.check_dimension(len(self.agents[0].position), "agents.0.position")
        return self

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "agents": [
                        {
                            "id": "a",
                            "position": [0, 0],
                            "velocity": [1, 0],
                            "preferred_velocity": [1, 0],
                            "radius": 0.5,
                            "max_speed": 2,
                        },
                        {
                            "id": "b",
                            "position": [5, 0],
                            "velocity": [-1, 0],
                            "preferred_velocity": [-1, 0],
                            "radius": 0.5,
                            "max_speed": 2,
                        },
                    ],
                    "options": {
                        "time_horizon": 5.0,
                        "neighbor_distance": 15.0,
                        "max_neighbors": 10,
                    },
                }
            ]
        },
    )


class SwarmAnswer(BaseModel):
    id: str | int
    velocity: list[float]
    status: Status
    safe_horizon_s: float = Field(description="[s], as in the /avoid response")


class AvoidBatchResponse(BaseModel):
    answers: list[SwarmAnswer]
    status_counts: dict[str, int]
    solver: str = Field(description="the backend(s) that produced the answers, '+'-joined")
    method: str
    solve_time_us: float = Field(description="whole swarm: neighbours, constraints, solve")
    neighbor_us: float
    build_us: float = Field(
        description="constraint building timed on its own; 0 when the built-in solver "
        "builds and solves block by block in one compiled call (then in solve_time_us)"
    )


class JobLinks(BaseModel):
    self: str
    files: dict[str, str]


#: Job states, spelled for the schema; app/service/jobs.py STATES is the definition and
#: tests/app/test_options_drift.py checks that the two agree.
JobState = Literal["queued", "running", "done", "failed", "cancelled", "interrupted"]


class JobOut(BaseModel):
    id: str
    state: JobState
    name: str | None = None
    created: str = Field(description="ISO 8601 UTC, e.g. 2026-01-02T03:04:05.678Z")
    started: str | None = Field(None, description="ISO 8601 UTC")
    finished: str | None = Field(None, description="ISO 8601 UTC")
    progress: dict[str, int]
    summary: dict[str, Any] | None = None
    error: str | None = None
    links: JobLinks


class JobAccepted(BaseModel):
    id: str
    state: JobState
    runs: int
    url: str
