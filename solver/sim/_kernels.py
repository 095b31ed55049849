"""Compiled per-step helpers of the simulator."""

from __future__ import annotations

import math

import numpy as np

from .._jit import njit, prange, ticks
from .._kernels import _select_blocks, select_batch, task_blocks, task_split
from ..neighbors import _bucket, cell_box, grid_knn, grid_knn_range, grid_serves, in_cell
from ..steering import _update_blocked, toward_one, turn_one


@njit
def nearest_ratio(pos, idx, radii):
    """Smallest distance / sum of radii between each agent and its nearest neighbour."""
    return _nearest_ratio(pos, idx, radii, 0, idx.shape[0])


@njit(inline="always")
def _nearest_ratio(pos, idx, radii, lo, hi):
    """:func:`nearest_ratio` over agents lo..hi - 1."""
    d = pos.shape[1]
    best = math.inf
    if idx.shape[1] == 0:
        return best
    for i in range(lo, hi):
        k = idx[i, 0]
        if k < 0:
            continue
        dist2 = 0.0
        for a in range(d):
            diff = pos[k, a] - pos[i, a]
            dist2 += diff * diff
        r = math.sqrt(dist2) / (radii[i] + radii[k])
        if r < best:
            best = r
    return best


@njit
def segment_gap(px, py, pz, wx, wy, wz, dt):
    """Smallest |p + w t| over t in [0, dt] [m], the t where it occurs [s], and |p + w dt|
    (the gap at the end of the step) [m], for a relative position p and velocity w."""
    ww = wx * wx + wy * wy + wz * wz
    t = -(px * wx + py * wy + pz * wz) / ww if ww > 0.0 else 0.0
    t = min(max(t, 0.0), dt)
    gx = px + wx * t
    gy = py + wy * t
    gz = pz + wz * t
    ex = px + wx * dt
    ey = py + wy * dt
    ez = pz + wz * dt
    return (math.sqrt(gx * gx + gy * gy + gz * gz), t,
            math.sqrt(ex * ex + ey * ey + ez * ez))  # fmt: skip


@njit
def segment_gaps(P, W, dt, out_min, out_t, out_end):
    """segment_gap over flat arrays: P, W (m, d) -> out_min, out_t, out_end (m,)."""
    m, d = P.shape
    for k in range(m):
        pz = P[k, 2] if d == 3 else 0.0
        wz = W[k, 2] if d == 3 else 0.0
        out_min[k], out_t[k], out_end[k] = segment_gap(P[k, 0], P[k, 1], pz, W[k, 0], W[k, 1],
                                                       wz, dt)  # fmt: skip


def _grid_contacts(pos, vel, radii, dt, tol, coords, order, start, spos, scell, mask, inv_cell,
                   reach, min_ratio, counts):  # fmt: skip
    """Continuous check of every pair (i < m) of agents within ``reach`` [m], from the
    step's hashed grid (solver/neighbors.py): per agent i, ``min_ratio[i]`` the smallest
    gap over the step / sum of radii of its pairs, ``counts[i]`` how many of them are in
    contact during the step (ratio < 1 - tol) and at its end. Agents are independent."""
    n, d = pos.shape
    reach2 = reach * reach
    empty = np.empty(0, dtype=np.int64)
    for t in prange(n):
        i = order[t]
        best = math.inf
        hits = 0
        ends = 0
        lx, ly, lz, wx, wy, wz = cell_box(pos, i, reach, inv_cell)
        for cx in range(lx, lx + wx):
            for cy in range(ly, ly + wy):
                for cz in range(lz, lz + wz):
                    best, hits, ends = _contact_cell(pos, vel, radii, dt, tol, reach2, order,
                                                     start, spos, scell, mask, i, cx, cy, cz,
                                                     best, hits, ends, empty, empty, n)  # fmt: skip
        min_ratio[i] = best
        counts[i, 0] = hits
        counts[i, 1] = ends


