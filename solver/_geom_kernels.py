"""Compiled pair geometry: ORCA's ``u`` and normal, half-space rows, exact VO tests.

The one implementation of the truncated-VO geometry; :mod:`solver.geometry` exposes it
vectorised over numpy arrays, :mod:`solver.constraints` fills constraint rows with it.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit

_TINY = 1e-12
METHOD_ORCA = 0
METHOD_VO = 1
METHOD_RVO = 2
#: The default safety margin of a pair [m] in 2D and in 3D (index ``dim - 2``):
#: ``min(MARGIN_STEPS[dim - 2] * max(s_i, s_k) * dt, MARGIN_RADII[dim - 2] * min(r_i, r_k))``,
#: see :func:`pair_margin` (the measurements: benchmarks/safety/defaults.md).
MARGIN_STEPS = (1.2, 0.8)
MARGIN_RADII = (0.2, 0.15)


@njit
def pair_margin(fixed, s_i, s_k, r_i, r_k, dt, dim):
    """The safety margin added to the pair's combined radius [m]: ``fixed`` when it is a
    number (``options.safety_margin``, used exactly), else derived from the time step,
    the pair's speed limits s [m/s], radii r [m] and the dimension -- symmetric in the
    pair, so both of its ORCA half-planes come from one VO and keep their reciprocity.

    Why: ORCA's half-planes keep a pair apart in continuous time only while both answers
    meet them; a least-violation (``relaxed``) answer misses them by some velocity and is
    then held for a whole step, so the pair can close by up to that miss times ``dt``
    before anyone reacts, and in a crush the misses repeat step after step. The buffer is
    a multiple of one step of travel at the pair's larger speed limit, capped at a share
    of the smaller radius; both factors are measured, per dimension, as the smallest that
    left no collision episode in the dense benchmarks (benchmarks/safety/defaults.md):
    in 2D 1.2 steps (0.3 m on RVO2's Circle, dt 0.25: 0.1 m and 0.2 m still collided on
    Circle-128 once RVO2's 1e-4 perturbation changed the path), in 3D 0.8 steps (0.2 m on
    RVO2-3D's Sphere, dt 0.125: 0.05/0.1/0.125/0.15 m left 287/69/29/1 episodes; 0.3 m
    jammed it). The cap (0.2 of the radius in 2D, 0.15 in 3D) keeps a margin comparable
    to the gaps between small agents from deadlocking tight circles.
    """
    if math.isfinite(fixed):
        return fixed
    k = 0 if dim == 2 else 1
    return min(MARGIN_STEPS[k] * max(s_i, s_k) * dt, MARGIN_RADII[k] * min(r_i, r_k))


@njit
def shape_margins(fixed, s, r, dt, dim, out):
    """:func:`pair_margin` of each agent (speed limits s, radii r) with a shape at rest."""
    for i in range(s.shape[0]):
        out[i] = pair_margin(fixed, s[i], 0.0, r[i], r[i], dt, dim)


@njit
def _cb2(px, py, xx, xy, R, inv_tau, inv_dt, tbx, tby):
    """2D closest boundary point: (u, n) of the truncated VO, see geometry.closest_boundary."""
    dsq = px * px + py * py
    rsq = R * R
    if dsq > rsq:
        # No collision.
        wx = xx - inv_tau * px
        wy = xy - inv_tau * py
        wl2 = wx * wx + wy * wy
        dot1 = wx * px + wy * py
        if dot1 < 0.0 and dot1 * dot1 > rsq * wl2:
            # Project on the cut-off circle.
            wl = math.sqrt(wl2)
            nx = wx / wl
            ny = wy / wl
            s = R * inv_tau - wl
            return s * nx, s * ny, nx, ny
        # Project on the legs. Head-on (x on the axis, det = 0 up to rounding) takes the
        # right leg: both agents of the pair then turn to their own right. Without the
        # tolerance, noise of 1e-16 picks the side and both may turn the same way.
        leg = math.sqrt(dsq - rsq)
        det = px * wy - py * wx
        if det > 1e-9 * math.sqrt(dsq * (wl2 + xx * xx + xy * xy)):
            dx = (px * leg - py * R) / dsq
            dy = (px * R + py * leg) / dsq
        else:
            dx = -(px * leg + py * R) / dsq
            dy = -(-px * R + py * leg) / dsq
        dp = xx * dx + xy * dy
        return dp * dx - xx, dp * dy - xy, -dy, dx
    # Collision: project on the cut-off circle of the time step.
    wx = xx - inv_dt * px
    wy = xy - inv_dt * py
    wl = math.sqrt(wx * wx + wy * wy)
    if wl > _TINY:
        nx = wx / wl
        ny = wy / wl
    elif dsq > _TINY:
        # No preferred direction: straight away from the neighbour.
        d = math.sqrt(dsq)
        nx = -px / d
        ny = -py / d
    else:
        # Coincident centres and velocities: the caller's tie-break.
        nx = tbx
        ny = tby
    s = R * inv_dt - wl
    return s * nx, s * ny, nx, ny


@njit
def _right3(px, py, pz):
    """Unit vector to the right of heading p: p x z_up, or p x x_axis when p is vertical."""
    rx = py
    ry = -px
    rz = 0.0
    nr = math.sqrt(rx * rx + ry * ry)
    if nr <= 1e-9 * max(math.sqrt(px * px + py * py + pz * pz), 1.0):
        rx = 0.0
        ry = pz
        rz = -py
        nr = math.sqrt(ry * ry + rz * rz)
    return rx / nr, ry / nr, rz / nr


@njit
def _cb3(px, py, pz, xx, xy, xz, R, inv_tau, inv_dt, tbx, tby, tbz):
    """3D closest boundary point: (u, n) of the truncated VO."""
    dsq = px * px + py * py + pz * pz
    rsq = R * R
    if dsq > rsq:
        wx = xx - inv_tau * px
        wy = xy - inv_tau * py
        wz = xz - inv_tau * pz
        wl2 = wx * wx + wy * wy + wz * wz
        dot1 = wx * px + wy * py + wz * pz
        if dot1 < 0.0 and dot1 * dot1 > rsq * wl2:
            # Project on the cut-off sphere.
            wl = math.sqrt(wl2)
            nx = wx / wl
            ny = wy / wl
            nz = wz / wl
            s = R * inv_tau - wl
            return s * nx, s * ny, s * nz, nx, ny, nz
        # Project on the cone.
        b = px * xx + py * xy + pz * xz
        cx = py * xz - pz * xy
        cy = pz * xx - px * xz
        cz = px * xy - py * xx
        c = xx * xx + xy * xy + xz * xz - (cx * cx + cy * cy + cz * cz) / (dsq - rsq)
        t = (b + math.sqrt(max(b * b - dsq * c, 0.0))) / dsq
        wwx = xx - t * px
        wwy = xy - t * py
        wwz = xz - t * pz
        wwl = math.sqrt(wwx * wwx + wwy * wwy + wwz * wwz)
        xl = math.sqrt(xx * xx + xy * xy + xz * xz)
        if wwl > 1e-9 * max(xl, 1.0):
            nx = wwx / wwl
            ny = wwy / wwl
            nz = wwz / wwl
            s = R * t - wwl
            return s * nx, s * ny, s * nz, nx, ny, nz
        # x on the cone's axis (exact head-on): every generator is as close. RVO2-3D
        # divides by zero here; take the generator on the agent's right.
        d = math.sqrt(dsq)
        hx = px / d
        hy = py / d
        hz = pz / d
        ex, ey, ez = _right3(px, py, pz)
        st = R / d
        ct = math.sqrt(max(1.0 - st * st, 0.0))
        gx = ct * hx + st * ex
        gy = ct * hy + st * ey
        gz = ct * hz + st * ez
        dp = xx * gx + xy * gy + xz * gz
        return (dp * gx - xx, dp * gy - xy, dp * gz - xz,
                -st * hx + ct * ex, -st * hy + ct * ey, -st * hz + ct * ez)  # fmt: skip
    wx = xx - inv_dt * px
    wy = xy - inv_dt * py
    wz = xz - inv_dt * pz
    wl = math.sqrt(wx * wx + wy * wy + wz * wz)
    if wl > _TINY:
        nx = wx / wl
        ny = wy / wl
        nz = wz / wl
    elif dsq > _TINY:
        d = math.sqrt(dsq)
        nx = -px / d
        ny = -py / d
        nz = -pz / d
    else:
        nx = tbx
        ny = tby
        nz = tbz
    s = R * inv_dt - wl
    return s * nx, s * ny, s * nz, nx, ny, nz


@njit
def closest_boundary_flat(P, X, R, INV_TAU, INV_DT, TB, U, NRM):
    """Loop of _cb2/_cb3 over m pairs: P, X, TB (m, d); R, INV_* (m,); writes U, NRM."""
    m, d = P.shape
    for i in range(m):
        if d == 2:
            ux, uy, nx, ny = _cb2(P[i, 0], P[i, 1], X[i, 0], X[i, 1], R[i], INV_TAU[i],
                                  INV_DT[i], TB[i, 0], TB[i, 1])  # fmt: skip
            U[i, 0] = ux
            U[i, 1] = uy
            NRM[i, 0] = nx
            NRM[i, 1] = ny
        else:
            ux, uy, uz, nx, ny, nz = _cb3(P[i, 0], P[i, 1], P[i, 2], X[i, 0], X[i, 1], X[i, 2],
                                          R[i], INV_TAU[i], INV_DT[i], TB[i, 0], TB[i, 1],
                                          TB[i, 2])  # fmt: skip
            U[i, 0] = ux
            U[i, 1] = uy
            U[i, 2] = uz
            NRM[i, 0] = nx
            NRM[i, 1] = ny
            NRM[i, 2] = nz


@njit
def vec(a, i, d):
    """Row i of an (m, d) array as a 3-tuple (z = 0 in 2D): the kernels' small vectors are
    tuples, passed by value, so the per-pair helpers take no array views."""
    return (a[i, 0], a[i, 1], a[i, 2] if d == 3 else 0.0)


@njit
def vec1(a, d):
    """A length-d array as a 3-tuple (z = 0 in 2D)."""
    return (a[0], a[1], a[2] if d == 3 else 0.0)


@njit
def _pair_row(method, d, p, va, vp, vb, R, al, inv_tau, inv_dt, tb):
    """One pair's half-space: (offset, unit normal), vectors as 3-tuples (z = 0 in 2D).

    p: the other's position relative to the agent; va, vp: the agent's current and
    preferred velocities; vb: the other's velocity; tb: the tie-break direction. ORCA
    linearises at the current velocity and moves by al * u; VO at the preferred velocity
    by u; RVO at the preferred velocity by al * u, in the space where
    (v - vA) / al + vA - vB is the relative velocity.
    """
    if method == METHOD_VO:
        al = 1.0
    if method == METHOD_ORCA:
        x = (va[0] - vb[0], va[1] - vb[1], va[2] - vb[2])
        r = va
    elif method == METHOD_VO:
        x = (vp[0] - vb[0], vp[1] - vb[1], vp[2] - vb[2])
        r = vp
    else:
        x = ((vp[0] - va[0]) / al + va[0] - vb[0], (vp[1] - va[1]) / al + va[1] - vb[1],
             ((vp[2] - va[2]) / al + va[2] - vb[2]) if d == 3 else 0.0)  # fmt: skip
        r = vp
    if d == 2:
        ux, uy, nx, ny = _cb2(p[0], p[1], x[0], x[1], R, inv_tau, inv_dt, tb[0], tb[1])
        return nx * (r[0] + al * ux) + ny * (r[1] + al * uy), (nx, ny, 0.0)
    ux, uy, uz, nx, ny, nz = _cb3(p[0], p[1], p[2], x[0], x[1], x[2], R, inv_tau, inv_dt,
                                  tb[0], tb[1], tb[2])  # fmt: skip
    return nx * (r[0] + al * ux) + ny * (r[1] + al * uy) + nz * (r[2] + al * uz), (nx, ny, nz)


@njit
def tiebreak(pref, d):
    """Direction a pair separates along when nothing else defines one (coincident centres,
    equal velocities): the agent's own preferred direction, else +x. It depends only on
    the agent's own data, so a request and the swarm path give the same row; two agents
    that differ in nothing cannot be told apart and move together."""
    s = 0.0
    for a in range(d):
        s += pref[a] * pref[a]
    if s > _TINY * _TINY:
        s = math.sqrt(s)
        return pref[0] / s, pref[1] / s, (pref[2] / s) if d == 3 else 0.0
    return 1.0, 0.0, 0.0


@njit
def share(prio_i, prio_k, coop_k, explicit):
    """Agent i's share of the avoiding for the pair (i, k): the explicit one when given
    (finite), else k's priority over the pair's sum for a cooperative k (ORCA's 1/2 for
    equals), else all of it. The two shares of a cooperative pair add up to 1."""
    if math.isfinite(explicit):
        return explicit
    if coop_k:
        return prio_k / (prio_i + prio_k)
    return 1.0


@njit
def neighbor_rows(method, pos, vel, pref, radius, speed, margin, prio, coop, resp, idx, tau, dt,
                  out_N, out_b, row0, vo_pos, vo_vel, vo_radius, vo_tau, vo_alpha, vo_margin,
                  vo0, first):  # fmt: skip
    """:func:`_neighbor_rows` compiled once per dimension (the dimension a constant)."""
    if pos.shape[1] == 2:
        _neighbor_rows(method, pos, vel, pref, radius, speed, margin, prio, coop, resp, idx, tau,
                       dt, out_N, out_b, row0, vo_pos, vo_vel, vo_radius, vo_tau, vo_alpha,
                       vo_margin, vo0, first, 2)  # fmt: skip
    else:
        _neighbor_rows(method, pos, vel, pref, radius, speed, margin, prio, coop, resp, idx, tau,
                       dt, out_N, out_b, row0, vo_pos, vo_vel, vo_radius, vo_tau, vo_alpha,
                       vo_margin, vo0, first, 3)  # fmt: skip


@njit(inline="always")
def _neighbor_rows(method, pos, vel, pref, radius, speed, margin, prio, coop, resp, idx, tau, dt,
                   out_N, out_b, row0, vo_pos, vo_vel, vo_radius, vo_tau, vo_alpha, vo_margin,
                   vo0, first, d):  # fmt: skip
    """Neighbour rows of agents 0..n-1 from indices into the same arrays: the one rule for
    shares, margins and ties, used by a single request (a swarm of the agent and its
    neighbours, row 0 only) and by the whole-swarm path alike.

    pos, vel, pref (m, d); radius, speed (speed limits), prio (m,); coop (m,) bool;
    margin: options.safety_margin or NaN (see :func:`pair_margin`); resp (n, J) explicit
    shares (NaN: none); idx (n, J), -1 pads; agent i is body ``first + i``.
    Writes rows row0.. of out_N/out_b and the exact VO data of the grid search and the
    safe-horizon test (vo_* from column vo0; vo_alpha is the share the row assumes: 1
    for the plain VO, which assumes the neighbour keeps its velocity).
    """
    n, J = idx.shape
    inv_tau = 1.0 / tau
    inv_dt = 1.0 / dt
    for i in range(n):
        g = first + i
        tb = tiebreak(pref[g], d)
        pi = vec(pos, g, d)
        va = vec(vel, g, d)
        vp = vec(pref, g, d)
        for j in range(J):
            r = row0 + j
            c = vo0 + j
            k = idx[i, j]
            if k < 0:
                for a in range(d):
                    out_N[i, r, a] = 0.0
                    vo_pos[i, c, a] = 0.0
                    vo_vel[i, c, a] = 0.0
                out_b[i, r] = -1.0
                vo_radius[i, c] = 0.0
                vo_tau[i, c] = tau
                vo_alpha[i, c] = 1.0
                vo_margin[i, c] = 0.0
                continue
            m = pair_margin(margin, speed[g], speed[k], radius[g], radius[k], dt, d)
            R = radius[g] + radius[k] + m
            al = share(prio[g], prio[k], coop[k], resp[i, j])
            pk = vec(pos, k, d)
            p = (pk[0] - pi[0], pk[1] - pi[1], pk[2] - pi[2])
            vb = vec(vel, k, d)
            off, nrm = _pair_row(method, d, p, va, vp, vb, R, al, inv_tau, inv_dt, tb)
            out_b[i, r] = off
            for a in range(d):
                out_N[i, r, a] = nrm[a]
                vo_pos[i, c, a] = p[a]
                vo_vel[i, c, a] = vb[a]
            vo_radius[i, c] = R
            vo_tau[i, c] = tau
            vo_alpha[i, c] = 1.0 if method == METHOD_VO else al
            vo_margin[i, c] = m


@njit
def obstacle_rows(method, pos, vel, pref, radius, speed, margin, obs_pos, obs_radius, obs_valid,
                  tau, dt, out_N, out_b, row0, vo_pos, vo_radius, vo_tau, vo_margin,
                  first):  # fmt: skip
    """Rows of static circles/spheres (all of the avoiding is the agent's): obs_pos (n, O, d),
    obs_radius and obs_valid (n, O); the same tie-break as :func:`neighbor_rows` (agent i
    is body ``first + i``)."""
    n, O, d = obs_pos.shape
    inv_tau = 1.0 / tau
    inv_dt = 1.0 / dt
    rest = (0.0, 0.0, 0.0)
    for i in range(n):
        g = first + i
        tb = tiebreak(pref[g], d)
        va = vec(vel, g, d)
        vp = vec(pref, g, d)
        for j in range(O):
            r = row0 + j
            for a in range(d):
                vo_pos[i, j, a] = obs_pos[i, j, a] - pos[g, a]
            if not obs_valid[i, j]:
                for a in range(d):
                    out_N[i, r, a] = 0.0
                out_b[i, r] = -1.0
                vo_radius[i, j] = 0.0
                vo_tau[i, j] = tau
                vo_margin[i, j] = 0.0
                continue
            m = pair_margin(margin, speed[g], 0.0, radius[g], obs_radius[i, j], dt, d)
            vo_margin[i, j] = m
            R = radius[g] + obs_radius[i, j] + m
            p = (vo_pos[i, j, 0], vo_pos[i, j, 1], vo_pos[i, j, 2] if d == 3 else 0.0)
            off, nrm = _pair_row(method, d, p, va, vp, rest, R, 1.0, inv_tau, inv_dt, tb)
            out_b[i, r] = off
            for a in range(d):
                out_N[i, r, a] = nrm[a]
            vo_radius[i, j] = R
            vo_tau[i, j] = tau


@njit
def vo_hits_flat(P, X, R, TAU, OUT):
    """OUT[i] = relative velocity X[i] enters pair i's truncated VO (exact test)."""
    m, d = P.shape
    for i in range(m):
        pp = 0.0
        pw = 0.0
        ww = 0.0
        for a in range(d):
            pp += P[i, a] * P[i, a]
            pw += P[i, a] * X[i, a]
            ww += X[i, a] * X[i, a]
        OUT[i] = vo_hit(pp, pw, ww, R[i] * R[i], TAU[i])


@njit
def vo_hit(pp, pw, ww, r2, tau):
    """Whether relative velocity x enters a truncated VO, from pp = |p|^2, pw = p.x,
    ww = |x|^2, the squared combined radius r2 and the horizon tau (exact, not linearised).

    The gap over time is p - x t; the closest approach within [0, tau] decides. A pair
    that already overlaps must separate: only velocities that increase the distance are
    outside.
    """
    if pp < r2:
        return pw >= 0.0
    if pw <= 0.0 or ww <= 0.0:
        return False
    t = min(pw / ww, tau)
    return pp - 2.0 * t * pw + t * t * ww < r2


@njit
def contact_time(a, b, c):
    """Earliest t >= 0 with |p - x t| = r, from a = |x|^2, b = p.x, c = |p|^2 - r^2:
    0 if already overlapping, inf if never [s]."""
    if c <= 0.0:
        return 0.0
    disc = b * b - a * c
    if a > 0.0 and disc >= 0.0 and b > 0.0:
        t = (b - math.sqrt(disc)) / a
        if t >= 0.0:
            return t
    return math.inf


@njit
def contact_times_flat(P, X, R, OUT):
    """OUT[i] = contact_time of pair i (relative position P[i], velocity X[i], radius R[i])."""
    m, d = P.shape
    for i in range(m):
        a = 0.0
        b = 0.0
        c = -R[i] * R[i]
        for k in range(d):
            a += X[i, k] * X[i, k]
            b += P[i, k] * X[i, k]
            c += P[i, k] * P[i, k]
        OUT[i] = contact_time(a, b, c)


@njit
def min_time_to_contact(P, V, RR, MARGIN, v):
    """Earliest contact_time at velocity v over the pairs in use (RR > 0), radii less the
    margins MARGIN, neighbours keeping their velocities V [s]."""
    best = math.inf
    d = v.shape[0]
    for j in range(P.shape[0]):
        if RR[j] <= 0.0:
            continue
        r = RR[j] - MARGIN[j]
        a = 0.0
        b = 0.0
        c = -r * r
        for k in range(d):
            x = v[k] - V[j, k]
            a += x * x
            b += P[j, k] * x
            c += P[j, k] * P[j, k]
        best = min(best, contact_time(a, b, c))
    return best


@njit
def slot_contact(v, va, p, vb, r, alpha):
    """Earliest contact [s] of a VO slot at velocity v (3-tuples, z = 0 in 2D), at the
    physical radius r (the slot's radius less its margin), under the slot's assumption: a
    neighbour of share ``alpha`` < 1 mirrors the agent's change from va with its own share
    (the reciprocal relative velocity ``(v - va) / alpha + va - vb``); with alpha = 1 it
    keeps its velocity vb. p: the neighbour's relative position.

    A path that only grazes the radius (it gets no deeper than 1e-6 of it: an answer on a
    VO boundary, up to rounding) is not a contact: inf."""
    inv = 1.0 / alpha
    x0 = (v[0] - va[0]) * inv + va[0] - vb[0]
    x1 = (v[1] - va[1]) * inv + va[1] - vb[1]
    x2 = (v[2] - va[2]) * inv + va[2] - vb[2]
    a = x0 * x0 + x1 * x1 + x2 * x2
    b = p[0] * x0 + p[1] * x1 + p[2] * x2
    pp = p[0] * p[0] + p[1] * p[1] + p[2] * p[2]
    rs = r * (1.0 - 1e-6)
    if math.isinf(contact_time(a, b, pp - rs * rs)):
        return math.inf
    return contact_time(a, b, pp - r * r)


@njit
def safe_horizon(dim, v, va, P, V, RR, ALPHA, TAU, J, MARGIN, tau):
    """(h, full) of velocity v: h = min(tau, earliest slot_contact) [s]; full says every
    slot in use (RR > 0) is clear for its own horizon TAU[j]."""
    h = tau
    full = True
    vt = vec1(v, dim)
    vat = vec1(va, dim)
    for j in range(J):
        if RR[j] <= 0.0:
            continue
        t = slot_contact(vt, vat, vec(P, j, dim), vec(V, j, dim), RR[j] - MARGIN[j], ALPHA[j])
        if t < TAU[j]:
            full = False
        h = min(h, t)
    return h, full


@njit
def batch_buffers(n, d, O, J, X):
    """Uninitialised arrays of a batch of n agents (``d``-D, X rows of static shapes, O
    circles/spheres, J neighbour slots), in :func:`batch_arrays`'s order;
    :func:`fill_batch` fills them."""
    K = (4 if d == 3 else 0) + X + O + J
    i64 = np.int64
    return (np.empty((n, K, d)), np.empty((n, K)), np.empty(n, dtype=i64),
            np.empty(n, dtype=i64), np.empty(n, dtype=i64), np.empty((n, 2, d)),
            np.empty((n, 2)), np.empty(n, dtype=i64), np.empty((n, d)), np.empty((n, d)),
            np.empty((n, d)), np.empty((n, O + J, d)), np.empty((n, O + J, d)),
            np.empty((n, O + J)), np.empty((n, O + J)), np.empty((n, O + J)),
            np.empty(n, dtype=i64), np.empty((n, O + J)), np.empty(n, dtype=np.bool_))  # fmt: skip


@njit
def batch_arrays(method, pos, vel, pref, radius, speed, margin, prio, coop, resp, idx, obs_pos,
                 obs_radius, obs_valid, limits, tau, obstacle_tau, dt, accel, weights):  # fmt: skip
    """Every array of a constraint batch (see :class:`solver.constraints.ConstraintBatch`)
    of the agents 0..n-1 (``idx`` (n, J)) among the bodies ``pos`` ... ``coop`` (m, ...):
    the one builder, for a swarm and for one request (a swarm of the agent and its
    neighbours) alike. The rules are :func:`fill_batch`'s."""
    n, d = idx.shape[0], pos.shape[1]
    out = batch_buffers(n, d, obs_pos.shape[1], idx.shape[1], 0)
    fill_batch(out, method, pos, vel, pref, radius, speed, margin, prio, coop, resp, idx,
               obs_pos, obs_radius, obs_valid, limits, tau, obstacle_tau, dt, accel, weights,
               np.zeros(n + 1, dtype=np.int64), np.empty((0, d + 1)), 0)  # fmt: skip
    return out


@njit
def fill_batch(out, method, pos, vel, pref, radius, speed, margin, prio, coop, resp, idx,
               obs_pos, obs_radius, obs_valid, limits, tau, obstacle_tau, dt, accel, weights,
               x_start, x_rows, first):  # fmt: skip
    """:func:`_fill_batch` compiled once per dimension (the dimension a constant)."""
    if pos.shape[1] == 2:
        _fill_batch(out, method, pos, vel, pref, radius, speed, margin, prio, coop, resp, idx,
                    obs_pos, obs_radius, obs_valid, limits, tau, obstacle_tau, dt, accel,
                    weights, x_start, x_rows, first, 2)  # fmt: skip
    else:
        _fill_batch(out, method, pos, vel, pref, radius, speed, margin, prio, coop, resp, idx,
                    obs_pos, obs_radius, obs_valid, limits, tau, obstacle_tau, dt, accel,
                    weights, x_start, x_rows, first, 3)  # fmt: skip


@njit(inline="always")
def _fill_batch(out, method, pos, vel, pref, radius, speed, margin, prio, coop, resp, idx,
                obs_pos, obs_radius, obs_valid, limits, tau, obstacle_tau, dt, accel, weights,
                x_start, x_rows, first, d):  # fmt: skip
    """Write the first n = ``idx.shape[0]`` agents of :func:`batch_buffers` arrays ``out``
    (every entry they use: buffers are reused).

    Rows ``[limits | shapes | obstacles | neighbours]``: the 3D limits (``limits`` =
    (vertical speed, altitude floor, altitude ceiling), NaN for none; floor and ceiling
    reached over ``tau``); the static shapes' rows of body g, ``x_rows[x_start[g]:
    x_start[g + 1]]`` ((normal, offset) each, :meth:`solver.obstacles.Scene.row_lists`), in
    the X columns the buffers have (hard, counted with the limits, padding after an
    agent's own); the static circles/spheres (:func:`obstacle_rows`, horizon
    ``obstacle_tau``); the neighbours (:func:`neighbor_rows`, horizon ``tau``). Balls: the
    speed ball and,
    with ``accel`` [m/s^2] (NaN for none), the velocities reachable within ``dt``; a
    vehicle too fast to get under its speed limit this step gets a speed ball that just
    touches the reachable one (``speed_raised``). ``weights`` (d,) per axis. Agent i is
    body ``first + i`` (a slice of a swarm: ``idx``, ``resp`` and ``obs_*`` are its rows).

    An agent's row and slot counts stop after its last neighbour: the padding that
    follows (fewer neighbours than J) holds nothing, and no solve reads it."""
    (N, b, count, n_limits, n_hard, centers, radii, n_balls, W, P0, V0, vo_pos, vo_vel,
     vo_radius, vo_tau, vo_alpha, vo_count, vo_margin, raised) = out  # fmt: skip
    n, J = idx.shape
    O = obs_pos.shape[1]
    X = N.shape[1] - O - J - (4 if d == 3 else 0)
    L = (4 if d == 3 else 0) + X  # the shapes' rows count with the limits (hard, first)
    vz, alt_min, alt_max = limits
    for i in range(n):
        # Limit rows not in use are padding (N = 0, b = -1).
        for r in range(L):
            for a in range(d):
                N[i, r, a] = 0.0
            b[i, r] = -1.0
        g = first + i
        for r in range(x_start[g + 1] - x_start[g]):
            k = x_start[g] + r
            for a in range(d):
                N[i, L - X + r, a] = x_rows[k, a]
            b[i, L - X + r] = x_rows[k, d]
        if d == 3:
            if not math.isnan(vz):
                N[i, 0, 2] = -1.0
                b[i, 0] = -vz
                N[i, 1, 2] = 1.0
                b[i, 1] = -vz
            if not math.isnan(alt_min):
                N[i, 2, 2] = 1.0
                b[i, 2] = (alt_min - pos[first + i, 2]) / tau
            if not math.isnan(alt_max):
                N[i, 3, 2] = -1.0
                b[i, 3] = -(alt_max - pos[first + i, 2]) / tau
        for j in range(O):
            for a in range(d):
                vo_vel[i, j, a] = 0.0
            vo_alpha[i, j] = 1.0
    if O:
        obstacle_rows(method, pos, vel, pref, radius, speed, margin, obs_pos, obs_radius,
                      obs_valid, obstacle_tau, dt, N, b, L, vo_pos, vo_radius, vo_tau,
                      vo_margin, first)  # fmt: skip
    if J:
        neighbor_rows(method, pos, vel, pref, radius, speed, margin, prio, coop, resp, idx, tau,
                      dt, N, b, L + O, vo_pos, vo_vel, vo_radius, vo_tau, vo_alpha, vo_margin,
                      O, first)  # fmt: skip
    for i in range(n):
        g = first + i
        for a in range(d):
            W[i, a] = weights[a]
            P0[i, a] = pref[g, a]
            V0[i, a] = vel[g, a]
            centers[i, 0, a] = 0.0
            centers[i, 1, a] = 0.0
        radii[i, 0] = speed[g]
        radii[i, 1] = speed[g]
        n_balls[i] = 1
        raised[i] = False
        n_limits[i] = L
        n_hard[i] = L + O
        if not math.isnan(accel):
            dv = accel * dt
            s2 = 0.0
            for a in range(d):
                centers[i, 1, a] = vel[g, a]
                s2 += vel[g, a] * vel[g, a]
            radii[i, 1] = dv
            n_balls[i] = 2
            reach = math.sqrt(s2) - dv
            if reach > speed[g]:
                raised[i] = True
                radii[i, 0] = reach * (1.0 + 1e-12) + 1e-12
        used = J
        while used > 0 and idx[i, used - 1] < 0:
            used -= 1
        count[i] = L + O + used
        vo_count[i] = O + used
