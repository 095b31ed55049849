"""From VOs to constraint sets: half-spaces (VO/RVO/ORCA, limits) and speed/acceleration balls.

Building is separate from solving: :func:`build_batch` turns a whole swarm's pairs into
struct-of-arrays (:class:`ConstraintBatch`) with numpy, vectorised over agents and
pairs; :func:`build_constraints` does the same for one agent and its explicit neighbours
and returns an inspectable :class:`ConstraintSet`.

Half-space convention: ``normal . v >= offset`` with a unit normal. Row layout of one
agent: ``[limits | obstacles | neighbours]``; limits and obstacles are hard, neighbours
soft. Rows that are not in use are padding (``normal = 0, offset = -1``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._geom_kernels import (
    METHOD_ORCA,
    METHOD_RVO,
    METHOD_VO,
    batch_arrays,
    pair_margin,
)
from .obstacles import add_shape_rows, row_labels, split_obstacles
from .types import Agent, Neighbor, Obstacle, Options

Array = NDArray[np.float64]

LIMIT_LABELS_3D = ("vertical_up", "vertical_down", "altitude_min", "altitude_max")


@dataclass(frozen=True, eq=False)
class ConstraintBatch:
    """Constraints of n agents, in the arrays the kernels consume.

    Shapes: ``normals`` (n, K, d), ``offsets`` (n, K), ``ball_centers`` (n, 2, d),
    ``ball_radii`` (n, 2), ``weights``/``preferred``/``velocity`` (n, d); the exact VO
    data of the grid search and the safe-horizon check ``vo_pos``/``vo_vel`` (n, J, d),
    ``vo_radius`` (combined radius plus margin; 0 marks padding), ``vo_tau`` and
    ``vo_alpha`` (the share of the avoiding the slot assumes is the agent's) (n, J),
    ``vo_margin`` (the pair's safety margin [m]) (n, J), obstacles first, then neighbours.
    With static shapes (:func:`solver.obstacles.add_scene_rows`), ``scene`` is theirs and
    ``scene_pos`` (n, d) / ``scene_radius`` (n,) (radius plus margin) are what the safe
    horizon checks against them, and ``scene_rows`` their rows' columns.
    """

    dim: int
    normals: Array
    offsets: Array
    count: NDArray[np.int64]
    n_limits: NDArray[np.int64]
    n_hard: NDArray[np.int64]
    ball_centers: Array
    ball_radii: Array
    n_balls: NDArray[np.int64]
    weights: Array
    preferred: Array
    velocity: Array
    vo_pos: Array
    vo_vel: Array
    vo_radius: Array
    vo_tau: Array
    vo_alpha: Array
    vo_count: NDArray[np.int64]
    vo_margin: Array
    n_obstacles: int
    speed_raised: NDArray[np.bool_]
    scene: Any = None
    scene_pos: Array | None = None
    scene_radius: Array | None = None
    scene_rows: tuple[int, int] = (0, 0)  # the shapes' rows: columns [start, stop)

    @property
    def n(self) -> int:
        return int(self.normals.shape[0])


@dataclass(frozen=True, eq=False)
class ConstraintSet:
    """One agent's constraint set, with a label per row, for inspection and backends."""

    batch: ConstraintBatch
    labels: tuple[str, ...]
    max_speed: float
    accel_center: tuple[float, ...] | None
    accel_radius: float | None

    @property
    def dim(self) -> int:
        return self.batch.dim

    @property
    def normals(self) -> Array:
        return self.batch.normals[0]

    @property
    def offsets(self) -> Array:
        return self.batch.offsets[0]

    @property
    def n_hard(self) -> int:
        return int(self.batch.n_hard[0])

    @property
    def active_rows(self) -> NDArray[np.bool_]:
        """Rows that are in use (not padding)."""
        return np.any(self.normals != 0.0, axis=1)

    @property
    def hard(self) -> NDArray[np.bool_]:
        return np.arange(self.normals.shape[0]) < self.n_hard

    @property
    def preferred(self) -> Array:
        return self.batch.preferred[0]

    @property
    def weights(self) -> Array:
        return self.batch.weights[0]

    @property
    def speed_radius(self) -> float:
        """Radius of the speed ball actually used (raised above max_speed only when the
        current velocity could not otherwise reach it within one step)."""
        return float(self.batch.ball_radii[0, 0])

    def halfspaces(self) -> list[tuple[str, Array, float, bool]]:
        """(label, unit normal, offset, hard) for every row in use: normal . v >= offset."""
        act = self.active_rows
        return [
            (self.labels[i], self.normals[i].copy(), float(self.offsets[i]), bool(self.hard[i]))
            for i in range(len(self.labels))
            if act[i]
        ]

    @property
    def n_constraints(self) -> int:
        return int(self.active_rows.sum())

    def violations(self, v: Sequence[float] | Array) -> Array:
        """offset - normal . v per row (positive: violated) [m/s]; padding rows give -1."""
        return self.offsets - self.normals @ np.asarray(v, dtype=float)


METHOD_CODE = {"orca": METHOD_ORCA, "vo": METHOD_VO, "rvo": METHOD_RVO}


def discretisation_margin(options: Options, max_speed: Array, radius: Array, dim: int = 2) -> Array:
    """The default margin [m] of ``dim``-D agents with speed limits ``max_speed`` [m/s]
    and radii ``radius`` [m] paired with their like (``options.safety_margin`` exactly
    when given); the rule of a pair is :func:`solver._geom_kernels.pair_margin`."""
    if dim not in (2, 3):
        raise ValueError(f"dim: must be 2 or 3, got {dim}")
    fixed = math.nan if options.safety_margin is None else options.safety_margin
    return np.array([pair_margin(fixed, s, s, r, r, options.time_step, dim)
                     for s, r in zip(np.ravel(max_speed), np.ravel(radius), strict=True)])  # fmt: skip


def build_batch(options: Options, **bodies: Any) -> ConstraintBatch:
    """Constraint arrays for n agents, each with up to J neighbours and O obstacles, from
    :func:`batch_args`'s keywords (the bodies, neighbour indices and obstacles)."""
    args = batch_args(options, **bodies)
    return batch_of(np.shape(bodies["position"])[1], int(np.shape(bodies["obs_pos"])[1]),
                    batch_arrays(*args))  # fmt: skip


def batch_args(
    options: Options,
    *,
    position: Array,
    velocity: Array,
    preferred: Array,
    radius: Array,
    max_speed: Array,
    priority: Array,
    cooperative: NDArray[np.bool_],
    nbr_index: NDArray[np.int64],
    obs_pos: Array,
    obs_radius: Array,
    obs_valid: NDArray[np.bool_],
    nbr_resp: Array | None = None,
) -> tuple[Any, ...]:
    """The arguments of :func:`solver._geom_kernels.batch_arrays` (and of the compiled
    whole-swarm selection, which takes the same ones).

    The bodies ``position``, ``velocity``, ``preferred``, ``radius``, ``priority`` and
    ``cooperative`` and ``max_speed`` are (m, ...) arrays; the first n (``nbr_index``
    (n, J), indices into the bodies, -1 pads) are the agents whose rows are built. A
    swarm passes itself (m = n); one request passes the agent and its neighbours (n = 1),
    so both go through the same row rule (:func:`solver._geom_kernels.neighbor_rows`).
    ``nbr_resp`` (n, J): explicit shares of the avoiding, NaN where none. Obstacles:
    ``obs_*`` (n, O, d) or (n, O).
    """
    if options.method not in ("orca", "vo", "rvo"):
        raise ValueError(f"options.method: {options.method!r} has no half-space form")
    d = np.shape(position)[1]
    if options.weights and len(options.weights) != d:
        raise ValueError(f"options.weights: has {len(options.weights)} components, problem is {d}D")
    n, J = np.shape(nbr_index)
    return (
        METHOD_CODE[options.method], np.ascontiguousarray(position, dtype=float),
        np.ascontiguousarray(velocity, dtype=float), np.ascontiguousarray(preferred, dtype=float),
        np.ascontiguousarray(radius, dtype=float), np.ascontiguousarray(max_speed, dtype=float),
        math.nan if options.safety_margin is None else float(options.safety_margin),
        np.ascontiguousarray(priority, dtype=float),
        np.ascontiguousarray(cooperative, dtype=np.bool_),
        np.full((n, J), np.nan) if nbr_resp is None else np.ascontiguousarray(nbr_resp, dtype=float),
        np.ascontiguousarray(nbr_index, dtype=np.int64),
        np.ascontiguousarray(obs_pos, dtype=float), np.ascontiguousarray(obs_radius, dtype=float),
        np.ascontiguousarray(obs_valid, dtype=np.bool_), limit_values(options),
        options.time_horizon, options.obstacle_tau, options.time_step, _nan_if_none(options.max_acceleration),
        weight_vector(options, d),
    )  # fmt: skip


def limit_values(options: Options) -> tuple[float, float, float]:
    """(vertical speed, altitude floor, altitude ceiling) of the 3D limit rows, NaN: none."""
    return (_nan_if_none(options.max_vertical_speed), _nan_if_none(options.altitude_min),
            _nan_if_none(options.altitude_max))  # fmt: skip


def weight_vector(options: Options, d: int) -> Array:
    """The per-axis weights (d,) of the objective (ones by default)."""
    return np.asarray(options.weights, dtype=float) if options.weights else np.ones(d)


def _nan_if_none(x: float | None) -> float:
    return math.nan if x is None else float(x)


#: The fields of a ConstraintBatch in the order :func:`batch_arrays` returns them.
_BATCH_FIELDS = ("normals", "offsets", "count", "n_limits", "n_hard", "ball_centers",
                 "ball_radii", "n_balls", "weights", "preferred", "velocity", "vo_pos",
                 "vo_vel", "vo_radius", "vo_tau", "vo_alpha", "vo_count", "vo_margin",
                 "speed_raised")  # fmt: skip


def batch_of(d: int, n_obstacles: int, arrays: tuple[Any, ...]) -> ConstraintBatch:
    """The ConstraintBatch of :func:`batch_arrays`'s arrays (``n_obstacles`` circles/spheres)."""
    return ConstraintBatch(dim=d, n_obstacles=n_obstacles,
                           **dict(zip(_BATCH_FIELDS, arrays, strict=True)))  # fmt: skip


def check_dimensions(
    agent: Agent, neighbors: Sequence[Neighbor], obstacles: Sequence[Obstacle]
) -> int:
    d = agent.dim
    for i, nb in enumerate(neighbors):
        if len(nb.position) != d:
            raise ValueError(
                f"neighbors[{i}].position: has {len(nb.position)} components, agent is {d}D"
            )
    for i, ob in enumerate(obstacles):
        if len(ob.position) != d:
            raise ValueError(
                f"obstacles[{i}].position: has {len(ob.position)} components, agent is {d}D"
            )
    return d


def build_constraints(
    agent: Agent,
    neighbors: Sequence[Neighbor] = (),
    obstacles: Sequence[Obstacle] = (),
    options: Options | None = None,
) -> ConstraintSet:
    """The constraint set of one agent, neighbours in the order given: a swarm of the
    agent (body 0) and its neighbours, through the swarm path's row rule. Obstacles are
    circles/spheres and the shapes of :mod:`solver.obstacles` (hard rows after the limits)."""
    opts = options or Options()
    # Polygons, boxes, polytopes, ground: rows from solver.obstacles (hook below).
    obstacles, shapes = split_obstacles(obstacles)
    d = check_dimensions(agent, neighbors, obstacles)
    J = len(neighbors)
    O = len(obstacles)
    table = body_table(agent, neighbors, d)
    c = 3 * d
    batch = build_batch(
        opts,
        position=table[:, 0:d],
        velocity=table[:, d : 2 * d],
        preferred=table[:, 2 * d : c],
        radius=table[:, c],
        max_speed=table[:, c + 1],
        priority=table[:, c + 2],
        cooperative=table[:, c + 3] != 0.0,
        nbr_index=np.arange(1, J + 1, dtype=np.int64).reshape(1, J),
        nbr_resp=table[1:, c + 4].reshape(1, J),
        obs_pos=np.asarray([ob.position for ob in obstacles], dtype=float).reshape(1, O, d),
        obs_radius=np.array([[ob.radius for ob in obstacles]], dtype=float).reshape(1, O),
        obs_valid=np.ones((1, O), dtype=bool),
    )
    return add_shape_rows(constraint_set(batch, 0), agent, shapes, opts)


def body_table(agent: Agent, neighbors: Sequence[Neighbor], d: int) -> Array:
    """One request's bodies (the agent first, then its neighbours) as one (J + 1, 3 d + 5)
    table, converted in one call (a request's cost is mostly per-call overhead, not
    arithmetic). Columns: position, velocity, preferred velocity, radius, speed limit,
    priority, cooperative (0/1), share of the avoiding (NaN: none). The neighbours may be
    any validated objects with :class:`Neighbor`'s fields (a velocity of None is zero)."""
    nan = math.nan
    top = agent.max_speed
    zero = (0.0,) * d
    # One flat list, then one conversion (cheaper than a list of rows).
    flat = [*agent.position, *(agent.velocity or zero), *agent.preferred_velocity,
            agent.radius, top, agent.priority, 1.0, nan]  # fmt: skip
    for nb in neighbors:
        flat += nb.position
        flat += nb.velocity or zero
        flat += zero
        flat += (nb.radius, top if nb.max_speed is None else nb.max_speed, nb.priority,
                 1.0 if nb.cooperative else 0.0,
                 nan if nb.responsibility is None else nb.responsibility)  # fmt: skip
    return np.array(flat, dtype=float).reshape(len(neighbors) + 1, 3 * d + 5)


@lru_cache(maxsize=1024)
def labels_of(dim: int, n_limits: int, n_obstacles: int, n_neighbors: int) -> tuple[str, ...]:
    """The row labels of one agent: the limits (and any rows of polygon/box/polytope
    obstacles, solver/obstacles.py), the circles/spheres, the neighbours."""
    return (
        row_labels(n_limits, LIMIT_LABELS_3D[: 4 if dim == 3 else 0])
        + tuple(f"obstacle:{k}" for k in range(n_obstacles))
        + tuple(f"neighbor:{k}" for k in range(n_neighbors))
    )


def constraint_set(batch: ConstraintBatch, i: int) -> ConstraintSet:
    """Agent i of a batch as a :class:`ConstraintSet` (rows labelled by kind and slot):
    the one way a set is made, for a request and for an agent of a swarm alike."""
    if batch.n == 1 and i == 0:
        one = batch
    else:
        sub: dict[str, Any] = {}
        for f in fields(batch):
            val = getattr(batch, f.name)
            if isinstance(val, np.ndarray):
                sub[f.name] = val[i : i + 1]
        one = replace(batch, **sub)
    L = int(batch.n_limits[i])
    O = batch.n_obstacles
    J = int(batch.count[i]) - L - O
    labels = labels_of(batch.dim, L, O, J)
    accel = int(batch.n_balls[i]) == 2
    return ConstraintSet(
        batch=one,
        labels=labels,
        max_speed=float(batch.ball_radii[i, 0]),
        accel_center=tuple(float(x) for x in batch.ball_centers[i, 1]) if accel else None,
        accel_radius=float(batch.ball_radii[i, 1]) if accel else None,
    )


# ----------------------------------------------------------------- discretisations


@lru_cache(maxsize=32)
def unit_directions(dim: int, count: int) -> Array:
    """Evenly spread unit vectors: a regular polygon (2D) or a Fibonacci sphere (3D)."""
    i = np.arange(count, dtype=float)
    if dim == 2:
        t = 2.0 * np.pi * i / count
        out = np.stack([np.cos(t), np.sin(t)], axis=1)
    else:
        z = 1.0 - 2.0 * (i + 0.5) / count
        r = np.sqrt(1.0 - z * z)
        phi = np.pi * (3.0 - math.sqrt(5.0)) * i
        out = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=32)
def unit_ball_grid(dim: int, rings: int, directions: int = 0) -> Array:
    """Candidate points in the unit disc/ball for the grid search: the centre and
    ``rings`` concentric rings of ``directions`` points (default 64 in 2D, 160 in 3D)."""
    m = directions or (64 if dim == 2 else 160)
    u = unit_directions(dim, m)
    pts = [np.zeros((1, dim))]
    for k in range(1, rings + 1):
        pts.append(u * (k / rings))
    out = np.ascontiguousarray(np.concatenate(pts))
    out.setflags(write=False)
    return out


@lru_cache(maxsize=16)
def speed_polytope(dim: int, facets: int) -> tuple[Array, float]:
    """Unit normals U and offset h with ``{v : U v <= h r}`` inside the ball of radius r.

    2D: the regular ``facets``-gon inscribed in the circle, ``h = cos(pi / facets)``.
    3D: ``facets`` Fibonacci normals, scaled so that the furthest vertex touches the
    sphere. ``1 - h`` is the largest fraction of speed lost to the approximation.
    """
    U = unit_directions(dim, facets)
    if dim == 2:
        return U, math.cos(math.pi / facets)
    from scipy.spatial import HalfspaceIntersection

    hs = np.hstack([U, -np.ones((facets, 1))])
    verts = HalfspaceIntersection(hs, np.zeros(3)).intersections
    rho = float(np.max(np.linalg.norm(verts, axis=1)))
    return U, 1.0 / rho
