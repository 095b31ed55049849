"""The grid query of polygon edges gives RVO2's tree traversal's answer: the same edges in
the same order (ties included), on scenes built to stress it."""

from __future__ import annotations

import numpy as np
import pytest

from solver.obstacles import ObstacleSet2D, Polygon


def _squares(rng: np.random.Generator, count: int, side: float) -> list[list[tuple[float, float]]]:
    # Axis-aligned squares on a lattice: many collinear edges (RVO2's classification
    # tolerance decides their side) and corners equidistant from lattice points (ties).
    out = []
    for c in rng.integers(0, int(side), (count, 2)).astype(float):
        h = float(rng.choice([0.5, 1.0, 2.0]))
        out.append([(c[0] + h, c[1] - h), (c[0] + h, c[1] + h), (c[0] - h, c[1] + h),
                    (c[0] - h, c[1] - h)])  # fmt: skip
    return out


def _mixed(rng: np.random.Generator, count: int, side: float) -> list[Polygon]:
    polys: list[Polygon] = []
    for _ in range(count):
        c = rng.uniform(0, side, 2)
        k = int(rng.integers(2, 8))
        ang = np.sort(rng.uniform(0, 2 * np.pi, k))
        r = rng.uniform(0.3, 6.0, k)  # star-shaped: concave vertices
        pts = tuple((float(c[0] + r[i] * np.cos(ang[i])), float(c[1] + r[i] * np.sin(ang[i])))
                    for i in range(k))  # fmt: skip
        if k == 2 or len(set(pts)) < k:
            polys.append(Polygon(pts[:2], closed=False))
        else:
            polys.append(Polygon(pts, closed=bool(rng.random() < 0.8)))
    # Long walls across the scene: split by many lines, filed in many cells.
    for _ in range(3):
        a, b = rng.uniform(0, side, 2), rng.uniform(0, side, 2)
        polys.append(Polygon(((a[0], a[1]), (b[0], b[1])), closed=False))
    return polys


def _agents(rng: np.random.Generator, obs: ObstacleSet2D, n: int, side: float) -> np.ndarray:
    # Uniform points, points on lattice / vertices / edge midpoints (exact ties and
    # distances on the range boundary), and points outside the scene.
    P = [rng.uniform(-5, side + 5, (n, 2)), np.round(rng.uniform(0, side, (n // 2, 2)))]
    if obs.num_vertices:
        k = rng.integers(0, obs.num_vertices, n // 2)
        P.append(obs.point[k] + rng.choice([0.0, 0.5, 1.0, 10.55], (n // 2, 1)) * rng.choice(
            [-1.0, 0.0, 1.0], (n // 2, 2)))  # fmt: skip
        P.append(0.5 * (obs.point[k] + obs.point[obs.next[k]]))
    return np.concatenate(P)


def _same(obs: ObstacleSet2D, P: np.ndarray, radius: np.ndarray, speed: np.ndarray,
          tau: float) -> int:  # fmt: skip
    grid = obs.neighbors(P, radius, speed, tau, grid=True)
    tree = obs.neighbors(P, radius, speed, tau, grid=False)
    for i, (g, t) in enumerate(zip(grid, tree, strict=True)):
        assert np.array_equal(g, t), (i, P[i], g, t)
    return sum(len(t) for t in tree)


@pytest.mark.parametrize("seed", range(4))
def test_grid_query_equals_tree_traversal_on_lattice_squares(seed: int) -> None:
    rng = np.random.default_rng(seed)
    obs = ObstacleSet2D.from_polygons(Polygon(tuple(s)) for s in _squares(rng, 150, 60.0))
    P = _agents(rng, obs, 400, 60.0)
    n = len(P)
    found = _same(obs, P, np.full(n, 0.5), np.full(n, 2.0), 5.0)
    assert found > n  # the scene is dense: many edges per agent
    # Ranges that vary per agent (different cell sizes, ranges ending on lattice points).
    found = _same(obs, P, rng.choice([0.5, 1.0], n), rng.choice([0.1, 1.0, 2.0, 3.0], n), 1.0)
    assert found > 0


@pytest.mark.parametrize("seed", range(4))
def test_grid_query_equals_tree_traversal_on_mixed_polygons(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    obs = ObstacleSet2D.from_polygons(_mixed(rng, 40, 80.0))
    P = _agents(rng, obs, 400, 80.0)
    n = len(P)
    assert _same(obs, P, np.full(n, 0.5), np.full(n, 2.0), 5.0) > n // 2


def test_grid_query_far_from_the_origin_and_with_odd_inputs() -> None:
    rng = np.random.default_rng(9)
    shift = np.array([3.0e5, -7.0e4])  # UTM-like coordinates
    polys = [Polygon(tuple((x + shift[0], y + shift[1]) for x, y in s))
             for s in _squares(rng, 80, 40.0)]  # fmt: skip
    obs = ObstacleSet2D.from_polygons(polys)
    P = _agents(rng, obs, 200, 40.0)
    P[: len(P) // 3] += shift
    n = len(P)
    assert _same(obs, P, np.full(n, 0.5), np.full(n, 2.0), 5.0) > 0
    # Non-finite positions or ranges go through the tree traversal: same answers.
    assert n >= ObstacleSet2D.GRID_MIN_AGENTS
    P2 = P.copy()
    P2[0, 0] = np.nan
    P2[1, 1] = np.inf
    speed = np.full(n, 2.0)
    speed[2:5] = (np.inf, np.nan, 0.0)
    _same(obs, P2, np.full(n, 0.5), speed, 5.0)
    # No obstacles at all.
    empty = ObstacleSet2D()
    empty.process()
    assert all(len(x) == 0 for x in empty.neighbors(P, np.full(n, 0.5), np.full(n, 2.0), 5.0))


def test_grid_query_follows_the_tree_where_rvo2s_tolerance_files_an_edge_across_a_line() -> None:
    # Edge 2 lies 1e-7 m below the line of edge 0 but within RVO2's 1e-5 tolerance, so the
    # tree files it on the line's upper side; an agent below, nearer than the range to the
    # edge but not to the line, never reaches it in RVO2's traversal.
    walls = [Polygon(((0.0, 0.0), (10.0, 0.0)), closed=False),
             Polygon(((20.0, -1e-7), (30.0, -1e-7)), closed=False)]  # fmt: skip
    obs = ObstacleSet2D.from_polygons(walls)
    one = (np.full(1, 0.5), np.full(1, 2.0), 5.0)  # range 10.5 m
    for y, expected in ((-(10.5 + 5e-8), []), (-(10.5 - 5e-8), [2]), (-10.0, [2])):
        P = np.array([[25.0, y]])
        assert list(obs.neighbors(P, *one, grid=False)[0]) == expected
        assert list(obs.neighbors(P, *one, grid=True)[0]) == expected