@njit(inline="always")
def _contact_cell(pos, vel, radii, dt, tol, reach2, order, start, spos, scell, mask, i, cx, cy,
                  cz, best, hits, ends, keys, end_keys, n):  # fmt: skip
    """Agent i's pairs (i < m) in cell (cx, cy, cz): the running smallest ratio and counts
    (and, where ``keys`` / ``end_keys`` have room, the pair keys i n + m at the counts)."""
    d = pos.shape[1]
    b = _bucket(cx, cy, cz, mask)
    for q in range(start[b], start[b + 1]):
        m = order[q]
        if m <= i or not in_cell(scell, q, cx, cy, cz) or _far(spos, q, pos, i, d, reach2):
            continue
        ratio, at_end = _pair(pos, vel, radii, dt, d, i, m, reach2, tol)
        if ratio < best:
            best = ratio
        if ratio < 1.0 - tol:
            if hits < keys.shape[0]:
                keys[hits] = i * n + m
            hits += 1
        if at_end:
            if ends < end_keys.shape[0]:
                end_keys[ends] = i * n + m
            ends += 1
    return best, hits, ends


grid_contacts = njit(_grid_contacts)
grid_contacts_parallel = njit(parallel=True)(_grid_contacts)


@njit(inline="always")
def _far(spos, q, pos, i, d, reach2):
    """Whether the agent at grid slot q is further than sqrt(reach2) from agent i."""
    dx = spos[q, 0] - pos[i, 0]
    dy = spos[q, 1] - pos[i, 1]
    dz = spos[q, 2] - pos[i, 2] if d == 3 else 0.0
    return dx * dx + dy * dy + dz * dz > reach2


@njit(inline="always")
def _pair(pos, vel, radii, dt, d, i, m, reach2, tol):
    """(smallest gap over the step / sum of radii, in contact at its end) of agents i, m."""
    px = pos[m, 0] - pos[i, 0]
    py = pos[m, 1] - pos[i, 1]
    pz = pos[m, 2] - pos[i, 2] if d == 3 else 0.0
    wz = vel[m, 2] - vel[i, 2] if d == 3 else 0.0
    g, _, e = segment_gap(px, py, pz, vel[m, 0] - vel[i, 0], vel[m, 1] - vel[i, 1], wz, dt)
    r = radii[i] + radii[m]
    return g / r, e < r * (1.0 - tol)


@njit
def grid_contact_keys(pos, vel, radii, dt, tol, coords, order, start, spos, scell, mask,
                      inv_cell, reach, keys, ends):  # fmt: skip
    """The pair keys (i n + m, i < m) that _grid_contacts counted: in contact during the
    step into ``keys``, at its end into ``ends`` (both sized from its counts)."""
    n = pos.shape[0]
    reach2 = reach * reach
    a = 0
    e = 0
    for i in range(n):
        lx, ly, lz, wx, wy, wz = cell_box(pos, i, reach, inv_cell)
        for cx in range(lx, lx + wx):
            for cy in range(ly, ly + wy):
                for cz in range(lz, lz + wz):
                    _, a, e = _contact_cell(pos, vel, radii, dt, tol, reach2, order, start,
                                            spos, scell, mask, i, cx, cy, cz, math.inf, a, e,
                                            keys, ends, n)  # fmt: skip


@njit
def advance(pos, vel, dt, path, out):
    """out = pos + vel dt (the straight motion of the step); path += its length [m]."""
    n, d = pos.shape
    for i in range(n):
        s2 = 0.0
        for a in range(d):
            step = vel[i, a] * dt
            out[i, a] = pos[i, a] + step
            s2 += step * step
        path[i] += math.sqrt(s2)


@njit
def contact_totals(best, counts):
    """(pairs in contact during the step, at its end, the smallest ratio) over the
    per-agent results of :func:`grid_contacts`."""
    hits = 0
    ends = 0
    smallest = math.inf
    for i in range(best.shape[0]):
        hits += counts[i, 0]
        ends += counts[i, 1]
        smallest = min(smallest, best[i])
    return hits, ends, smallest


