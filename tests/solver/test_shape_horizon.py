"""The safe horizon counts polygons, boxes, polytopes and the ground (issues 9 and 13):
``safe_horizon_s`` is never longer than the answer's true time to contact with them."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from solver import Agent, Options, select_velocities, select_velocity
from solver import _kernels as K
from solver.obstacles import Box, Ground, Polygon, Scene


def _contact_time_by_sampling(scene: Scene, p, v, r: float, horizon: float) -> float:
    """Brute force: the first of 20,001 sampled instants at which the ball touches."""
    ts = np.linspace(0.0, horizon, 20_001)
    P = np.asarray(p, dtype=float)[None] + ts[:, None] * np.asarray(v, dtype=float)[None]
    _ai, _si, ratio, _end = scene.contacts.ratios(P, np.zeros_like(P), 0.0, np.full(len(ts), r))
    hit = np.zeros(len(ts), dtype=bool)
    hit[_ai[ratio < 1.0]] = True
    return float(ts[np.argmax(hit)]) if hit.any() else math.inf


def test_a_wall_beyond_the_obstacle_horizon_shortens_the_safe_horizon() -> None:
    # Heading at 1 m/s for a wall 6 m ahead: outside the 2 s obstacle horizon, so the
    # answer is the preferred velocity and optimal, but it is clear for ~6 s, not 10.
    wall = Polygon(((6.5, -5.0), (6.5, 5.0)), closed=False)
    agent = Agent(position=(0.0, 0.0), velocity=(1.0, 0.0), preferred_velocity=(1.0, 0.0),
                  radius=0.5, max_speed=1.0)  # fmt: skip
    opts = Options(time_horizon=10.0, obstacle_time_horizon=2.0, time_step=0.1,
                   safety_margin=0.0)  # fmt: skip
    sel = select_velocity(agent, (), [wall], opts)
    assert sel.status.value == "optimal" and sel.velocity == (1.0, 0.0)
    assert 5.99 <= sel.safe_horizon_s <= 6.0
    # Without the wall, the full horizon.
    assert select_velocity(agent, (), [], opts).safe_horizon_s == 10.0


def test_the_swarm_path_gives_the_same_horizon_and_touching_is_never_optimal() -> None:
    wall = Polygon(((6.5, -5.0), (6.5, 5.0)), closed=False)
    opts = Options(time_horizon=10.0, obstacle_time_horizon=2.0, time_step=0.1,
                   safety_margin=0.0)  # fmt: skip
    sw = select_velocities(np.array([[0.0, 0.0], [0.0, 30.0]]), np.array([[1.0, 0.0]] * 2),
                           np.array([[1.0, 0.0]] * 2), np.full(2, 0.5), np.full(2, 1.0),
                           options=opts, shapes=[wall])  # fmt: skip
    assert 5.99 <= sw.safe_horizon[0] <= 6.0 and sw.safe_horizon[1] == 10.0


def test_the_ground_counts_in_3d() -> None:
    agent = Agent(position=(0.0, 0.0, 3.0), velocity=(0.0, 0.0, -1.0),
                  preferred_velocity=(0.0, 0.0, -1.0), radius=0.5, max_speed=1.0)  # fmt: skip
    opts = Options(time_horizon=10.0, obstacle_time_horizon=1.0, time_step=0.1,
                   safety_margin=0.0)  # fmt: skip
    sel = select_velocity(agent, (), [Ground(0.0)], opts)
    assert 2.49 <= sel.safe_horizon_s <= 2.5


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-8, 8),
    st.floats(-8, 8),
    st.floats(-2, 2),
    st.floats(-2, 2),
    st.floats(0.2, 1.0),
    st.one_of(st.floats(0.3, 3.0), st.just(6.0)),
)
def test_safe_horizon_is_never_longer_than_the_true_contact_time(px, py, vx, vy, r, tau_o):
    # tau_o = 6 s = the horizon: answers that meet their rows skip the contact check (the
    # rows exclude the whole truncated VO), so this also tests that shortcut.
    # A box-shaped block and a wall; any start outside them.
    shapes = [Polygon(((2.0, 2.0), (4.0, 2.0), (4.0, 4.0), (2.0, 4.0))),
              Polygon(((-5.0, -3.0), (5.0, -3.0)), closed=False)]  # fmt: skip
    scene = Scene(shapes, 2)
    if _contact_time_by_sampling(scene, (px, py), (0.0, 0.0), r, 0.0) == 0.0:
        return  # starts touching
    agent = Agent(position=(px, py), velocity=(vx, vy), preferred_velocity=(vx, vy),
                  radius=r, max_speed=3.0)  # fmt: skip
    opts = Options(time_horizon=6.0, obstacle_time_horizon=tau_o, time_step=0.1,
                   safety_margin=0.0)  # fmt: skip
    sel = select_velocity(agent, (), shapes, opts)
    true_t = _contact_time_by_sampling(scene, (px, py), sel.velocity, r, 6.0)
    assert sel.safe_horizon_s <= true_t + 6.0 / 20_000 + 1e-9
    if sel.status.value in ("optimal", "grid"):
        assert true_t >= tau_o * (1 - 1e-3) - 6.0 / 20_000


def test_boxes_in_3d_by_brute_force() -> None:
    box = Box((5.0, 0.0, 2.0), (1.0, 1.0, 2.0))
    scene = Scene([box], 3)
    agent = Agent(position=(0.0, 0.0, 2.0), velocity=(1.0, 0.0, 0.0),
                  preferred_velocity=(1.0, 0.0, 0.0), radius=0.5, max_speed=1.0)  # fmt: skip
    opts = Options(time_horizon=10.0, obstacle_time_horizon=1.0, time_step=0.1,
                   safety_margin=0.0)  # fmt: skip
    sel = select_velocity(agent, (), [box], opts)
    true_t = _contact_time_by_sampling(scene, agent.position, sel.velocity, 0.5, 10.0)
    assert sel.status.value == "optimal"
    assert abs(sel.safe_horizon_s - true_t) <= 3e-3 and 3.49 <= true_t <= 3.51


def test_an_agent_aimed_at_a_corner_with_no_row_is_not_optimal() -> None:
    # At a convex corner both edges' velocity obstacles defer to the other ("foreign"
    # legs), so RVO2's obstacle ORCA gives this agent no row at all (the pyrvo wheel,
    # RVO2 2.0.3, too: 0 ORCA lines with both edges as obstacle neighbours). The answer
    # is the preferred velocity, straight at the block; the contact check catches it.
    import pyrvo

    block = Polygon(((2.0, 2.0), (4.0, 2.0), (4.0, 4.0), (2.0, 4.0)))
    sim = pyrvo.RVOSimulator(0.1, 15.0, 10, 6.0, 6.0, 1.0, 3.0)
    sim.add_obstacle(list(block.vertices))
    sim.process_obstacles()
    a = sim.add_agent((1.0, 0.0))
    sim.set_agent_velocity(a, (1.0, 2.0))
    sim.set_agent_pref_velocity(a, (1.0, 2.0))
    sim.do_step()
    assert sim.get_agent_num_obstacle_neighbors(a) == 2 and sim.get_agent_num_orca_lines(a) == 0
    agent = Agent(position=(1.0, 0.0), velocity=(1.0, 2.0), preferred_velocity=(1.0, 2.0),
                  radius=1.0, max_speed=3.0)  # fmt: skip
    opts = Options(time_horizon=6.0, obstacle_time_horizon=6.0, time_step=0.1,
                   safety_margin=0.0)  # fmt: skip
    sel = select_velocity(agent, (), [block], opts)
    assert sel.velocity == (1.0, 2.0) and sel.status.value == "relaxed"
    # It touches the corner's circle: |(1 + t, 2 t) - (2, 2)|^2 = 5 (1 - t)^2 = 1.
    t = 1.0 - 1.0 / math.sqrt(5.0)
    assert abs(sel.safe_horizon_s - t) < 1e-6
    sw = select_velocities(np.array([[1.0, 0.0]]), np.array([[1.0, 2.0]]),
                           np.array([[1.0, 2.0]]), np.array([1.0]), np.array([3.0]),
                           options=opts, shapes=[block])  # fmt: skip
    assert sw.status[0] == K.STATUS_RELAXED and abs(sw.safe_horizon[0] - t) < 1e-6


def test_a_contact_after_the_time_horizon_but_before_the_obstacle_horizon_is_no_claim() -> None:
    # time_horizon 2 s, obstacle_time_horizon 6 s: an answer that touches a shape at 4 s
    # keeps the safe horizon's cap (2 s) but is no claim (the check follows it 6 s).
    from solver.select import shape_horizons

    opts = Options(time_horizon=2.0, obstacle_time_horizon=6.0, time_step=0.1,
                   safety_margin=0.0)  # fmt: skip
    for shape, p, v in ((Polygon(((5.5, -5.0), (5.5, 5.0)), closed=False), (0.0, 0.0),
                         (1.0, 0.0)),
                        (Box((5.5 + 1.0, 0.0, 2.0), (1.0, 1.0, 2.0)), (0.0, 0.0, 2.0),
                         (1.0, 0.0, 0.0))):  # fmt: skip
        d = len(p)
        out = K.ChainOut(np.array([v]), np.array([K.STATUS_OPTIMAL]), np.array([-1]),
                         np.array([2.0]))  # fmt: skip
        shape_horizons(Scene([shape], d), np.array([p]), np.array([1.5]), out, opts)
        # The ball (1.5 m) reaches the face at x = 5.5 after 4 s.
        assert out.status[0] == K.STATUS_RELAXED and out.horizon[0] == 2.0, d


def test_an_answer_grazing_a_corner_keeps_its_claim() -> None:
    # An answer on a row's line is tangent to the velocity obstacle: its motion passes a
    # corner at exactly the radius, which is no contact.
    block = Polygon(((2.0, 2.0), (4.0, 2.0), (4.0, 4.0), (2.0, 4.0)))
    opts = Options(time_horizon=6.0, obstacle_time_horizon=6.0, time_step=0.1,
                   safety_margin=0.0)  # fmt: skip
    agent = Agent(position=(-1.0, -4.0), velocity=(1.0, 2.0), preferred_velocity=(1.0, 2.0),
                  radius=1.0, max_speed=3.0)  # fmt: skip
    sel = select_velocity(agent, (), [block], opts)
    assert sel.velocity != (1.0, 2.0)  # a row moved it
    assert _contact_time_by_sampling(Scene([block], 2), agent.position, sel.velocity, 1.0,
                                     6.0) == math.inf  # fmt: skip
    assert sel.status.value == "optimal" and sel.safe_horizon_s == 6.0


def test_perceived_neighbour_states_among_polygons_take_the_one_call_path() -> None:
    # With neighbour states (the simulator's sensing path) the speed limits of the
    # neighbours' bodies follow the agents' in the kernel's arguments.
    rng = np.random.default_rng(0)
    n = 30
    P = rng.uniform(-10, 10, (n, 2))
    V = rng.uniform(-1, 1, (n, 2))
    VP = -P / np.linalg.norm(P, axis=1, keepdims=True)
    R, S = np.full(n, 0.3), np.full(n, 2.0)
    opts = Options(time_step=0.1, neighbor_distance=8.0, max_neighbors=6)
    from solver.neighbors import find_neighbors

    idx = find_neighbors(P, 8.0, 6)
    k = np.where(idx >= 0, idx, 0)
    shapes = [Polygon(((2.0, 2.0), (3.0, 2.0), (3.0, 3.0), (2.0, 3.0)))]
    plain = select_velocities(P, V, VP, R, S, options=opts, neighbors=idx, shapes=shapes)
    same = select_velocities(P, V, VP, R, S, options=opts, neighbors=idx, shapes=shapes,
                             neighbor_states=(P[k], V[k], np.zeros(idx.shape)))  # fmt: skip
    assert same.build_us == 0.0  # the one-call path answered
    np.testing.assert_array_equal(plain.velocities, same.velocities)
    np.testing.assert_array_equal(plain.safe_horizon, same.safe_horizon)


def test_a_huge_speed_limit_does_not_turn_the_check_off() -> None:
    # One agent's speed limit near the largest float: the contact check's cells are
    # capped at the scene's size, and every answer is still checked.
    block = Polygon(((2.0, 2.0), (4.0, 2.0), (4.0, 4.0), (2.0, 4.0)))
    opts = Options(time_horizon=6.0, obstacle_time_horizon=6.0, time_step=0.1,
                   safety_margin=0.0)  # fmt: skip
    P = np.array([[1.0, 0.0], [100.0, 100.0]])
    V = np.array([[1.0, 2.0], [0.0, 0.0]])
    for big in (2.5e307, 1e308):
        VP = np.array([[1.0, 2.0], [big * 0.7, 0.0]])
        sw = select_velocities(P, V, VP, np.array([1.0, 1.0]), np.array([3.0, big]),
                               options=opts, shapes=[block])  # fmt: skip
        assert sw.status[0] == K.STATUS_RELAXED
        assert abs(sw.safe_horizon[0] - (1.0 - 1.0 / math.sqrt(5.0))) < 1e-6
