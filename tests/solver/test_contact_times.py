"""The exact contact time with polygons (solver/_obstacle_kernels.py ``polygon_horizons``,
used by ``Scene.contact_times`` in 2D and by every answer's safe horizon among polygons) against the continuous contact check it must agree with
(``ShapeContacts.ratios``, every polygon's edges and the even-odd test of closed ones):
no contact before the time it gives, contact right after it, none within the horizon when
it gives inf."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from solver.obstacles import Polygon, Scene

TOL = 1.0 - 1e-9  # the contact tolerance: gap / radius below it touches


def smallest_ratio(scene: Scene, P: np.ndarray, V: np.ndarray, R: np.ndarray,
                   T: np.ndarray) -> np.ndarray:  # fmt: skip
    """Per agent, the smallest gap / radius over the motion from P at V for T [s]."""
    low = np.full(len(P), math.inf)
    ai, _si, ratio, _end = scene.contacts.ratios(P, V * T[:, None], 1.0, R, ends=False)
    ok = ~np.isnan(ratio)
    np.minimum.at(low, ai[ok], ratio[ok])
    return low


def check(polys: list[Polygon], P: np.ndarray, V: np.ndarray, R: np.ndarray,
          horizon: float) -> np.ndarray:  # fmt: skip
    scene = Scene(polys, 2)
    t = scene.contact_times(P, V, R, horizon)
    assert t.shape == (len(P),) and np.all((t >= 0.0) & ((t <= horizon) | (t == math.inf)))
    eps = 1e-7 * horizon
    # No contact before t (a grazing motion can sit at the tolerance: 1e-7 of slack).
    before = smallest_ratio(scene, P, V, R, np.where(np.isfinite(t), np.maximum(t - eps, 0.0),
                                                     horizon))  # fmt: skip
    started = t == 0.0
    bad = np.flatnonzero(~started & (before < TOL - 1e-7))
    assert bad.size == 0, [(P[i].tolist(), V[i].tolist(), float(R[i]), float(t[i]),
                            float(before[i])) for i in bad]  # fmt: skip
    # Contact right after it.
    fin = np.flatnonzero(np.isfinite(t))
    after = smallest_ratio(scene, P[fin], V[fin], R[fin], np.minimum(t[fin] + eps, horizon))
    bad = fin[after > TOL + 1e-7]
    assert bad.size == 0, [(P[i].tolist(), V[i].tolist(), float(R[i]), float(t[i])) for i in bad]
    return t


def square(cx: float, cy: float, h: float) -> Polygon:
    return Polygon(((cx - h, cy - h), (cx + h, cy - h), (cx + h, cy + h), (cx - h, cy + h)))


# ------------------------------------------------------------------ hand-checked cases


def test_hand_checked_edge_vertex_and_miss():
    sq = square(0.0, 0.0, 1.0)
    P = np.array([[-5.0, 0.0],  # heads at the left edge: the disc (0.5) reaches x = -1 at 3.5 s
                  [-5.0, 5.0],  # heads along y = 5: misses
                  [-5.0, 1.3],  # passes 0.3 above the top edge: touches its corner's circle
                  [0.0, 0.0],  # inside: 0
                  [5.0, 0.0]])  # moving away: inf  # fmt: skip
    V = np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    t = check([sq], P, V, np.full(5, 0.5), 10.0)
    assert abs(t[0] - 3.5) < 1e-9 and t[1] == math.inf and t[3] == 0.0 and t[4] == math.inf
    # The corner (-1, 1): |(-5 + t, 1.3) - (-1, 1)| = 0.5 at t = 4 - 0.4.
    assert abs(t[2] - 3.6) < 1e-6


def test_beyond_the_horizon_is_inf_and_the_horizon_counts():
    wall = Polygon(((6.5, -5.0), (6.5, 5.0)), closed=False)
    P, V, R = np.array([[0.0, 0.0]]), np.array([[1.0, 0.0]]), np.array([0.5])
    assert check([wall], P, V, R, 5.0)[0] == math.inf
    assert abs(check([wall], P, V, R, 10.0)[0] - 6.0) < 1e-9


def test_open_polylines_and_two_vertex_segments_from_both_sides():
    wall = Polygon(((0.0, 0.0), (10.0, 0.0), (10.0, 10.0)), closed=False)
    seg = Polygon(((20.0, 0.0), (20.0, 10.0)))
    P = np.array([[5.0, 5.0], [5.0, -5.0], [15.0, 5.0], [25.0, 5.0], [5.0, 20.0]])
    V = np.array([[0.0, -1.0], [0.0, 1.0], [1.0, 0.0], [-1.0, 0.0], [-1.0, 0.0]])
    t = check([wall, seg], P, V, np.full(5, 0.5), 30.0)
    assert np.allclose(t[:4], [4.5, 4.5, 4.5, 4.5]) and t[4] == math.inf


def test_far_off_coordinates_and_bad_values():
    off = 3.0e6
    sq = square(off, -off, 2.0)
    P = np.array([[off - 10.0, -off], [np.nan, 0.0], [off - 10.0, -off], [off - 10.0, -off]])
    V = np.array([[1.0, 0.0], [1.0, 0.0], [np.inf, 0.0], [1.0, 0.0]])
    R = np.array([0.5, 0.5, 0.5, np.nan])
    t = Scene([sq], 2).contact_times(P, V, R, 20.0)
    assert abs(t[0] - 7.5) < 1e-6 and np.all(t[1:] == math.inf)


def test_huge_velocities_neither_overflow_nor_hide_a_contact():
    sq = square(0.0, 0.0, 1.0)
    # A speed near the largest float beside an ordinary one: the cells stay finite.
    P = np.array([[-5.0, 0.0], [-5.0, 5.0]])
    t = Scene([sq], 2).contact_times(P, np.array([[1.0, 0.0], [1e308, 0.0]]), np.full(2, 0.5),
                                     10.0)  # fmt: skip
    assert abs(t[0] - 3.5) < 1e-9 and t[1] == math.inf
    # |v|^2 overflows: the corner's circle is still met first (the time, scaled).
    v = 1e160
    t = Scene([sq], 2).contact_times(np.array([[-5.0, -5.0]]), np.array([[v, v]]),
                                     np.array([0.5]), 1.0)  # fmt: skip
    # The centre meets the circle of radius 0.5 about the corner (-1, -1) along the diagonal.
    assert abs(t[0] * v - (4.0 - 0.5 / math.sqrt(2.0))) < 1e-9


def test_long_sweeps_over_small_cells_take_each_edge_once():
    # Tiny radii over a large scene: many small cells, sweeps crossing dozens of them.
    rng = np.random.default_rng(3)
    polys = [square(float(x), float(y), 0.5) for x, y in rng.uniform(0, 200, (300, 2))]
    P = rng.uniform(-10, 210, (400, 2))
    V = rng.normal(0, 5, (400, 2))
    check(polys, P, V, np.full(400, 0.02), 6.0)


# ----------------------------------------------------------------- random scenes


def _scene(seed: int) -> tuple[list[Polygon], np.ndarray, np.ndarray, np.ndarray, float]:
    rng = np.random.default_rng(seed)
    scale = float(rng.choice([0.1, 1.0, 50.0]))
    polys: list[Polygon] = []
    for _ in range(int(rng.integers(1, 12))):
        c = rng.uniform(-20, 20, 2) * scale
        kind = rng.random()
        if kind < 0.5:  # a convex polygon, counter-clockwise
            a = np.sort(rng.uniform(0, 2 * np.pi, int(rng.integers(3, 7))))
            r = rng.uniform(0.5, 6) * scale
            pts = c + r * np.stack([np.cos(a), np.sin(a)], axis=1)
            polys.append(Polygon(tuple(map(tuple, pts))))
        elif kind < 0.8:  # an open polyline
            pts = c + np.cumsum(rng.normal(0, 4, (int(rng.integers(2, 6)), 2)), axis=0) * scale
            polys.append(Polygon(tuple(map(tuple, pts)), closed=False))
        else:  # a two-vertex segment
            polys.append(Polygon((tuple(c), tuple(c + rng.normal(0, 5, 2) * scale))))
    n = 200
    P = rng.uniform(-30, 30, (n, 2)) * scale
    V = rng.normal(0, 3, (n, 2)) * scale
    V[rng.random(n) < 0.1] = 0.0
    R = rng.uniform(0.05, 2.0, n) * scale
    return polys, P, V, R, float(rng.choice([0.5, 5.0, 20.0]))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_random_scenes_agree_with_the_continuous_check(seed):
    polys, P, V, R, horizon = _scene(seed)
    check(polys, P, V, R, horizon)


def test_many_random_scenes_find_contacts_of_every_kind():
    # Not vacuous: the scenes have agents that start touching, that touch later, and that
    # touch nothing.
    kinds = set()
    for seed in range(20):
        t = check(*_scene(seed))
        kinds |= {0 if x == 0.0 else (2 if x == math.inf else 1) for x in t}
    assert kinds == {0, 1, 2}


# ------------------------------------------------------- the same answer on many threads


def test_parallel_twins_give_the_serial_answers():
    from solver import _obstacle_kernels as OK

    polys, P, V, R, horizon = _scene(5)  # 65 of 200 agents reach an edge within 20 s
    obs = Scene(polys, 2).set2d
    assert obs is not None
    grid = obs._sweep_grid(V, R, horizon)
    args = obs._touching_args(grid)
    status = np.random.default_rng(0).integers(0, 4, len(P))
    got = []
    for kernel, tasks in ((OK.polygon_horizons, 1), (OK.polygon_horizons, 3),
                          (OK.polygon_horizons_parallel, 2), (OK.polygon_horizons_parallel, 5)):  # fmt: skip
        h, st_ = np.full(len(P), horizon), status.copy()
        kernel(P, V, R, horizon, 0.5 * horizon, (0, 1), 2, grid, *args, h, st_, tasks)
        got.append((h, st_))
    for h, st_ in got[1:]:
        assert np.array_equal(h, got[0][0]) and np.array_equal(st_, got[0][1])
    h, st_ = got[0]
    # The claims below half the horizon became 2; nothing else changed.
    t = Scene(polys, 2).contact_times(P, V, R, horizon)
    assert np.array_equal(h, np.minimum(horizon, t))
    weak = (t < 0.5 * horizon) & np.isin(status, (0, 1))
    assert weak.any() and np.array_equal(st_, np.where(weak, 2, status))


def test_obstacle_rows_are_the_same_for_any_number_of_tasks():
    # A crowd among dense walls: many rows per agent, so that a task's region overflows
    # (and is redone) with several tasks.
    from solver import _obstacle_kernels as OK

    rng = np.random.default_rng(5)
    polys = [square(float(x), float(y), 0.4) for x, y in rng.uniform(0, 12, (120, 2))]
    polys += [Polygon(((0.0, float(y)), (12.0, float(y))), closed=False) for y in range(0, 13, 2)]
    obs = Scene(polys, 2).set2d
    assert obs is not None
    n = 300
    P, V = rng.uniform(0, 12, (n, 2)), rng.normal(0, 1, (n, 2))
    R, S = np.full(n, 0.3), np.full(n, 2.0)
    tree, grid = obs.kernel_args(5.0 * S + R)
    ref = None
    for kernel, tasks in ((OK.polygon_lines, 1), (OK.polygon_lines, 3),
                          (OK.polygon_lines_parallel, 2), (OK.polygon_lines_parallel, 7)):  # fmt: skip
        got = kernel(P, V, R, S, 5.0, obs.point, obs.unit_dir, obs.convex, obs.next, obs.prev,
                     tree, grid, tasks)  # fmt: skip
        if ref is None:
            ref = got
            # More rows than a task's region holds (4 per agent): regions overflow.
            assert np.diff(ref[0]).mean() > 4.5
        assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