@njit
def max_norm(vel):
    """The largest row norm of (n, d) velocities [m/s] (0 for none)."""
    n, d = vel.shape
    best = 0.0
    for i in range(n):
        s2 = 0.0
        for a in range(d):
            s2 += vel[i, a] * vel[i, a]
        best = max(best, s2)
    return math.sqrt(best)


@njit
def at_goals(goals, pos, tol, has_goal, cur, last, out):
    """out[i]: agent i has a goal, is within ``tol[i]`` [m] of it and (``last`` not empty)
    at its last waypoint."""
    n, d = pos.shape
    for i in range(n):
        ok = has_goal[i] and not (last.shape[0] and cur[i] < last[i])
        if ok:
            dist2 = 0.0
            for a in range(d):
                g = goals[i, a] - pos[i, a]
                dist2 += g * g
            ok = math.sqrt(dist2) <= tol[i]
        out[i] = ok


@njit
def all_arrived(goals, pos, tol, has_goal, cur, last):
    """Whether every agent with a goal is within ``tol`` [m] of it, and (``last`` not
    empty) at its last waypoint."""
    n, d = pos.shape
    for i in range(n):
        if not has_goal[i]:
            continue
        if last.shape[0] and cur[i] < last[i]:
            return False
        dist2 = 0.0
        for a in range(d):
            g = goals[i, a] - pos[i, a]
            dist2 += g * g
        if math.sqrt(dist2) > tol[i]:
            return False
    return True


@njit
def contact_reach(rmax, vmax, dt):
    """The distance [m] within which a pair of agents can touch during a step of ``dt``
    [s]: twice the largest radius plus twice the largest speed's travel (and a hair)."""
    return 2.0 * rmax + 2.0 * vmax * dt + 1e-9


@njit
def preferred_range(lo, hi, target, pos, pref_speed, has_goal, fixed, goal_pref, pref, bias,
                    blocked, bias_reach, parked, idx, noise):  # fmt: skip
    """The preferred velocities of agents lo..hi - 1 (step 3 of :func:`swarm_step`): toward
    the goals into ``goal_pref`` (:func:`solver.steering.toward_one`), then into ``pref``
    turned right where one of its neighbours ``idx`` lies ahead (with ``bias`` [rad] not
    0: by ``bias`` plus up to a right angle as ``blocked`` grows; ``parked`` agents never
    count as ahead), plus the perturbation ``noise`` (none when it has no rows)."""
    d = pos.shape[1]
    turn = 0.5 * math.pi - bias
    for i in range(lo, hi):
        toward_one(i, target, pos, pref_speed, has_goal, fixed, goal_pref)
        for a in range(d):
            pref[i, a] = goal_pref[i, a]
        if bias != 0.0:
            turn_one(i, pref, pos, idx, bias + turn * blocked[i], bias_reach, parked)
        if noise.shape[0]:
            for a in range(d):
                pref[i, a] = pref[i, a] + noise[i, a]


@njit(inline="always")
def _flown(v, pref, coop, all_coop, new_v, lo, hi):
    """The velocities agents lo..hi - 1 fly into ``new_v``: the selection's ``v``, a
    non-cooperative agent's preferred velocity; False (at the first) when one of ``v`` is
    not finite."""
    d = new_v.shape[1]
    for i in range(lo, hi):
        for a in range(d):
            if not math.isfinite(v[i, a]):
                return False
            new_v[i, a] = v[i, a] if all_coop or coop[i] else pref[i, a]
    return True


