"""Property tests (hypothesis) of the guarantees."""

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from solver import Agent, Neighbor, Obstacle, Options, Status, build_constraints, select_velocity
from solver.geometry import in_truncated_vo
from solver.select import select_velocities

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

coord = st.floats(-15, 15, allow_nan=False)
speed = st.floats(-3, 3, allow_nan=False)
radius = st.floats(0.2, 1.5)


@st.composite
def scene(draw, dim=None, max_n=8):
    d = draw(st.sampled_from([2, 3])) if dim is None else dim
    vec = lambda s: tuple(draw(st.lists(s, min_size=d, max_size=d)))  # noqa: E731
    agent = Agent(vec(coord), vec(speed), vec(speed), draw(radius), draw(st.floats(0.5, 4.0)))
    k = draw(st.integers(0, max_n))
    nbs = [
        Neighbor(vec(coord), vec(speed), draw(radius), cooperative=draw(st.booleans()))
        for _ in range(k)
    ]
    return agent, nbs


def closest_approach(p, x, tau):
    """Smallest |p - x t| for t in [0, tau] (vectorised over pairs)."""
    ww = np.einsum("ij,ij->i", x, x)
    t = np.clip(np.where(ww > 0, np.einsum("ij,ij->i", p, x) / np.where(ww > 0, ww, 1), 0), 0, tau)
    return np.linalg.norm(p - x * t[:, None], axis=1)


@SETTINGS
@given(scene(), st.sampled_from(["orca", "vo", "rvo"]), st.booleans())
def test_optimal_answer_meets_every_constraint(sc, method, accel):
    agent, nbs = sc
    opts = Options(method=method, max_acceleration=15.0 if accel else None)
    sel = select_velocity(agent, nbs, options=opts)
    cs = build_constraints(agent, nbs, options=opts)
    v = np.array(sel.velocity)
    assert np.all(np.isfinite(v))
    if sel.status == Status.OPTIMAL:
        assert np.all(cs.violations(v) <= 1e-7)
    # The speed limit holds whatever the status (the raised radius only when the
    # current velocity cannot reach it this step).
    assert np.linalg.norm(v) <= cs.speed_radius * (1 + 1e-9) + 1e-9
    if accel:
        assert np.linalg.norm(v - np.array(agent.velocity)) <= 15.0 * opts.time_step + 1e-7


@SETTINGS
@given(scene(), st.integers(0, 3))
def test_vo_optimal_is_outside_every_truncated_vo(sc, n_obs):
    agent, nbs = sc
    nbs = [Neighbor(nb.position, nb.velocity, nb.radius, cooperative=False) for nb in nbs]
    d = agent.dim
    rng = np.random.default_rng(len(nbs))
    obs = [
        Obstacle(tuple(rng.uniform(-10, 10, d)), float(rng.uniform(0.3, 1.5))) for _ in range(n_obs)
    ]
    pos = np.array(agent.position)
    others = [(np.array(nb.position) - pos, np.array(nb.velocity), nb.radius) for nb in nbs]
    others += [(np.array(o.position) - pos, np.zeros(d), o.radius) for o in obs]
    # Only scenes where nothing overlaps yet (the overlap case is a separate rule).
    assume(all(np.linalg.norm(p) > agent.radius + r + 1e-3 for p, _, r in others))
    opts = Options(method="vo", time_horizon=4.0)
    sel = select_velocity(agent, nbs, obs, opts)
    assume(sel.status == Status.OPTIMAL)
    v = np.array(sel.velocity)
    if not others:
        return
    P = np.array([p for p, _, _ in others])
    X = np.array([v - vb for _, vb, _ in others])
    Rr = np.array([agent.radius + r for _, _, r in others])
    # The answer may graze a VO's boundary (touching is not colliding): shrink by 1e-7.
    assert not in_truncated_vo(P, X, Rr * (1 - 1e-7), 4.0).any()
    # If the neighbours keep their velocities, nothing is hit within the horizon.
    assert np.all(closest_approach(P, X, 4.0) >= Rr - 1e-6)


@st.composite
def swarm(draw):
    d = draw(st.sampled_from([2, 3]))
    n = draw(st.integers(2, 7))
    P = np.array(draw(st.lists(st.lists(coord, min_size=d, max_size=d), min_size=n, max_size=n)))
    V = np.array(draw(st.lists(st.lists(speed, min_size=d, max_size=d), min_size=n, max_size=n)))
    VP = np.array(draw(st.lists(st.lists(speed, min_size=d, max_size=d), min_size=n, max_size=n)))
    R = np.array(draw(st.lists(radius, min_size=n, max_size=n)))
    return P, V, VP, R


@SETTINGS
@given(swarm())
def test_orca_reciprocal_agents_do_not_collide_within_tau(sw):
    P, V, VP, R = sw
    n = len(R)
    gaps = np.linalg.norm(P[:, None] - P[None], axis=2) - (R[:, None] + R[None])
    np.fill_diagonal(gaps, np.inf)
    assume(gaps.min() > 1e-3)
    tau = 3.0
    opts = Options(method="orca", time_horizon=tau, neighbor_distance=float("inf"), max_neighbors=n)
    res = select_velocities(P, V, VP, R, np.full(n, 4.0), options=opts)
    assume(np.all(res.status == 0))
    v = res.velocities
    i, j = np.triu_indices(n, 1)
    # Every agent applies its own answer: ORCA guarantees no collision within tau.
    dist = closest_approach(P[j] - P[i], v[i] - v[j], tau)
    assert np.all(dist >= (R[i] + R[j]) * (1 - 1e-6) - 1e-6)


