"""The compiled touching-shape check (solver/_obstacle_kernels.py ``polygon_touching``, used by
``Scene.touching`` in 2D) gives the brute-force answer: ``ShapeContacts.ratios`` at zero
velocity (every polygon's edges, and the even-odd test of closed ones), on hand-checked
cases and random scenes built to stress the grid and the ray cast."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from solver import _obstacle_kernels as OK
from solver.obstacles import Polygon, Scene

TOL = 1.0 - 1e-9  # the contact tolerance: gap / radius below it touches


def brute(scene: Scene, P: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(touching, smallest gap / radius) per agent, by the continuous contact check at
    zero velocity (the reference: the path Scene.touching took before the kernel)."""
    hit = np.zeros(len(P), dtype=bool)
    low = np.full(len(P), math.inf)
    ai, _si, ratio, _end = scene.contacts.ratios(P, np.zeros_like(P), 1.0, R, ends=False)
    hit[ai[ratio < TOL]] = True
    ok = ~np.isnan(ratio)
    np.minimum.at(low, ai[ok], ratio[ok])
    return hit, low


def check(polys: list[Polygon], P: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The kernel's answer, asserted equal to the brute force's wherever the gap is not
    within 1e-6 of the tolerance (there the two round differently: split edges, order
    of the operations)."""
    scene = Scene(polys, 2)
    got = scene.touching(P, R)
    want, low = brute(scene, P, R)
    clear = ~(np.abs(low - TOL) < 1e-6)
    bad = np.flatnonzero((got != want) & clear)
    assert bad.size == 0, [(P[i].tolist(), float(R[i]), bool(got[i]), float(low[i])) for i in bad]
    return got


def square(cx: float, cy: float, h: float) -> Polygon:
    return Polygon(((cx - h, cy - h), (cx + h, cy - h), (cx + h, cy + h), (cx - h, cy + h)))


# ------------------------------------------------------------------ hand-checked cases


def test_hand_checked_square_edges_vertices_inside_outside():
    sq = square(0.0, 0.0, 1.0)
    P = np.array([[0.0, 0.0],  # inside, 1 m from every edge
                  [1.4, 0.0],  # 0.4 m right of the right edge
                  [1.6, 0.0],  # 0.6 m right of it
                  [1.0, 1.0],  # on a vertex
                  [1.3, 1.4],  # 0.5 m from the vertex (1, 1)
                  [0.0, 1.0],  # on an edge
                  [5.0, 5.0]])  # far  # fmt: skip
    R = np.full(len(P), 0.5)
    got = check([sq], P, R)
    assert got.tolist() == [True, True, False, True, False, True, False]
    # Radius 0 touches nothing (gap / radius is never below the tolerance).
    assert not check([sq], P, np.zeros(len(P))).any()


def test_inside_far_from_every_edge_and_outside_in_a_concavity():
    # A U shape (counter-clockwise): the notch between the arms is outside.
    u = Polygon(((0.0, 0.0), (30.0, 0.0), (30.0, 30.0), (20.0, 30.0), (20.0, 10.0),
                 (10.0, 10.0), (10.0, 30.0), (0.0, 30.0)))  # fmt: skip
    P = np.array([[5.0, 5.0], [15.0, 5.0], [5.0, 25.0], [25.0, 25.0], [15.0, 25.0],
                  [15.0, 20.0], [-5.0, 20.0], [35.0, 20.0]])  # fmt: skip
    got = check([u], P, np.full(len(P), 0.5))
    assert got.tolist() == [True, True, True, True, False, False, False, False]


def test_overlapping_polygons_do_not_cancel():
    # The point is inside both squares: one even-odd count over both would say outside.
    a, b = square(0.0, 0.0, 10.0), square(5.0, 0.0, 10.0)
    P = np.array([[2.0, 0.3], [2.0, -3.0], [-8.0, 0.3], [13.0, 0.3], [20.0, 0.3]])
    got = check([a, b], P, np.full(len(P), 0.1))
    assert got.tolist() == [True, True, True, True, False]


def test_nested_polygons_each_count():
    outer, inner = square(0.0, 0.0, 20.0), square(0.0, 0.0, 5.0)
    P = np.array([[0.0, 0.3], [10.0, 0.3], [30.0, 0.3]])
    assert check([outer, inner], P, np.full(3, 0.1)).tolist() == [True, True, False]


def test_edges_spanning_many_cells_count_once_on_the_ray():
    # A long thin triangle whose slanted edges cross many grid columns (a radius of
    # 0.05 m gives cells of 1/4 m under the cell cap: the triangle spans 160 of them).
    tri = Polygon(((0.0, 0.0), (40.0, 1.0), (0.0, 2.0)))
    P = np.array([[1.0, 1.0], [20.0, 1.0], [20.0, 0.3], [20.0, 1.7], [30.0, 1.0], [41.0, 1.0]])
    got = check([tri], P, np.full(len(P), 0.05))
    assert got.tolist() == [True, True, False, False, True, False]


def test_an_edge_starting_left_of_the_agent_counts_in_its_column():
    # The agent's ray crosses only the long slanted edge, which starts columns to the left.
    tri = Polygon(((0.0, 0.0), (40.0, 0.0), (0.0, 40.0)))
    P = np.array([[30.0, 5.0], [36.0, 5.0], [5.0, 30.0], [5.0, 36.0]])
    got = check([tri], P, np.full(len(P), 0.25))
    assert got.tolist() == [True, False, True, False]


def test_open_polylines_touch_by_their_edges_only():
    wall = Polygon(((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)), closed=False)
    seg = Polygon(((20.0, 0.0), (20.0, 10.0)))  # a closed polygon of 2 vertices: a segment
    P = np.array([[5.0, 5.0], [5.0, 0.2], [20.1, 5.0], [19.0, 5.0], [5.0, 9.9], [0.2, 5.0]])
    got = check([wall, seg], P, np.full(len(P), 0.3))
    # Inside the open "square" is not inside; its missing side (x = 0) is no edge.
    assert got.tolist() == [False, True, True, False, True, False]


def test_agents_on_a_ray_through_vertices():
    # Rays through a vertex (y = 0 or 10 or 5 here): the half-open crossing rule.
    diamond = Polygon(((0.0, -10.0), (10.0, 0.0), (0.0, 10.0), (-10.0, 0.0)))
    zig = Polygon(((20.0, 0.0), (30.0, 0.0), (30.0, 10.0), (25.0, 5.0), (20.0, 10.0)))
    P = np.array([[0.0, 0.0], [-15.0, 0.0], [-5.0, 0.0], [22.0, 5.0], [15.0, 5.0],
                  [26.0, 5.0], [24.0, 5.0], [28.0, 5.0], [15.0, 10.0], [15.0, 0.0]])  # fmt: skip
    got = check([diamond, zig], P, np.full(len(P), 0.1))
    # At y = 5 the zig's notch only reaches down to its vertex (25, 5).
    assert got.tolist() == [True, False, True, True, False, True, True, True, False, False]


def test_far_off_coordinates():
    off = 3.0e6
    sq = square(off, -off, 2.0)
    P = np.array([[off, -off], [off + 2.3, -off], [off + 2.6, -off], [off + 9.0, -off]])
    got = check([sq], P, np.full(len(P), 0.5))
    assert got.tolist() == [True, True, False, False]


def test_positions_and_radii_that_are_not_finite_touch_nothing():
    sq = square(0.0, 0.0, 1.0)
    P = np.array([[0.0, 0.0], [np.nan, 0.0], [np.inf, 0.0], [0.0, 0.0], [0.0, 0.0]])
    R = np.array([0.5, 0.5, 0.5, np.nan, 0.0])
    assert Scene([sq], 2).touching(P, R).tolist() == [True, False, False, False, False]


def test_the_one_list_fallback_of_solid_cells_gives_the_same_answer():
    # Past the cap, every cell shares one list of all solid polygons.
    rng = np.random.default_rng(3)
    polys = [square(float(x), float(y), float(s)) for x, y, s in
             zip(rng.uniform(0, 50, 30), rng.uniform(0, 50, 30), rng.uniform(1, 12, 30),
                 strict=True)]  # fmt: skip
    obs = Scene(polys, 2).set2d
    assert obs is not None
    P = rng.uniform(-5, 55, (2000, 2))
    R = np.full(len(P), 0.2)
    grid = obs._grid(R)
    (x0, y0, h, _tol), (nx, ny) = grid[0], grid[1]
    per_cell = OK.solid_cells(obs.box_lo, obs.box_hi, obs.solid, x0, y0, h, nx, ny, 10**9)
    shared = OK.solid_cells(obs.box_lo, obs.box_hi, obs.solid, x0, y0, h, nx, ny, 0)
    assert per_cell[0].size == nx * ny + 1 and shared[0].size == 2
    outs = []
    for cells in (per_cell, shared):
        out = np.empty(len(P), dtype=np.bool_)
        OK.polygon_touching(P, R, grid, obs.owner, obs.box_lo, obs.box_hi, *cells, out)
        outs.append(out)
    assert np.array_equal(outs[0], outs[1])
    assert outs[0].sum() > 100
    assert np.array_equal(outs[0], check(polys, P, R))


def test_the_kernel_and_the_brute_force_on_the_benchmark_scene():
    rng = np.random.default_rng(0)
    centers = rng.uniform(0, 400, (250, 2))
    polys = [square(float(c[0]), float(c[1]), 1.0) for c in centers]
    P = np.concatenate(
        [
            rng.uniform(0, 400, (5000, 2)),
            centers[rng.integers(0, 250, 1000)] + rng.uniform(-1.8, 1.8, (1000, 2)),
        ]
    )
    R = rng.uniform(0.1, 1.0, len(P))
    got = check(polys, P, R)
    assert 500 < got.sum() < len(P)


# ------------------------------------------------------------------------ random scenes

coord = st.floats(-30.0, 30.0, allow_nan=False, width=32)


@st.composite
def polygons(draw: st.DrawFn) -> Polygon:
    kind = draw(st.sampled_from(["star", "box", "polyline", "segment"]))
    cx, cy = draw(coord), draw(coord)
    if kind == "star":  # star-shaped around (cx, cy): concave vertices
        k = draw(st.integers(3, 9))
        ang = sorted(draw(st.lists(st.floats(0.0, 6.28), min_size=k,
                                   max_size=k, unique=True)))  # fmt: skip
        rad = draw(st.lists(st.floats(0.2, 25.0), min_size=k, max_size=k))
        pts = [(cx + r * math.cos(a), cy + r * math.sin(a)) for a, r in zip(ang, rad, strict=True)]
    elif kind == "box":  # lattice corners: collinear edges, rays through vertices
        w, h = draw(st.integers(1, 20)), draw(st.integers(1, 20))
        x, y = float(round(cx)), float(round(cy))
        pts = [(x, y), (x + w, y), (x + w, y + h), (x, y + h)]
    elif kind == "polyline":
        k = draw(st.integers(2, 6))
        steps = draw(st.lists(st.tuples(coord, coord), min_size=k, max_size=k))
        pts = [(cx + sx * 0.5, cy + sy * 0.5) for sx, sy in steps]
    else:
        pts = [(cx, cy), (draw(coord), draw(coord))]
    if any(pts[i] == pts[(i + 1) % len(pts)] for i in range(len(pts))):
        pts = [(cx, cy), (cx + 1.0, cy + 0.5)]
    closed = kind in ("star", "box", "segment") and draw(st.booleans())
    return Polygon(tuple(pts), closed=closed if kind != "box" else True)


@settings(max_examples=300, deadline=None)
@given(
    polys=st.lists(polygons(), min_size=1, max_size=8),
    seed=st.integers(0, 2**32 - 1),
    offset=st.sampled_from([0.0, 0.0, 1.0e5, -2.5e6]),
    scale=st.sampled_from([0.02, 0.3, 1.0, 4.0]),
)
def test_random_scenes_match_the_brute_force(polys, seed, offset, scale):
    rng = np.random.default_rng(seed)
    if offset:  # far-off coordinates (vertices that the shift merges: not a scene)
        moved = [tuple((x + offset, y - offset) for x, y in p.vertices) for p in polys]
        assume(all(v[i] != v[(i + 1) % len(v)] for v in moved for i in range(len(v))))
        polys = [Polygon(v, p.closed) for v, p in zip(moved, polys, strict=True)]
    verts = np.concatenate([np.asarray(p.vertices) for p in polys])
    lo, hi = verts.min(axis=0) - 3.0, verts.max(axis=0) + 3.0
    n = 200
    P = [
        rng.uniform(lo, hi, (n, 2)),
        verts[rng.integers(0, len(verts), 20)],  # on vertices
        np.round(rng.uniform(lo, hi, (20, 2))),
    ]  # lattice points: on box edges and corners
    # On edges (their midpoints) and on the horizontal ray through a vertex.
    a = rng.integers(0, len(verts), 20)
    P.append(0.5 * (verts[a] + verts[(a + 1) % len(verts)]))
    ray = verts[rng.integers(0, len(verts), 40)].copy()
    ray[:, 0] = rng.uniform(lo[0], hi[0], 40)
    P.append(ray)
    Q = np.concatenate(P)
    R = rng.choice([0.0, 0.05, 0.5, 1.0, 3.0], len(Q)) * scale
    R = np.where(rng.random(len(Q)) < 0.3, rng.uniform(0.0, 3.0 * scale, len(Q)), R)
    check(polys, Q, R)


# ------------------------------------------------------------------- through the chain


def test_scene_touching_is_used_by_contact_times():
    # An agent inside a square, not moving: its contact time is 0 (it already touches).
    sc = Scene([square(0.0, 0.0, 5.0)], 2)
    P = np.array([[0.0, 0.0], [20.0, 0.0]])
    t = sc.contact_times(P, np.zeros((2, 2)), np.array([0.5, 0.5]), 5.0)
    assert t[0] == 0.0 and t[1] == math.inf