def _swarm_front(tasks, B, pos, vel, target, pref_speed, has_goal, fixed, bias, bias_reach,
                 blocked, parked, noise, coords, order, start, spos, scell, mask, inv_cell, nd,
                 idx, d2, method, radius, speed, margin, prio, coop, resp, obs_pos, obs_radius,
                 obs_valid, limits, tau, obstacle_tau, dt_sel, accel, weights, x_start, x_rows, X,
                 chain_opt, all_coop, out, goal_pref, pref, new_v, radii, nearest,
                 flown):  # fmt: skip
    """Steps 2 to 4 of :func:`swarm_step` in one parallel loop over the selection's tasks
    (:func:`solver._kernels.select_batch`'s runs of blocks of B agents): each task takes
    its own agents' neighbours (:func:`solver.neighbors.grid_knn_range`), preferred
    velocities (:func:`preferred_range`), nearest-neighbour ratio into ``nearest[t]``,
    selection (its blocks) and flown velocities (``flown[t]``: all finite). Each agent's
    row of every array is the one the steps taken one after the other write, and a thread
    keeps its agents' rows from the neighbours to the answers (one parallel loop a step
    instead of two, which is what two threads gain on at a few hundred agents)."""
    n = pos.shape[0]
    blocks, tasks, B = task_split(n, tasks, B)
    tasks = min(tasks, nearest.shape[0], flown.shape[0])  # (the caller sized them alike)
    for t in prange(tasks):
        c0, c1 = task_blocks(t, tasks, blocks)
        lo = c0 * B
        hi = min(n, c1 * B)
        grid_knn_range(lo, hi, pos, coords, order, start, spos, scell, mask, inv_cell, nd, idx,
                       d2)  # fmt: skip
        preferred_range(lo, hi, target, pos, pref_speed, has_goal, fixed, goal_pref, pref, bias,
                        blocked, bias_reach, parked, idx, noise)  # fmt: skip
        nearest[t] = _nearest_ratio(pos, idx, radii, lo, hi)
        _select_blocks(c0, c1, B, method, pos, vel, pref, radius, speed, margin, prio, coop,
                       resp, idx, obs_pos, obs_radius, obs_valid, limits, tau, obstacle_tau,
                       dt_sel, accel, weights, x_start, x_rows, X, chain_opt, out)  # fmt: skip
        flown[t] = _flown(out.v, pref, coop, all_coop, new_v, lo, hi)


swarm_front_parallel = njit(parallel=True)(_swarm_front)


#: :func:`swarm_step`'s answers: the step is done; or it changed nothing and the caller
#: runs the general step instead, declined at once (a crowd the grid does not serve) or
#: after the selection (an answer that is not finite, a contact reach beyond the grid).
STEP_DONE = 0
STEP_CROWDED = 1
STEP_UNSERVED = 2