@SETTINGS
@given(scene(max_n=5))
def test_backends_agree_on_feasible_problems(sc):
    from solver.backends import registry

    agent, nbs = sc
    opts = Options()
    ref = select_velocity(agent, nbs, options=opts)
    assume(ref.status == Status.OPTIMAL)
    for name in ("clarabel-soc",):
        if not registry.availability(name)[0]:
            continue
        other = select_velocity(agent, nbs, options=Options(solver=name))
        assert other.status == Status.OPTIMAL
        assert np.allclose(other.velocity, ref.velocity, atol=1e-4)


@SETTINGS
@given(scene(max_n=10), st.sampled_from(["orca", "vo", "rvo", "report"]),
       st.sampled_from([("grid", "relaxed"), ("relaxed",), ("grid",), ()]))  # fmt: skip
def test_every_input_gets_an_answer_within_the_speed_limit(sc, method, fallback):
    agent, nbs = sc
    sel = select_velocity(agent, nbs, options=Options(method=method, fallback=fallback))
    assert sel.status in tuple(Status)
    assert np.linalg.norm(sel.velocity) <= agent.max_speed * (1 + 1e-9) + 1e-9


@st.composite
def crowd(draw):
    """Neighbours close around the agent, closing in: the QP is often infeasible."""
    d = draw(st.sampled_from([2, 3]))
    k = draw(st.integers(2, 8))
    agent = Agent((0.0,) * d, (0.0,) * d, tuple(draw(st.lists(speed, min_size=d, max_size=d))),
                  0.5, draw(st.floats(1.0, 3.0)))  # fmt: skip
    nbs = []
    for _ in range(k):
        u = np.array(draw(st.lists(st.floats(-1, 1), min_size=d, max_size=d)))
        if np.linalg.norm(u) < 1e-3:
            continue
        u /= np.linalg.norm(u)
        dist = draw(st.floats(1.05, 4.0))
        closing = draw(st.floats(0.0, 2.0))
        nbs.append(
            Neighbor(tuple(u * dist), tuple(-u * closing), 0.5, cooperative=draw(st.booleans()))
        )
    return agent, nbs


@SETTINGS
@given(crowd())
def test_grid_answer_is_outside_every_exact_vo(sc):
    agent, nbs = sc
    opts = Options(method="orca", time_horizon=3.0, fallback=("grid", "relaxed"))
    sel = select_velocity(agent, nbs, options=opts)
    assume(sel.status == Status.GRID)
    pos = np.array(agent.position)
    va = np.array(agent.velocity)
    v = np.array(sel.velocity)
    P = np.array([np.array(nb.position) - pos for nb in nbs])
    # A cooperative neighbour takes half of the avoiding: the reciprocal VO's velocity.
    X = np.array([(2 * v - va if nb.cooperative else v) - np.array(nb.velocity) for nb in nbs])
    Rr = np.array([agent.radius + nb.radius for nb in nbs])
    # A grid answer is clear for the full horizon (shorter ones are relaxed).
    assert sel.safe_horizon_s == 3.0
    assert not in_truncated_vo(P, X, Rr, 3.0).any()
    assert np.linalg.norm(sel.velocity) <= agent.max_speed + 1e-9


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    scene(max_n=12),
    st.integers(0, 3),
    st.sampled_from(["orca", "vo", "rvo"]),
    st.booleans(),
    st.booleans(),
    st.sampled_from([("relaxed", "brake"), ("grid", "relaxed"), ("shorten", "relaxed", "brake")]),
    st.data(),
)
def test_one_call_path_equals_the_general_path(sc, n_obs, method, accel, limits, fallback, data):
    """select_velocity answers a request with the built-in solver in one compiled call; the
    general path (constraint set, chain, labels in Python) must give the same Selection."""
    import solver.select as S

    agent, nbs = sc
    d = agent.dim
    nbs = [
        Neighbor(nb.position, nb.velocity, nb.radius, cooperative=nb.cooperative,
                 priority=data.draw(st.floats(0.5, 2.0)),
                 responsibility=data.draw(st.none() | st.floats(0.05, 1.0)))
        for nb in nbs
    ]  # fmt: skip
    obs = [Obstacle(tuple(data.draw(coord) for _ in range(d)), data.draw(radius))
           for _ in range(n_obs)]  # fmt: skip
    opts = Options(
        method=method, solver="exact", fallback=fallback,
        max_acceleration=8.0 if accel else None,
        safety_margin=data.draw(st.none() | st.floats(0.0, 0.3)),
        max_vertical_speed=1.5 if limits and d == 3 else None,
        altitude_min=-20.0 if limits and d == 3 else None,
        altitude_max=20.0 if limits and d == 3 else None,
    )  # fmt: skip
    fast = select_velocity(agent, nbs, obs, opts)
    saved = S.select_builtin
    S.select_builtin = lambda *a: None  # type: ignore[assignment]
    try:
        general = select_velocity(agent, nbs, obs, opts)
    finally:
        S.select_builtin = saved
    assert fast.velocity == general.velocity
    assert fast.status == general.status
    assert fast.solver == general.solver == "exact"
    assert fast.n_constraints == general.n_constraints
    assert fast.safe_horizon_s == general.safe_horizon_s
    assert fast.active == general.active
    assert fast.min_time_to_collision == general.min_time_to_collision
    assert fast.diagnostics == general.diagnostics
