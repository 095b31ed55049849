"""Static obstacles beyond circles and spheres: polygons (2D), boxes, polytopes, ground (3D).

Types (every constructor validates and raises ``ValueError`` naming the field):

* :class:`solver.types.Obstacle` — a circle (2D) or sphere (3D), as before.
* :class:`Polygon` — 2D vertex list, counter-clockwise for a solid polygon as in RVO2's
  ``addObstacle``; ``closed=False`` is an open polyline (a wall: both sides are solid).
* :class:`Box` — 3D, centre, half sizes and a yaw about z [rad].
* :class:`Polytope` — 3D convex hull of vertices, or the bounded intersection of
  half-spaces ``a x + b y + c z <= d``.
* :class:`Ground` — 3D floor ``z >= height``.

2D polygons give RVO2's obstacle ORCA exactly (:mod:`solver._obstacle_kernels`): the
edges are processed as RVO2's ``processObstacles`` does (the same binary space
partition, splitting the same edges), so one-step answers equal RVO2's.

3D obstacles (no library has them) give one half-space each, a conservative
linearisation of the truncated velocity obstacle of the Minkowski sum polytope ⊕ ball(R):
with q the polytope point nearest the agent at gap d and u the unit vector from q to the
agent, the polytope lies in ``{x : u.(x - q) <= 0}`` (q is the projection), so the sum lies
in ``{x : u.(x - q) <= R}``; every velocity with ``u . v >= (R - d) / tau`` keeps the agent
out of it for the whole horizon tau. It is exact for the ground and for a face seen head
on, and conservative elsewhere (it also forbids some velocities that would pass beside
a corner). Overlapping agents are pushed out within one time step, as RVO2 does.

Rows are hard and come right after the limit rows: ``[limits | shape rows | circles |
neighbours]``; the grid fallback tests them as exact half-spaces, like the limits.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import _obstacle_kernels as OK
from .neighbors import parallel_for, threads
from .types import Obstacle, Options, positive, vector

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Largest number of vertices / half-spaces of one obstacle (bounds the work of hulls).
MAX_VERTICES = 10_000
#: Largest number of obstacle edges (2D) or polytopes (3D) in one scene.
MAX_EDGES = 100_000


def _points(value: Any, name: str, dim: int, minimum: int) -> tuple[tuple[float, ...], ...]:
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise ValueError(f"{name}: expected a list of points")
    if len(value) < minimum:
        raise ValueError(f"{name}: needs at least {minimum} points, got {len(value)}")
    if len(value) > MAX_VERTICES:
        raise ValueError(f"{name}: at most {MAX_VERTICES} points")
    return tuple(vector(p, f"{name}[{i}]", dim) for i, p in enumerate(value))


@dataclass(frozen=True)
class Polygon:
    """A 2D polygon (counter-clockwise, as RVO2) or, with ``closed=False``, a polyline.

    Attributes:
        vertices: [m], at least 2; a closed polygon of 2 vertices is a segment (RVO2).
        closed: False for an open polyline (both sides solid, e.g. a wall).
    """

    vertices: tuple[tuple[float, ...], ...]
    closed: bool = True

    def __post_init__(self) -> None:
        v = _points(self.vertices, "obstacle.vertices", 2, 2)
        object.__setattr__(self, "vertices", v)
        if not isinstance(self.closed, bool):
            raise ValueError("obstacle.closed: expected true or false")
        for i in range(len(v)):
            j = (i + 1) % len(v)
            if (i + 1 < len(v) or self.closed) and v[i] == v[j]:
                raise ValueError(f"obstacle.vertices[{j}]: repeats the previous vertex")

    def ring(self) -> list[tuple[float, ...]]:
        """The vertex loop RVO2 gets: the polyline there and back when open."""
        v = list(self.vertices)
        if self.closed or len(v) == 2:
            return v
        return v + v[-2:0:-1]


@dataclass(frozen=True)
class Box:
    """A 3D box: ``center`` [m], ``half_size`` [m] (all > 0), ``yaw`` about z [rad]."""

    center: tuple[float, ...]
    half_size: tuple[float, ...]
    yaw: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", vector(self.center, "obstacle.center", 3))
        hs = vector(self.half_size, "obstacle.half_size", 3)
        for i, h in enumerate(hs):
            positive(h, f"obstacle.half_size[{i}]")
        object.__setattr__(self, "half_size", hs)
        if isinstance(self.yaw, bool) or not isinstance(self.yaw, (int, float)):
            raise ValueError("obstacle.yaw: not a number")
        if not math.isfinite(self.yaw):
            raise ValueError("obstacle.yaw: must be finite")
        object.__setattr__(self, "yaw", float(self.yaw))

    def corners(self) -> Array:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hx, hy, hz = self.half_size
        local = np.array([[x, y, z] for x in (-hx, hx) for y in (-hy, hy) for z in (-hz, hz)])
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        out: Array = local @ rot.T + np.asarray(self.center)
        return out


@dataclass(frozen=True)
class Polytope:
    """A 3D convex polytope: hull of ``vertices`` or intersection of ``halfspaces``
    (rows ``[a, b, c, d]`` meaning ``a x + b y + c z <= d``); exactly one of the two."""

    vertices: tuple[tuple[float, ...], ...] | None = None
    halfspaces: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self) -> None:
        if (self.vertices is None) == (self.halfspaces is None):
            raise ValueError("obstacle: a polytope needs exactly one of vertices or halfspaces")
        if self.vertices is not None:
            object.__setattr__(self, "vertices", _points(self.vertices, "obstacle.vertices", 3, 4))
        else:
            hs = self.halfspaces
            if isinstance(hs, (str, bytes)) or not isinstance(hs, Sequence) or len(hs) < 4:
                raise ValueError("obstacle.halfspaces: needs at least 4 rows [a, b, c, d]")
            if len(hs) > MAX_VERTICES:
                raise ValueError(f"obstacle.halfspaces: at most {MAX_VERTICES} rows")
            rows = []
            for i, r in enumerate(hs):
                if isinstance(r, (str, bytes)) or not isinstance(r, Sequence) or len(r) != 4:
                    raise ValueError(f"obstacle.halfspaces[{i}]: expected [a, b, c, d]")
                vals = tuple(float(x) for x in r)
                if not all(math.isfinite(x) for x in vals):
                    raise ValueError(f"obstacle.halfspaces[{i}]: must be finite")
                if math.hypot(*vals[:3]) == 0.0:
                    raise ValueError(f"obstacle.halfspaces[{i}]: the normal is zero")
                rows.append(vals)
            object.__setattr__(self, "halfspaces", tuple(rows))

    def hull_points(self) -> Array:
        if self.vertices is not None:
            return np.asarray(self.vertices, dtype=float)
        from scipy.optimize import linprog
        from scipy.spatial import HalfspaceIntersection

        H = np.asarray(self.halfspaces, dtype=float)
        norms = np.linalg.norm(H[:, :3], axis=1)
        # Chebyshev centre: the interior point furthest from every face.
        res = linprog(
            np.array([0.0, 0.0, 0.0, -1.0]),
            A_ub=np.hstack([H[:, :3], norms[:, None]]),
            b_ub=H[:, 3],
            bounds=[(None, None)] * 3 + [(0.0, None)],
        )
        if res.status == 3:
            raise ValueError("obstacle.halfspaces: do not bound a finite volume")
        if res.status != 0 or res.x[3] <= 1e-9:
            raise ValueError("obstacle.halfspaces: have an empty (or flat) intersection")
        inter = HalfspaceIntersection(np.hstack([H[:, :3], -H[:, 3:]]), res.x[:3])
        pts: Array = inter.intersections
        return pts


@dataclass(frozen=True)
class Ground:
    """The floor ``z >= height`` [m] (3D): a hard constraint for every agent."""

    height: float = 0.0

    def __post_init__(self) -> None:
        h = self.height
        if isinstance(h, bool) or not isinstance(h, (int, float)) or not math.isfinite(h):
            raise ValueError("obstacle.height: must be a finite number")
        object.__setattr__(self, "height", float(h))


Shape = Polygon | Box | Polytope | Ground
AnyObstacle = Obstacle | Shape


def obstacle_from_dict(d: dict[str, Any]) -> AnyObstacle:
    """An obstacle from its request form (``{"type": "polygon", "vertices": ...}``; no
    ``type``: a circle/sphere), validated; ValueError naming the field."""
    kind = d.get("type") or "circle"
    if kind in ("circle", "sphere"):
        return Obstacle(d.get("position"), d.get("radius"))  # type: ignore[arg-type]
    if kind == "polygon":
        return Polygon(d.get("vertices"), d.get("closed", True))  # type: ignore[arg-type]
    if kind == "box":
        return Box(d.get("center"), d.get("half_size"), d.get("yaw", 0.0))  # type: ignore[arg-type]
    if kind == "polytope":
        return Polytope(d.get("vertices"), d.get("halfspaces"))
    if kind == "ground":
        return Ground(d.get("height", 0.0))
    raise ValueError(f"obstacle.type: unknown obstacle type {kind!r}")


def obstacle_to_dict(ob: AnyObstacle) -> dict[str, Any]:
    """The request form of an obstacle (the inverse of :func:`obstacle_from_dict`)."""
    if isinstance(ob, Obstacle):
        return {"position": list(ob.position), "radius": ob.radius}
    if isinstance(ob, Polygon):
        return {"type": "polygon", "vertices": [list(v) for v in ob.vertices], "closed": ob.closed}
    if isinstance(ob, Box):
        return {"type": "box", "center": list(ob.center), "half_size": list(ob.half_size),
                "yaw": ob.yaw}  # fmt: skip
    if isinstance(ob, Polytope):
        if ob.vertices is not None:
            return {"type": "polytope", "vertices": [list(v) for v in ob.vertices]}
        return {"type": "polytope", "halfspaces": [list(r) for r in ob.halfspaces or ()]}
    if isinstance(ob, Ground):
        return {"type": "ground", "height": ob.height}
    raise ValueError(f"obstacles: unsupported obstacle {type(ob).__name__}")


def split_obstacles(obstacles: Iterable[Any]) -> tuple[list[Obstacle], list[Shape]]:
    """Circles/spheres (handled by the VO rows of :mod:`solver.constraints`) and the rest."""
    circles: list[Obstacle] = []
    shapes: list[Shape] = []
    for ob in obstacles:
        if isinstance(ob, Obstacle):
            circles.append(ob)
        elif isinstance(ob, (Polygon, Box, Polytope, Ground)):
            shapes.append(ob)
        else:
            raise ValueError(f"obstacles: unsupported obstacle {type(ob).__name__}")
    return circles, shapes


# ---------------------------------------------------------------- 2D: RVO2's obstacles


def row_reach(tau: float, max_speed: Array, radius: Array) -> Array:
    """How far [m] an agent's obstacle rows reach: its travel at its speed limit over the
    obstacle horizon ``tau`` [s] plus its radius (padded). A travel too large for a float
    is infinite, without a warning: the grids take the finite reaches."""
    with np.errstate(over="ignore"):
        out: Array = tau * np.asarray(max_speed, dtype=float) + radius
    return out


class ObstacleSet2D:
    """RVO2's obstacle vertices and kd-tree (a binary space partition of the edges).

    Vertices are added polygon by polygon (:meth:`add`, RVO2's ``addObstacle``) and
    :meth:`process` builds the tree, splitting edges that straddle a splitting line
    exactly as RVO2's ``buildObstacleTreeRecursive`` does (the new vertices are appended:
    ``num_vertices`` then counts them, as ``getNumObstacleVertices`` does).
    """

    def __init__(self) -> None:
        self._point: list[tuple[float, float]] = []
        self._next: list[int] = []
        self._prev: list[int] = []
        self._unit: list[tuple[float, float]] = []
        self._convex: list[bool] = []
        self.processed = True
        self.point = np.zeros((0, 2))
        self.unit_dir = np.zeros((0, 2))
        self.convex = np.zeros(0, dtype=np.bool_)
        self.next = np.zeros(0, dtype=np.int64)
        self.prev = np.zeros(0, dtype=np.int64)
        self.node_obs = np.zeros(0, dtype=np.int64)
        self.node_left = np.zeros(0, dtype=np.int64)
        self.node_right = np.zeros(0, dtype=np.int64)
        self.root = -1
        self._links: tuple[Any, ...] = ()  # node parents, depths, edges' nodes, slacks
        self._scale = 1.0
        self._extent: tuple[Array, Array] | None = None
        self._grids: dict[float, tuple[Any, ...]] = {}
        # Per vertex (edge) the polygon (add call) it belongs to; per polygon whether it is
        # solid (closed, >= 3 vertices: a point can be inside it) and its bounding box.
        self._owner: list[int] = []
        self._solid: list[bool] = []
        self.owner = np.zeros(0, dtype=np.int64)
        self.solid = np.zeros(0, dtype=np.bool_)
        self.box_lo = np.zeros((0, 2))
        self.box_hi = np.zeros((0, 2))
        self._solid_cells: dict[float, tuple[IntArray, IntArray]] = {}

    @classmethod
    def from_polygons(cls, polygons: Iterable[Polygon]) -> ObstacleSet2D:
        out = cls()
        for p in polygons:
            out.add(p.ring(), solid=p.closed and len(p.vertices) > 2)
        out.process()
        return out

    @property
    def num_vertices(self) -> int:
        return len(self._point)

    @property
    def num_edges(self) -> int:
        return len(self._point)

    def add(self, vertices: Sequence[Sequence[float]], solid: bool | None = None) -> int:
        """Add one polygon's vertex loop; returns its first vertex id (RVO2's addObstacle).
        ``solid``: whether a point can be inside it (default: 3 vertices or more, as RVO2
        takes them; an open polyline's there-and-back ring is not)."""
        pts = [vector(v, f"vertices[{i}]", 2) for i, v in enumerate(vertices)]
        if len(pts) < 2:
            raise ValueError("vertices: an obstacle needs at least 2 vertices")
        if len(self._point) + len(pts) > MAX_EDGES:
            raise ValueError(f"vertices: at most {MAX_EDGES} obstacle vertices in a scene")
        first = len(self._point)
        m = len(pts)
        self._owner.extend([len(self._solid)] * m)
        self._solid.append(bool(m >= 3 if solid is None else solid))
        for i, p in enumerate(pts):
            q = pts[(i + 1) % m]
            ex, ey = q[0] - p[0], q[1] - p[1]
            norm = math.hypot(ex, ey)
            if norm == 0.0:
                raise ValueError(f"vertices[{(i + 1) % m}]: repeats the previous vertex")
            prev = pts[i - 1]
            convex = True if m == 2 else OK.left_of(prev[0], prev[1], p[0], p[1], q[0], q[1]) >= 0.0
            self._point.append((p[0], p[1]))
            self._unit.append((ex / norm, ey / norm))
            self._convex.append(bool(convex))
            self._next.append(first + (i + 1) % m)
            self._prev.append(first + (i - 1) % m)
        self.processed = False
        return first

    def process(self) -> None:
        """Build the tree (RVO2's processObstacles)."""
        nodes: list[list[int]] = []  # [obstacle, left, right]
        ids = list(range(len(self._point)))
        self.root = self._build(ids, nodes) if ids else -1
        self.point = np.asarray(self._point, dtype=float).reshape(-1, 2)
        self.unit_dir = np.asarray(self._unit, dtype=float).reshape(-1, 2)
        self.convex = np.asarray(self._convex, dtype=np.bool_)
        self.next = np.asarray(self._next, dtype=np.int64)
        self.prev = np.asarray(self._prev, dtype=np.int64)
        arr = np.asarray(nodes, dtype=np.int64).reshape(-1, 3)
        self.node_obs = np.ascontiguousarray(arr[:, 0])
        self.node_left = np.ascontiguousarray(arr[:, 1])
        self.node_right = np.ascontiguousarray(arr[:, 2])
        # What the grid query needs to give the tree's answer (solver/_obstacle_kernels.py).
        T, m = len(self.node_obs), len(self._point)
        parent = np.empty(T, dtype=np.int64)
        depth = np.empty(T, dtype=np.int64)
        node_of = np.empty(m, dtype=np.int64)
        OK.tree_links(self.node_obs, self.node_left, self.node_right, m, parent, depth, node_of)
        self._scale = 1.0 + (float(np.max(np.abs(self.point))) if m else 0.0)
        slack = np.empty(T)
        OK.tree_slack(self.point, self.next, self.node_obs, self.node_left, parent,
                      1e-10 * self._scale, slack)  # fmt: skip
        self._links = (parent, depth, node_of, slack)
        self._extent = (self.point.min(axis=0), self.point.max(axis=0)) if m else None
        self._grids = {}
        self.owner = np.asarray(self._owner, dtype=np.int64)
        self.solid = np.asarray(self._solid, dtype=np.bool_)
        self.box_lo = np.full((len(self._solid), 2), np.inf)
        self.box_hi = np.full((len(self._solid), 2), -np.inf)
        np.minimum.at(self.box_lo, self.owner, self.point)
        np.maximum.at(self.box_hi, self.owner, self.point)
        self._solid_cells = {}
        self.processed = True

    def _build(self, ids: list[int], nodes: list[list[int]]) -> int:
        # Iterative over a work list (deep trees must not hit Python's recursion limit);
        # the quadratic split search and the classification are compiled.
        m = len(self._point)
        cap = max(2 * m, 16)
        pt = np.zeros((cap, 2))
        pt[:m] = self._point
        nx = np.zeros(cap, dtype=np.int64)
        nx[:m] = self._next
        root = -1
        work: list[tuple[IntArray, int, int]] = [(np.asarray(ids, dtype=np.int64), -1, 0)]
        while work:
            obs, parent, side = work.pop()
            if obs.size == 0:
                continue
            split = int(OK.best_split(obs, pt, nx))
            where = np.empty(obs.size, dtype=np.int64)
            t = np.zeros(obs.size)
            OK.classify_edges(obs, split, pt, nx, where, t)
            left_elem = obs.copy()
            right_elem = obs.copy()
            for k in np.flatnonzero(where >= 2):
                j1 = int(obs[k])
                j2 = int(nx[j1])
                new = len(self._point)
                if new >= pt.shape[0]:
                    pt = np.vstack([pt, np.zeros_like(pt)])
                    nx = np.concatenate([nx, np.zeros_like(nx)])
                q1, q2 = pt[j1], pt[j2]
                p = (float(q1[0] + t[k] * (q2[0] - q1[0])), float(q1[1] + t[k] * (q2[1] - q1[1])))
                self._point.append(p)
                self._prev.append(j1)
                self._next.append(j2)
                self._convex.append(True)
                self._unit.append(self._unit[j1])
                self._owner.append(self._owner[j1])
                self._next[j1] = new
                self._prev[j2] = new
                pt[new] = p
                nx[new] = j2
                nx[j1] = new
                # The piece on the far side of the line takes the new vertex.
                if where[k] == 2:
                    right_elem[k] = new
                else:
                    left_elem[k] = new
            # Both sides keep the order of the parent's list, as RVO2's.
            lefts = left_elem[(where == 0) | (where >= 2)]
            rights = right_elem[(where == 1) | (where >= 2)]
            me = len(nodes)
            nodes.append([int(obs[split]), -1, -1])
            if parent < 0:
                root = me
            else:
                nodes[parent][side] = me
            # RVO2 keeps the order of the obstacle list within each side.
            work.append((rights, me, 2))
            work.append((lefts, me, 1))
        return root

    #: Fewest agents a query takes the grid for (built once per scene and cell size; a few
    #: agents, e.g. one request's, walk the tree instead).
    GRID_MIN_AGENTS = 16

    def kernel_args(self, reach: Array, grid: bool = True) -> tuple[Any, Any]:
        """The tree and the grid, as :func:`solver._obstacle_kernels.neighbor_lists` takes
        them, for agents whose ranges are ``reach`` [m]; ``grid=False`` (or fewer than
        :attr:`GRID_MIN_AGENTS` agents): RVO2's tree traversal only (also the reference the
        grid query is tested against)."""
        tree = (self.node_obs, self.node_left, self.node_right, self.root, *self._links)
        use = grid and np.size(reach) >= self.GRID_MIN_AGENTS
        return tree, self._grid(reach if use else None)

    def _grid(self, reach: Array | None) -> tuple[Any, ...]:
        """The edge grid for agents whose ranges are ``reach`` [m] (:meth:`_grid_of` of the
        largest positive, finite one; ``None``: none, an empty grid)."""
        m = self.num_vertices
        r = float(np.max(reach)) if reach is not None and m and np.size(reach) else math.nan
        if not (math.isfinite(r) and r > 0.0) and reach is not None and m:
            ok = np.asarray(reach, dtype=float)
            ok = ok[np.isfinite(ok) & (ok > 0.0)]
            r = float(ok.max()) if ok.size else math.nan
        return self._grid_of(r)

    def _grid_of(self, r: float) -> tuple[Any, ...]:
        # Cells about as wide as the range r (a power of two, so that calls with nearly
        # the same ranges share one grid), at most ~4 per edge plus 4,096.
        if not r > 0.0 or not self.num_vertices:  # NaN included
            z = np.zeros(0, dtype=np.int64)
            return (np.zeros(4), np.zeros(2, dtype=np.int64), np.zeros(1, dtype=np.int64), z,
                    np.zeros((0, 4)), z, z)  # fmt: skip
        # Cells wider than the scene change nothing (and 2 ** log2 r could overflow).
        r = min(r, 4.0 * self._scale)
        h0 = max(2.0 ** round(math.log2(r)), 1e-9 * self._scale)
        got = self._grids.get(h0)
        if got is not None:
            return got
        assert self._extent is not None
        lo, hi = self._extent
        h = h0
        cap = 4 * self.num_vertices + 4_096
        while True:
            nx, ny = int((hi[0] - lo[0]) / h) + 3, int((hi[1] - lo[1]) / h) + 3
            if nx * ny <= cap:
                break
            h *= 2.0
        for g in self._grids.values():  # the cap widened another size to this one
            if g[0][2] == h:
                got = g
        if got is None:
            x0, y0 = float(lo[0]) - h, float(lo[1]) - h
            got = (np.array([x0, y0, h, 1e-10 * self._scale]), np.array([nx, ny], dtype=np.int64),
                   *OK.build_grid(self.point, self.next, x0, y0, h, nx, ny))  # fmt: skip
        if len(self._grids) >= 8:
            self._grids.clear()
        self._grids[h0] = got
        return got

    def touching(self, P: Array, radius: Array) -> NDArray[np.bool_]:
        """Per agent, whether a disc of ``radius`` (n,) at ``P`` (n, 2) touches an edge
        (nearer than radius (1 - 1e-9)) or is inside a solid polygon: what
        :class:`ShapeContacts` finds at zero velocity, through the edge grid
        (:func:`solver._obstacle_kernels.polygon_touching`). The grid's cells are sized
        from the largest radius as :meth:`_grid` sizes them (widened until the cell cap
        holds: where the cap decides, e.g. many agents over a large scene, it is the rows'
        grid); built once per cell size and kept with its per-cell list of solid polygons."""
        P = np.ascontiguousarray(P, dtype=float)
        R = np.ascontiguousarray(radius, dtype=float)
        out = np.zeros(P.shape[0], dtype=np.bool_)
        if P.shape[0] == 0 or self.num_vertices == 0:
            return out
        self._touching(P, R, self._grid(R), out)
        return out

    def _touching_args(self, grid: tuple[Any, ...]) -> tuple[Any, ...]:
        """The polygons' arguments of :func:`solver._obstacle_kernels.polygon_touching` after
        ``grid`` (one of :meth:`_grid`'s, with cells): owners, boxes and the grid's per-cell
        lists of solid polygons (built once per cell size)."""
        nx, ny = int(grid[1][0]), int(grid[1][1])
        h = float(grid[0][2])
        cells = self._solid_cells.get(h)
        if cells is None:
            cap = 8 * (nx * ny + self.num_vertices)
            cells = OK.solid_cells(self.box_lo, self.box_hi, self.solid, float(grid[0][0]),
                                   float(grid[0][1]), h, nx, ny, cap)  # fmt: skip
            if len(self._solid_cells) >= 4:
                self._solid_cells.clear()
            self._solid_cells[h] = cells
        return (self.owner, self.box_lo, self.box_hi, *cells)

    def _touching(self, P: Array, R: Array, grid: tuple[Any, ...], out: NDArray[np.bool_]) -> None:
        """:meth:`touching` through ``grid`` (one of :meth:`_grid`'s), into ``out``."""
        if int(grid[1][0]) == 0:  # no radius is positive and finite: nothing is touched
            out[:] = False
            return
        OK.polygon_touching(P, R, grid, *self._touching_args(grid), out)

    def _sweep_grid(self, V: Array, R: Array, horizon: float) -> tuple[Any, ...]:
        """A grid (:meth:`_grid`) with cells about as wide as the longest sweep, radius +
        speed * horizon (bounded above by the largest component times sqrt 2: one cheap
        reduction)."""
        fast = float(np.abs(V).max(initial=0.0))
        if not math.isfinite(fast):  # the kernels take such a velocity as 0 or as no motion
            fast = float(np.abs(V[np.isfinite(V)]).max(initial=0.0))
        big = float(R.max(initial=0.0))
        if not math.isfinite(big):  # such a radius touches nothing
            big = float(R[np.isfinite(R)].max(initial=0.0))
        # (inf when it overflows: then cells as wide as the scene)
        return self._grid_of(big + fast * math.sqrt(2.0) * horizon)

    def contact_times(self, P: Array, V: Array, radius: Array, horizon: float) -> Array:
        """Per agent, the first time [s] within ``horizon`` at which a disc of ``radius``
        (n,) at ``P`` (n, 2) moving at ``V`` (n, 2) touches an edge or is inside a solid
        polygon (0 when it is at the start), inf when it does not: exact, in one compiled
        pass over the edge grid (:meth:`clip_horizons`'s)."""
        n = np.shape(P)[0]
        t = np.full(n, math.inf)
        self.clip_horizons(P, V, radius, horizon, -math.inf, (-1,), -1, t,
                           np.zeros(n, dtype=np.int64))  # fmt: skip
        return t

    def fused_args(self, reach: Array, radius: Array) -> tuple[Any, ...] | None:
        """The polygons as :func:`solver._kernels.select_batch_polygons` takes them, for
        agents whose row ranges are ``reach`` [m] and radii ``radius``: (vertices' arrays,
        the tree, the rows' grid, the contact check's grid, :meth:`_touching_args`); None
        without a grid (fewer than :attr:`GRID_MIN_AGENTS` agents, or no finite range)."""
        tree, grid = self.kernel_args(reach)
        if int(grid[1][0]) == 0:
            return None
        # The contact check takes the rows' cells (any size is exact; these are about the
        # reach at the speed limit over the obstacle horizon), or cells about the radius
        # when those are smaller than it.
        sweep = grid if float(grid[0][2]) >= float(np.max(radius)) else self._grid(radius)
        return (self.point, self.unit_dir, self.convex, self.next, self.prev, tree, grid, sweep,
                *self._touching_args(sweep))  # fmt: skip

    def clip_horizons(self, P: Array, V: Array, radius: Array, horizon: float, short: float,
                      claims: tuple[int, ...], weaker: int, out_h: Array,
                      out_status: IntArray) -> None:  # fmt: skip
        """The safe-horizon check of the answers ``V`` in place, in one compiled pass
        (:func:`solver._obstacle_kernels.polygon_horizons`, on all of numba's threads from
        ``PARALLEL_MIN_AGENTS`` agents): each answer's safe horizon ``out_h`` becomes at
        most its first contact with an edge within ``horizon`` (0 when it touches one or
        is inside a solid polygon; an answer that is not finite counts as 0 m/s), and one
        whose status is in ``claims`` becomes ``weaker`` when that time is below ``short``
        [s]."""
        P = np.ascontiguousarray(P, dtype=float)
        V = np.ascontiguousarray(V, dtype=float)
        R = np.ascontiguousarray(radius, dtype=float)
        n = P.shape[0]
        if n == 0 or self.num_vertices == 0 or not horizon > 0:
            return
        grid = self._sweep_grid(V, R, horizon)
        if int(grid[1][0]) == 0:
            return
        tasks = threads() if parallel_for(n) else 1
        kernel = OK.polygon_horizons_parallel if tasks > 1 else OK.polygon_horizons
        kernel(P, V, R, float(horizon), float(short), claims, weaker, grid,
               *self._touching_args(grid), out_h, out_status, tasks)  # fmt: skip

    def row_lists(
        self, P: Array, V: Array, radius: Array, max_speed: Array, tau: float
    ) -> tuple[IntArray, Array]:
        """RVO2's obstacle rows of every agent: agent i's are rows[start[i]:start[i + 1]],
        (normal x, normal y, offset) each. Returns (start, rows). On all of numba's threads
        from ``PARALLEL_MIN_AGENTS`` agents (the same rows)."""
        radius = np.ascontiguousarray(radius, dtype=float)
        max_speed = np.ascontiguousarray(max_speed, dtype=float)
        tree, grid = self.kernel_args(row_reach(tau, max_speed, radius))
        n = np.shape(P)[0]
        tasks = threads() if parallel_for(n) else 1
        kernel = OK.polygon_lines_parallel if tasks > 1 else OK.polygon_lines
        start, rows = kernel(
            np.ascontiguousarray(P, dtype=float), np.ascontiguousarray(V, dtype=float), radius,
            max_speed, float(tau), self.point, self.unit_dir, self.convex, self.next, self.prev,
            tree, grid, tasks,
        )  # fmt: skip
        return start, rows

    def rows(
        self, P: Array, V: Array, radius: Array, max_speed: Array, tau: float
    ) -> tuple[Array, Array]:
        """RVO2's obstacle rows of every agent: (normals (n, K, 2), offsets (n, K)), K the
        most any agent has (padding: N = 0, b = -1)."""
        n = P.shape[0]
        start, rows = self.row_lists(P, V, radius, max_speed, tau)
        N, b, _k = OK.insert_rows(np.zeros((n, 0, 2)), np.zeros((n, 0)), 0, start, rows)
        return N, b

    def neighbors(
        self, P: Array, radius: Array, max_speed: Array, tau: float, grid: bool = True
    ) -> list[IntArray]:
        """RVO2's obstacle neighbours of each agent: vertex ids, nearest first (``grid=False``:
        by RVO2's tree traversal, the reference)."""
        radius = np.ascontiguousarray(radius, dtype=float)
        max_speed = np.ascontiguousarray(max_speed, dtype=float)
        tree, g = self.kernel_args(tau * max_speed + radius, grid)
        start, ids = OK.neighbor_lists(np.ascontiguousarray(P, dtype=float), radius, max_speed,
                                       float(tau), self.point, self.next, tree, g)  # fmt: skip
        return [ids[start[i] : start[i + 1]] for i in range(P.shape[0])]

    def neighbor_counts(self, P: Array, radius: Array, max_speed: Array, tau: float) -> IntArray:
        radius = np.ascontiguousarray(radius, dtype=float)
        max_speed = np.ascontiguousarray(max_speed, dtype=float)
        tree, grid = self.kernel_args(row_reach(tau, max_speed, radius))
        start, _ids = OK.neighbor_lists(np.ascontiguousarray(P, dtype=float), radius, max_speed,
                                        float(tau), self.point, self.next, tree, grid)  # fmt: skip
        out: IntArray = np.diff(start)
        return out

    def query_visibility(self, q1: Sequence[float], q2: Sequence[float], radius: float) -> bool:
        """RVO2's queryVisibility: whether q1 and q2 see each other past the obstacles,
        with clearance ``radius`` [m]."""
        a = (float(q1[0]), float(q1[1]))
        b = (float(q2[0]), float(q2[1]))
        return self._visible(a, b, float(radius), self.root)

    def _visible(
        self, q1: tuple[float, float], q2: tuple[float, float], r: float, node: int
    ) -> bool:
        if node < 0:
            return True
        o1 = int(self.node_obs[node])
        o2 = int(self.next[o1])
        p1, p2 = self.point[o1], self.point[o2]
        left, right = int(self.node_left[node]), int(self.node_right[node])
        l1 = OK.left_of(p1[0], p1[1], p2[0], p2[1], q1[0], q1[1])
        l2 = OK.left_of(p1[0], p1[1], p2[0], p2[1], q2[0], q2[1])
        inv_i = 1.0 / float(np.sum((p2 - p1) ** 2))
        rr = r * r
        if l1 >= 0.0 and l2 >= 0.0:
            return self._visible(q1, q2, r, left) and (
                (l1 * l1 * inv_i >= rr and l2 * l2 * inv_i >= rr) or self._visible(q1, q2, r, right)
            )
        if l1 <= 0.0 and l2 <= 0.0:
            return self._visible(q1, q2, r, right) and (
                (l1 * l1 * inv_i >= rr and l2 * l2 * inv_i >= rr) or self._visible(q1, q2, r, left)
            )
        if l1 >= 0.0 and l2 <= 0.0:
            return self._visible(q1, q2, r, left) and self._visible(q1, q2, r, right)
        pl1 = OK.left_of(q1[0], q1[1], q2[0], q2[1], p1[0], p1[1])
        pl2 = OK.left_of(q1[0], q1[1], q2[0], q2[1], p2[0], p2[1])
        dq = (q2[0] - q1[0]) ** 2 + (q2[1] - q1[1]) ** 2
        inv_q = 1.0 / dq if dq > 0.0 else math.inf
        return (
            pl1 * pl2 >= 0.0
            and pl1 * pl1 * inv_q > rr
            and pl2 * pl2 * inv_q > rr
            and self._visible(q1, q2, r, left)
            and self._visible(q1, q2, r, right)
        )

    def edges(self) -> tuple[Array, Array]:
        """Edge endpoints (a, b), (m, 2) each, after splitting."""
        return self.point, self.point[self.next]


# ----------------------------------------------------------------------- 3D polytopes


class ObstacleSet3D:
    """Boxes and polytopes as triangulated hulls with face planes, plus the ground."""

    def __init__(self, shapes: Iterable[Box | Polytope | Ground]) -> None:
        from scipy.spatial import ConvexHull, QhullError

        tris: list[Array] = []
        planes: list[Array] = []
        t_start = [0]
        h_start = [0]
        centers: list[Array] = []
        bounds: list[float] = []
        ground = -math.inf
        self.count = 0
        for k, sh in enumerate(shapes):
            if isinstance(sh, Ground):
                ground = max(ground, sh.height)
                continue
            pts = sh.corners() if isinstance(sh, Box) else sh.hull_points()
            try:
                hull = ConvexHull(pts)
            except QhullError:
                raise ValueError(f"obstacles[{k}]: the polytope is flat or degenerate") from None
            eq = hull.equations  # outward a.x + b.y + c.z + e <= 0
            planes.append(np.hstack([eq[:, :3], -eq[:, 3:]]))
            tris.append(pts[hull.simplices])
            t_start.append(t_start[-1] + len(hull.simplices))
            h_start.append(h_start[-1] + len(eq))
            c = pts[hull.vertices].mean(axis=0)
            centers.append(c)
            bounds.append(float(np.max(np.linalg.norm(pts[hull.vertices] - c, axis=1))))
            self.count += 1
        self.tri = np.concatenate(tris) if tris else np.zeros((0, 3, 3))
        self.planes = np.concatenate(planes) if planes else np.zeros((0, 4))
        self.tri_start = np.asarray(t_start, dtype=np.int64)
        self.plane_start = np.asarray(h_start, dtype=np.int64)
        self.centers = np.asarray(centers, dtype=float).reshape(-1, 3)
        self.bound = np.asarray(bounds, dtype=float)
        self.ground = ground

    def rows(
        self, P: Array, radius: Array, max_speed: Array, tau: float, dt: float, margin: float
    ) -> tuple[Array, Array]:
        n = P.shape[0]
        K = 4
        while True:
            N = np.empty((n, K, 3))
            b = np.empty((n, K))
            cnt = np.empty(n, dtype=np.int64)
            need = OK.polytope_rows(
                np.ascontiguousarray(P), np.ascontiguousarray(radius),
                np.ascontiguousarray(max_speed), float(tau), float(dt), float(margin), self.tri,
                self.tri_start, self.planes, self.plane_start, self.centers, self.bound,
                float(self.ground), N, b, cnt,
            )  # fmt: skip
            if need <= K:
                return N[:, : int(need)], b[:, : int(need)]
            K = int(need)

    def gap(self, p: Sequence[float], q: int) -> float:
        """Signed distance from p to polytope q [m] (negative inside)."""
        d, *_ = OK.polytope_gap(float(p[0]), float(p[1]), float(p[2]), self.tri,
                                self.tri_start[q], self.tri_start[q + 1], self.planes,
                                self.plane_start[q], self.plane_start[q + 1])  # fmt: skip
        return float(d)


class Scene:
    """All non-circle obstacles of one problem, preprocessed once (per request, per
    scenario run, per simulator after ``processObstacles``)."""

    def __init__(self, shapes: Sequence[Shape], dim: int) -> None:
        self.dim = dim
        self.shapes = tuple(shapes)
        polys = [s for s in shapes if isinstance(s, Polygon)]
        solids = [s for s in shapes if not isinstance(s, Polygon)]
        if dim == 2 and solids:
            raise ValueError("obstacles: box, polytope and ground obstacles are 3D only")
        if dim == 3 and polys:
            raise ValueError("obstacles: polygon obstacles are 2D only")
        self.set2d = ObstacleSet2D.from_polygons(polys) if polys else None
        self.set3d = ObstacleSet3D(solids) if solids else None  # type: ignore[arg-type]
        self._contacts: ShapeContacts | None = None

    @property
    def contacts(self) -> ShapeContacts:
        """The continuous contact check of this scene (built once, on first use)."""
        if self._contacts is None:
            self._contacts = ShapeContacts(self)
        return self._contacts

    def contact_times(self, P: Array, V: Array, radius: Array, horizon: float) -> Array:
        """Per agent, the first time [s] within ``horizon`` at which a ball of ``radius``
        (n,) at ``P`` (n, d) moving at ``V`` (n, d) touches a shape; inf when none does.
        Polygons: exact (:meth:`ObstacleSet2D.contact_times`); 3D shapes: bisection (to
        2.5e-4 of the horizon) on the exact straight-motion check."""
        n = len(P)
        t = np.full(n, math.inf)
        if n == 0 or self.empty or not horizon > 0:
            return t
        P = np.ascontiguousarray(P, dtype=float)
        V = np.ascontiguousarray(V, dtype=float)
        R = np.ascontiguousarray(radius, dtype=float)

        if self.set2d is not None:
            return self.set2d.contact_times(P, V, R, horizon)
        contacts = self.contacts
        T = np.full(n, float(horizon))

        def touches(pairs: tuple[IntArray, IntArray] | None) -> tuple[Any, Any, Any]:
            # Motion over [0, T_i] as a step of 1 s at velocity V_i * T_i.
            ai, si, ratio, _end = contacts.ratios(P, V * T[:, None], 1.0, R, ends=False,
                                                  pairs=pairs)  # fmt: skip
            hit = np.zeros(n, dtype=bool)
            hit[ai[ratio < 1.0 - 1e-9]] = True
            return hit, ai, si

        hit, ai, si = touches(None)
        at = np.flatnonzero(hit)
        if at.size == 0:
            return t
        # The candidate pairs of the agents at risk, found once for the whole horizon.
        keep = hit[ai] & (si < contacts.count)
        pairs = (np.ascontiguousarray(ai[keep]), np.ascontiguousarray(si[keep]))
        lo = np.zeros(at.size)
        hi = np.full(at.size, float(horizon))
        while np.any(hi - lo > 2.5e-4 * horizon):
            mid = 0.5 * (lo + hi)
            T[at] = mid
            now = touches(pairs)[0][at]
            hi = np.where(now, mid, hi)
            lo = np.where(now, lo, mid)
        t[at] = lo
        return t

    def touching(self, P: Array, radius: Array) -> NDArray[np.bool_]:
        """Per agent, whether a ball of ``radius`` (n,) at ``P`` (n, d) touches a shape
        now (inside one included): gap / radius below 1 - 1e-9. Polygons (2D): the edge
        grid's compiled check (:meth:`ObstacleSet2D.touching`, the answer of the contact
        check below at zero velocity, which the 3D shapes still take)."""
        hit = np.zeros(len(P), dtype=np.bool_)
        if len(P) == 0 or self.empty:
            return hit
        if self.set2d is not None and self.set3d is None:
            return self.set2d.touching(P, radius)
        P = np.ascontiguousarray(P, dtype=float)
        R = np.ascontiguousarray(radius, dtype=float)
        ai, _si, ratio, _end = self.contacts.ratios(P, np.zeros_like(P), 1.0, R, ends=False)
        hit[ai[ratio < 1.0 - 1e-9]] = True
        return hit

    @property
    def empty(self) -> bool:
        return self.set2d is None and self.set3d is None

    def row_lists(
        self, P: Array, V: Array, radius: Array, max_speed: Array, opts: Options,
        padded: Array | None = None,
    ) -> tuple[IntArray, Array]:  # fmt: skip
        """The shapes' rows of every agent: agent i's are rows[start[i]:start[i + 1]],
        (normal, offset) each. Returns (start, rows)."""
        n, d = P.shape
        # The margin of an agent and a static shape: options.safety_margin exactly, else
        # the pair rule of solver/_geom_kernels.py with the shape at rest (``padded``: the
        # radii plus that margin, when the caller has them).
        R = padded if padded is not None else padded_radii(opts, radius, max_speed, d)
        if self.set2d is not None:
            return self.set2d.row_lists(P, V, R, max_speed, opts.obstacle_tau)
        if self.set3d is not None:
            N, b = self.set3d.rows(P, R, max_speed, opts.obstacle_tau, opts.time_step, 0.0)
            k = N.shape[1]
            rows = np.concatenate([N, b[:, :, None]], axis=2).reshape(n * k, d + 1)
            return np.arange(n + 1, dtype=np.int64) * k, rows
        return np.zeros(n + 1, dtype=np.int64), np.zeros((0, d + 1))

    def rows(
        self, P: Array, V: Array, radius: Array, max_speed: Array, opts: Options,
        padded: Array | None = None,
    ) -> tuple[Array, Array]:  # fmt: skip
        """The shapes' rows of every agent: (normals (n, K, d), offsets (n, K)), K the most
        any agent has (padding: N = 0, b = -1)."""
        n, d = P.shape
        start, rows = self.row_lists(P, V, radius, max_speed, opts, padded)
        N, b, _k = OK.insert_rows(np.zeros((n, 0, d)), np.zeros((n, 0)), 0, start, rows)
        return N, b


def shape_margin(opts: Options, max_speed: Array, radius: Array, dim: int) -> Array:
    """Per-agent safety margin [m] against static shapes (see :meth:`Scene.rows`)."""
    from ._geom_kernels import shape_margins

    s = np.ascontiguousarray(np.ravel(np.asarray(max_speed, dtype=float)))
    r = np.ascontiguousarray(np.ravel(np.asarray(radius, dtype=float)))
    if opts.safety_margin is not None:
        return np.full(r.shape, float(opts.safety_margin))
    out = np.empty(r.shape)
    if s.shape != r.shape:
        s = np.broadcast_to(s, r.shape).copy()
    shape_margins(math.nan, s, r, float(opts.time_step), dim, out)
    return out


def as_scene(obstacles: Any, dim: int) -> Scene | None:
    """A :class:`Scene` from a Scene, a list of shapes, or None (None when empty)."""
    if obstacles is None:
        return None
    if isinstance(obstacles, Scene):
        return None if obstacles.empty else obstacles
    shapes = list(obstacles)
    return Scene(shapes, dim) if shapes else None


def padded_radii(opts: Options, radius: Array, max_speed: Array, dim: int) -> Array:
    """The agents' radii plus their margin to a static shape (:func:`shape_margin`): what
    the shapes' rows and the safe-horizon check take."""
    return np.ravel(np.asarray(radius, dtype=float)) + shape_margin(opts, max_speed, radius, dim)


def scene_rows(scene: Scene, P: Array, V: Array, radius: Array, max_speed: Array,
               opts: Options) -> tuple[IntArray, Array, Array]:  # fmt: skip
    """The shapes' rows of every agent (:meth:`Scene.row_lists`: start, rows) and the radii
    plus margin the safe horizon checks the answers with."""
    padded = padded_radii(opts, radius, max_speed, scene.dim)
    start, rows = scene.row_lists(P, V, radius, max_speed, opts, padded)
    return start, rows, padded


def add_scene_rows(batch: Any, P: Array, V: Array, radius: Array, max_speed: Array,
                   scene: Scene | None, opts: Options) -> Any:  # fmt: skip
    """The batch with the scene's rows inserted right after the limit rows (hard, and
    tested as exact half-spaces by the grid fallback). No-op without a scene."""
    if scene is None or scene.empty:
        return batch
    start, rows, padded = scene_rows(scene, P, V, radius, max_speed, opts)
    # The safe horizon checks every answer against the shapes (solver/select.py).
    checked = {"scene": scene, "scene_pos": np.asarray(P, dtype=float).reshape(-1, scene.dim),
               "scene_radius": padded}  # fmt: skip
    if rows.shape[0] == 0:
        return replace(batch, **checked)
    L = int(batch.n_limits[0])
    # Written into their columns of new arrays in one compiled pass (no padded block, no
    # concatenation).
    normals, offsets, k = OK.insert_rows(batch.normals, batch.offsets, L, start, rows)
    return replace(
        batch,
        **checked,
        normals=normals,
        offsets=offsets,
        count=batch.count + k,
        n_limits=batch.n_limits + k,
        n_hard=batch.n_hard + k,
        scene_rows=(L, L + k),
    )


def add_shape_rows(cs: Any, agent: Any, shapes: Sequence[Shape], opts: Options) -> Any:
    """One agent's :class:`solver.constraints.ConstraintSet` with its shapes' rows (labelled
    ``obstacle:<index among the shapes>:<row>``)."""
    if not shapes:
        return cs
    scene = Scene(shapes, agent.dim)
    a = np.asarray([agent.position], dtype=float)
    batch = add_scene_rows(cs.batch, a, np.asarray([agent.velocity], dtype=float),
                           np.array([agent.radius]), np.array([agent.max_speed]), scene, opts)  # fmt: skip
    k = int(batch.n_limits[0] - cs.batch.n_limits[0])
    L = int(cs.batch.n_limits[0])
    labels = cs.labels[:L] + tuple(f"shape_row:{r}" for r in range(k)) + cs.labels[L:]
    return replace(cs, batch=batch, labels=labels)


def row_labels(n_limits: int, base: tuple[str, ...]) -> tuple[str, ...]:
    """Labels of the limit section of an agent of a swarm batch: the real limits, then
    the scene's rows."""
    k = n_limits - len(base)
    return base + tuple(f"shape_row:{r}" for r in range(max(k, 0)))


# ------------------------------------------------------------- continuous collisions


class ShapeContacts:
    """Continuous contact check of straight agent motions against a scene's shapes
    (polygon edges / polytope faces / the ground), for :mod:`solver.sim.collisions`."""

    def __init__(self, scene: Scene) -> None:
        from scipy.spatial import cKDTree

        self.scene = scene
        self.dim = scene.dim
        centers: list[Array] = []
        bounds: list[float] = []
        if scene.dim == 2:
            polys = [s for s in scene.shapes if isinstance(s, Polygon)]
            verts = [np.asarray(p.vertices, dtype=float) for p in polys]
            self.verts = np.concatenate(verts) if verts else np.zeros((0, 2))
            self.v_start = np.cumsum([0] + [len(v) for v in verts]).astype(np.int64)
            self.closed = np.array(
                [p.closed and len(p.vertices) > 2 for p in polys], dtype=np.bool_
            )
            for v in verts:
                c = v.mean(axis=0)
                centers.append(c)
                bounds.append(float(np.max(np.linalg.norm(v - c, axis=1))))
            self.ground = -math.inf
        else:
            s3 = scene.set3d
            assert s3 is not None
            centers = list(s3.centers)
            bounds = list(s3.bound)
            self.ground = s3.ground
        self.count = len(centers)
        self.centers = np.asarray(centers, dtype=float).reshape(-1, scene.dim)
        self.bound = np.asarray(bounds, dtype=float)
        self.tree = cKDTree(self.centers) if self.count else None

    @property
    def n_keys(self) -> int:
        """Shapes that can be touched: the polygons/polytopes, then the ground."""
        return self.count + (1 if math.isfinite(self.ground) else 0)

    def ratios(
        self, pos: Array, vel: Array, dt: float, radii: Array, ends: bool = True,
        pairs: tuple[IntArray, IntArray] | None = None,
    ) -> tuple[IntArray, IntArray, Array, Array]:  # fmt: skip
        """(agent, shape, smallest gap / radius over the step, gap / radius at its end)
        for every pair that can touch within the step (``ends=False``: the last is not
        computed, an empty array). ``pairs`` (agent, polygon/polytope index arrays): check
        only these instead of finding the candidates (the ground is always checked)."""
        from scipy.spatial import cKDTree

        n = pos.shape[0]
        ai_all: list[IntArray] = []
        si_all: list[IntArray] = []
        r_all: list[Array] = []
        e_all: list[Array] = []
        if self.tree is not None and n:
            if pairs is None:
                vmax = float(np.linalg.norm(vel, axis=1).max())
                reach = float(radii.max()) + float(self.bound.max()) + vmax * dt + 1e-9
                # Candidate (agent, shape) pairs in one C call (no per-agent Python lists).
                found = cKDTree(pos).sparse_distance_matrix(self.tree, reach,
                                                            output_type="ndarray")  # fmt: skip
                ai = np.ascontiguousarray(found["i"], dtype=np.int64)
                si = np.ascontiguousarray(found["j"], dtype=np.int64)
            else:
                ai, si = pairs
            if ai.size:
                out = np.empty(ai.size)
                end = np.empty(ai.size if ends else 0)
                P, V = np.ascontiguousarray(pos), np.ascontiguousarray(vel)
                R = np.ascontiguousarray(radii, dtype=float)
                if self.dim == 2:
                    args2 = (self.verts, self.v_start, self.closed, ai, si)
                    OK.polygon_contacts(P, V, dt, R, *args2, out)
                    if ends:
                        OK.polygon_contacts(P + V * dt, V, 0.0, R, *args2, end)
                else:
                    s3 = self.scene.set3d
                    assert s3 is not None
                    args3 = (s3.tri, s3.tri_start, s3.planes, s3.plane_start, ai, si)
                    OK.polytope_contacts(P, V, dt, R, *args3, out)
                    if ends:
                        OK.polytope_contacts(P + V * dt, V, 0.0, R, *args3, end)
                ai_all.append(ai)
                si_all.append(si)
                r_all.append(out)
                e_all.append(end)
        if math.isfinite(self.ground) and n:
            z0 = pos[:, 2] - self.ground
            z1 = z0 + vel[:, 2] * dt
            ai_all.append(np.arange(n, dtype=np.int64))
            si_all.append(np.full(n, self.count, dtype=np.int64))
            r_all.append(np.maximum(np.minimum(z0, z1), 0.0) / radii)
            e_all.append(np.maximum(z1, 0.0) / radii if ends else np.zeros(0))
        if not ai_all:
            z = np.zeros(0, dtype=np.int64)
            return z, z, np.zeros(0), np.zeros(0)
        return (np.concatenate(ai_all), np.concatenate(si_all), np.concatenate(r_all),
                np.concatenate(e_all))  # fmt: skip