@njit
def swarm_step(pos, vel, steer, grid, nbrs, sel, contact, out, goal_pref, pref, new_v, moved,
               path, status_totals, par):  # fmt: skip
    """One simulator step of a swarm that the compiled selection answers (no shapes,
    circles, sensing, waypoints or turn-limited or acceleration dynamics), in one call:
    the composition of the step's kernels in the simulator's order, each the one the
    step-by-step path calls or a loop over the same per-agent body
    (:func:`solver.sim.engine.simulate` says which):

    1. the hashed grid of the positions, where one serves
       (:func:`solver.neighbors.grid_serves`, :class:`~solver.neighbors.SpatialIndex`'s rule);
    2. the nearest neighbours (:func:`solver.neighbors.grid_knn`);
    3. the preferred velocities (:func:`preferred_range`): toward the goals
       (:func:`solver.steering.toward`), the right-hand turn
       (:func:`solver.steering.turn_right`, agents at their goals parked), the
       perturbation ``noise`` (drawn by the caller);
    4. the selection (:func:`solver._kernels.select_batch`) into ``out``; a
       non-cooperative agent flies its preferred velocity;
    5. the continuous contact scan of the step's motion
       (:func:`grid_contacts`, :func:`contact_totals`);
    6. then, and only then, the state: the blocked shares
       (:func:`solver.steering._update_blocked`), the status totals of the cooperative
       agents, the motion (:func:`advance`) into ``moved``.

    ``par``: over all of numba's threads, the same answers: steps 2 to 4 in one parallel
    loop (:func:`_swarm_front`), step 5 in another. Returns (``STEP_DONE``,
    ``STEP_CROWDED`` or ``STEP_UNSERVED``, nearest-neighbour distance ratio, pairs in
    contact during the step, at its end, the smallest gap ratio, every agent with a goal
    arrived). When declined, nothing the
    caller keeps between steps (``path``, ``status_totals``, the blocked shares) has
    changed."""
    (target, pref_speed, has_goal, fixed, tol, bias, bias_reach, blocked, smooth, noise,
     cur, last) = steer  # fmt: skip
    coords, order, start, spos, scell, mask, cell, max_occupancy = grid
    inv_cell = 1.0 / cell
    nd, idx, d2 = nbrs
    (method, radius, speed, margin, prio, coop, resp, obs_pos, obs_radius, obs_valid, limits,
     tau, obstacle_tau, dt_sel, accel, weights, x_start, x_rows, X, chain_opt, tasks, block,
     all_coop) = sel  # fmt: skip
    radii, rmax, dt, tol_c, contact_max, best, counts = contact
    n, d = pos.shape
    far = 0.0 * nd
    # 1. The grid, where it serves (SpatialIndex's rule).
    if not grid_serves(pos, cell, coords, order, start, spos, scell, mask, max_occupancy):
        return STEP_CROWDED, far, 0, 0, far, False
    # 2.-4. The neighbours, the preferred velocities, the selection.
    parked = np.zeros(n if bias != 0.0 else 0, dtype=np.bool_)
    if bias != 0.0:
        at_goals(target, pos, tol, has_goal, cur, last, parked)
    if par:
        _, T, B = task_split(n, tasks, block)
        near = np.empty(T)
        flown = np.empty(T, dtype=np.bool_)
        swarm_front_parallel(T, B, pos, vel, target, pref_speed, has_goal, fixed,
                             bias, bias_reach, blocked, parked, noise, coords, order, start, spos,
                             scell, mask, inv_cell, nd, idx, d2, method, radius, speed, margin,
                             prio, coop, resp, obs_pos, obs_radius, obs_valid, limits, tau,
                             obstacle_tau, dt_sel, accel, weights, x_start, x_rows, X, chain_opt,
                             all_coop, out, goal_pref, pref, new_v, radii, near,
                             flown)  # fmt: skip
        nearest = math.inf
        for t in range(T):
            if not flown[t]:
                return STEP_UNSERVED, far, 0, 0, far, False
            if near[t] < nearest:
                nearest = near[t]
    else:
        grid_knn(pos, coords, order, start, spos, scell, mask, inv_cell, nd, idx, d2)
        preferred_range(0, n, target, pos, pref_speed, has_goal, fixed, goal_pref, pref, bias,
                        blocked, bias_reach, parked, idx, noise)  # fmt: skip
        select_batch(method, pos, vel, pref, radius, speed, margin, prio, coop, resp, idx,
                     obs_pos, obs_radius, obs_valid, limits, tau, obstacle_tau, dt_sel, accel,
                     weights, x_start, x_rows, X, chain_opt, out, tasks, block)  # fmt: skip
        if not _flown(out.v, pref, coop, all_coop, new_v, 0, n):
            return STEP_UNSERVED, far, 0, 0, far, False
        nearest = nearest_ratio(pos, idx, radii)
    # 5. The contact scan of the motion.
    hits = 0
    ends = 0
    smallest = math.inf
    if n >= 2:
        reach = contact_reach(rmax, max_norm(new_v), dt)
        if not reach <= contact_max:
            return STEP_UNSERVED, far, 0, 0, far, False
        if par:
            grid_contacts_parallel(pos, new_v, radii, dt, tol_c, coords, order, start, spos,
                                   scell, mask, inv_cell, reach, best, counts)  # fmt: skip
        else:
            grid_contacts(pos, new_v, radii, dt, tol_c, coords, order, start, spos, scell, mask,
                          inv_cell, reach, best, counts)  # fmt: skip
        hits, ends, smallest = contact_totals(best, counts)
    # 6. The state.
    if bias != 0.0:
        _update_blocked(blocked, goal_pref, new_v, smooth)
    for i in range(n):
        if all_coop or coop[i]:
            status_totals[out.status[i]] += 1
    advance(pos, new_v, dt, path, moved)
    return (STEP_DONE, nearest, hits, ends, smallest,
            all_arrived(target, moved, tol, has_goal, cur, last))  # fmt: skip


@njit
def swarm_steps(m_max, stop_on_done, pos, vel, goals, blocked, smooth, noise, waypoints, grid,
                nbrs, sel, contact, out, goal_pref, pref, path, status_totals, par, pos_out,
                vel_out, pos_last, nearest, smallest, spent):  # fmt: skip
    """Up to ``m_max`` steps of :func:`swarm_step` in one call, each from the state the one
    before left, while the steps are uneventful: it stops after a step whose contact scan
    found a pair in contact (its pairs' keys are the caller's to find), after the step in
    which every agent with a goal arrived (``stop_on_done``), or at a step
    :func:`swarm_step` declines (which changes nothing, as there).

    ``goals``: :func:`swarm_step`'s steering arguments before the blocked shares;
    ``noise`` (m_max, n, d) the steps' perturbations (no rows: none); ``waypoints`` the
    last two. Writes the state after the last step taken into ``pos_out``/``vel_out``
    and its starting positions into ``pos_last``; per step k taken, the nearest-neighbour
    ratio ``nearest[k]``, the scan's smallest gap ratio ``smallest[k]`` and its cost
    ``spent[k]`` in ticks (:func:`solver._jit.ticks`). Returns (steps taken,
    ``STEP_DONE`` or the code of the step declined, the last step's pairs in contact during
    it and at its end, every agent with a goal arrived after it, the ticks of the declined
    attempt)."""
    target, pref_speed, has_goal, fixed, tol, bias, bias_reach = goals
    cur, last = waypoints
    n, d = pos.shape
    no_noise = np.empty((0, d))
    bufs_p = (np.empty((n, d)), np.empty((n, d)))
    bufs_v = (np.empty((n, d)), np.empty((n, d)))
    p = pos
    v = vel
    start = pos
    taken = 0
    code = STEP_DONE
    hits = 0
    ends = 0
    done = False
    t_prev = ticks()
    for k in range(m_max):
        noise_k = noise[k] if noise.shape[0] else no_noise
        steer = (target, pref_speed, has_goal, fixed, tol, bias, bias_reach, blocked, smooth,
                 noise_k, cur, last)  # fmt: skip
        moved = bufs_p[k % 2]
        new_v = bufs_v[k % 2]
        c, near, h, e, small, arrived = swarm_step(p, v, steer, grid, nbrs, sel, contact, out,
                                                   goal_pref, pref, new_v, moved, path,
                                                   status_totals, par)  # fmt: skip
        if c != STEP_DONE:
            code = c
            break
        t = ticks()
        spent[k] = t - t_prev
        t_prev = t
        nearest[k] = near
        smallest[k] = small
        start = p
        p = moved
        v = new_v
        taken = k + 1
        hits = h
        ends = e
        done = arrived
        if h or e or (stop_on_done and arrived):
            break
    tail = ticks() - t_prev
    for i in range(n):
        for a in range(d):
            pos_out[i, a] = p[i, a]
            vel_out[i, a] = v[i, a]
            pos_last[i, a] = start[i, a]
    return taken, code, hits, ends, done, tail
