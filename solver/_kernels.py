"""Compiled kernels: the exact tiny-QP solver, the least-violation relaxation and the grid search.

Everything here is written for numba's nopython mode (scalars and tuples, arrays passed
in, no Python objects) and works unchanged as plain Python when numba is missing. The
helpers of the per-agent hot path that take array views (the 2D solve, its line step,
the horizon check) are inlined by numba (``inline="always"``): a call with views costs
reference counting per call, and the whole-swarm solve was a third slower without it.
The 3D solver is not: inlining it buys 10 % of the 3D solve for 25 s more compiling.

Problem solved for one agent (dimension d = 2 or 3)::

    minimise   sum_i w_i (v_i - c_i)^2                       (c: preferred velocity)
    subject to N[j] . v >= b[j]          j < k               (unit normals N[j])
               |v - C[s]| <= R[s]        s < m, m in {1, 2}  (speed ball, acceleration ball)

It is solved exactly by the incremental method of RVO2 / RVO2-3D (Seidel-style: when the
running optimum violates constraint j the new optimum lies on j's boundary, so the
problem drops one dimension), generalised to per-axis weights (a trust-region step
instead of a radial projection) and to the intersection of two balls.

Row layout of one agent's constraints: ``[limits | obstacles | agents]``. Rows below
``nhard`` (limits and static obstacles) are hard; the rest (agents) are soft. A padding
row is ``N = 0, b = -1``: always satisfied and skipped everywhere.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from ._geom_kernels import (
    _pair_row,
    batch_arrays,
    batch_buffers,
    fill_batch,
    min_time_to_contact,
    safe_horizon,
    tiebreak,
    vec,
    vec1,
    vo_hit,
)
from ._jit import njit, prange
from ._obstacle_kernels import polygon_horizons_inline, polygon_lines_inline

EPS = 1e-10  # feasibility tolerance of a half-space [m/s]
EPS_PAR = 1e-12  # squared sine under which two directions count as parallel
STATUS_OPTIMAL = 0
STATUS_GRID = 1
STATUS_RELAXED = 2
STATUS_STOP = 3
FAIL_REGION = -1  # the speed/acceleration balls do not intersect


# --------------------------------------------------------------------------- arguments

# Grouped arguments. A ball set is ``BallArrays(C, R, m)``: centres (2, d), radii (2,) and
# how many are in use (the speed ball, then the acceleration ball). An objective is
# ``Objective2(Q, t, mode, d)`` in 2D -- Q = (q00, q01, q11) the symmetric weights, as the
# 3D solve's plane problems need -- or ``Objective3(w, t, mode, d)`` in 3D with diagonal
# weights w: mode 0 minimises the weighted distance to the target t, mode 1 goes as far
# as possible along d (RVO2's ``directionOpt``). Small vectors are tuples, passed by value.
BallArrays = namedtuple("BallArrays", ["C", "R", "m"])
Objective2 = namedtuple("Objective2", ["Q", "t", "mode", "d"])
Objective3 = namedtuple("Objective3", ["w", "t", "mode", "d"])
#: Scratch buffers of one agent's solve: the 3D solve's plane problem (rows Nt, bt and
#: discs Ct, Rt), and the relaxation's rows (PN, Pb), unit weights, a direction.
Scratch = namedtuple("Scratch", ["Nt", "bt", "Ct", "Rt"])
RelaxScratch = namedtuple("RelaxScratch", ["PN", "Pb", "ones", "dvec"])


@njit
def scratch(K, dim):
    """Scratch buffers for problems of up to K rows: (Scratch, RelaxScratch)."""
    return (Scratch(np.empty((K, 2)), np.empty(K), np.empty((2, 2)), np.empty(2)),
            RelaxScratch(np.empty((K, dim)), np.empty(K), np.ones(dim), np.empty(dim)))  # fmt: skip


@njit
def _objective2(W, T, mode, D):
    """The 2D objective of weights W, target T and direction D (arrays)."""
    return Objective2((W[0], 0.0, W[1]), (T[0], T[1]), mode, (D[0], D[1]))


@njit
def _objective3(W, T, mode, D):
    """The 3D objective of weights W, target T and direction D (arrays)."""
    return Objective3((W[0], W[1], W[2]), (T[0], T[1], T[2]), mode, (D[0], D[1], D[2]))


# --------------------------------------------------------------------------- helpers


@njit
def _secular(l, g, r):
    """lambda >= 0 with sum_i (l_i g_i / (l_i + lambda))^2 = r^2, given |g| > r (3-tuples).

    Newton on 1/|x(lambda)| - 1/r, which is concave and increasing, so the iterates
    climb monotonically to the root (More and Sorensen's trust-region step).
    """
    lam = 0.0
    for _ in range(100):
        a0 = l[0] * g[0] / (l[0] + lam)
        a1 = l[1] * g[1] / (l[1] + lam)
        a2 = l[2] * g[2] / (l[2] + lam)
        s2 = a0 * a0 + a1 * a1 + a2 * a2
        s = math.sqrt(s2)
        if abs(s - r) <= 1e-14 * r:
            break
        dphi = (a0 * a0 / (l[0] + lam) + a1 * a1 / (l[1] + lam) + a2 * a2 / (l[2] + lam)) / (s2 * s)
        step = (1.0 / r - 1.0 / s) / dphi
        if not step > 0.0:
            break
        lam += step
    return lam


@njit
def _eig2(a, b, d):
    """Eigen-pairs of the symmetric [[a, b], [b, d]]: (l1 >= l2, e1); e2 = perp(e1)."""
    half_tr = 0.5 * (a + d)
    half_df = 0.5 * (a - d)
    disc = math.sqrt(half_df * half_df + b * b)
    if disc <= 1e-300:
        return half_tr, half_tr, 1.0, 0.0
    if half_df >= 0.0:
        ex = half_df + disc
        ey = b
    else:
        ex = b
        ey = disc - half_df
    nrm = math.hypot(ex, ey)
    return half_tr + disc, half_tr - disc, ex / nrm, ey / nrm


@njit
def _is_iso2(Q):
    s = Q[0] + Q[2]
    return abs(Q[1]) <= 1e-12 * s and abs(Q[0] - Q[2]) <= 1e-12 * s


@njit
def _proj_disc(Q, t, c, r):
    """argmin (x - t)^T Q (x - t) over the disc |x - c| <= r (2D, Q SPD)."""
    gx = t[0] - c[0]
    gy = t[1] - c[1]
    g2 = gx * gx + gy * gy
    if g2 <= r * r:
        return t[0], t[1]
    if _is_iso2(Q):
        s = r / math.sqrt(g2)
        return c[0] + s * gx, c[1] + s * gy
    l1, l2, ex, ey = _eig2(Q[0], Q[1], Q[2])
    h1 = ex * gx + ey * gy
    h2 = -ey * gx + ex * gy
    lam = _secular((l1, l2, 1.0), (h1, h2, 0.0), r)
    a1 = l1 * h1 / (l1 + lam)
    a2 = l2 * h2 / (l2 + lam)
    return c[0] + a1 * ex - a2 * ey, c[1] + a1 * ey + a2 * ex


@njit
def _f2(Q, t, x, y):
    dx = x - t[0]
    dy = y - t[1]
    return Q[0] * dx * dx + 2.0 * Q[1] * dx * dy + Q[2] * dy * dy


@njit
def _in_disc(x, y, c, r):
    dx = x - c[0]
    dy = y - c[1]
    return dx * dx + dy * dy <= r * r * (1.0 + 1e-12) + 1e-18


@njit
def _circle_points(c0, r0, c1, r1):
    """Intersection points of two circles; n = 0 when they do not cross."""
    dx = c1[0] - c0[0]
    dy = c1[1] - c0[1]
    d = math.hypot(dx, dy)
    if d <= 0.0 or d > r0 + r1 or d < abs(r0 - r1):
        return 0, 0.0, 0.0, 0.0, 0.0
    a = (r0 * r0 - r1 * r1 + d * d) / (2.0 * d)
    h = math.sqrt(max(r0 * r0 - a * a, 0.0))
    mx = c0[0] + a * dx / d
    my = c0[1] + a * dy / d
    return 2, mx - h * dy / d, my + h * dx / d, mx + h * dy / d, my - h * dx / d


@njit(inline="always")
def _region2(balls, obj):
    """Optimum over the disc(s) alone (2D): (ok, x, y); not ok when they do not meet."""
    C = balls.C
    R = balls.R
    c0 = (C[0, 0], C[0, 1])
    r0 = R[0]
    if obj.mode == 0:
        px, py = _proj_disc(obj.Q, obj.t, c0, r0)
        if balls.m == 1:
            return True, px, py
        c1 = (C[1, 0], C[1, 1])
        r1 = R[1]
        if _in_disc(px, py, c1, r1):
            return True, px, py
        px, py = _proj_disc(obj.Q, obj.t, c1, r1)
        if _in_disc(px, py, c0, r0):
            return True, px, py
        n, ax, ay, bx, by = _circle_points(c0, r0, c1, r1)
        if n == 0:
            return False, c0[0], c0[1]
        if _f2(obj.Q, obj.t, ax, ay) <= _f2(obj.Q, obj.t, bx, by):
            return True, ax, ay
        return True, bx, by
    nd = math.hypot(obj.d[0], obj.d[1])
    ux = obj.d[0] / nd if nd > 0.0 else 0.0
    uy = obj.d[1] / nd if nd > 0.0 else 0.0
    px = c0[0] + r0 * ux
    py = c0[1] + r0 * uy
    if balls.m == 1:
        return True, px, py
    c1 = (C[1, 0], C[1, 1])
    r1 = R[1]
    if _in_disc(px, py, c1, r1):
        return True, px, py
    px = c1[0] + r1 * ux
    py = c1[1] + r1 * uy
    if _in_disc(px, py, c0, r0):
        return True, px, py
    n, ax, ay, bx, by = _circle_points(c0, r0, c1, r1)
    if n == 0:
        return False, c0[0], c0[1]
    if ax * ux + ay * uy >= bx * ux + by * uy:
        return True, ax, ay
    return True, bx, by


@njit(inline="always")
def _lp1(N, b, k, balls, obj, p, u):
    """Optimum on the line p + s u (u unit) under rows j < k and the disc(s): RVO2's
    ``linearProgram1``, with the weighted objective and two discs."""
    px, py = p
    ux, uy = u
    s_lo = -np.inf
    s_hi = np.inf
    for j in range(balls.m):
        ox = px - balls.C[j, 0]
        oy = py - balls.C[j, 1]
        dot = ux * ox + uy * oy
        disc = dot * dot + balls.R[j] * balls.R[j] - (ox * ox + oy * oy)
        if disc < 0.0:
            # The disc misses the line entirely.
            return False, px, py
        sq = math.sqrt(disc)
        s_lo = max(s_lo, -dot - sq)
        s_hi = min(s_hi, -dot + sq)
    if s_lo > s_hi:
        return False, px, py
    for j in range(k):
        den = N[j, 0] * ux + N[j, 1] * uy
        num = b[j] - (N[j, 0] * px + N[j, 1] * py)
        if abs(den) <= 1e-12:
            # Row j is (almost) parallel to the line: it keeps all of it or none.
            if num > EPS:
                return False, px, py
            continue
        s = num / den
        if den > 0.0:
            s_lo = max(s_lo, s)
        else:
            s_hi = min(s_hi, s)
        if s_lo > s_hi + EPS:
            return False, px, py
    if s_lo > s_hi:
        s_lo = s_hi = 0.5 * (s_lo + s_hi)
    if obj.mode == 1:
        s = s_hi if obj.d[0] * ux + obj.d[1] * uy > 0.0 else s_lo
    else:
        # Minimum of the quadratic along the line, clipped to the interval.
        Q = obj.Q
        qux = Q[0] * ux + Q[1] * uy
        quy = Q[1] * ux + Q[2] * uy
        s = (qux * (obj.t[0] - px) + quy * (obj.t[1] - py)) / (qux * ux + quy * uy)
        s = min(max(s, s_lo), s_hi)
    return True, px + s * ux, py + s * uy


@njit(inline="always")
def _solve2(N, b, k, balls, obj):
    """2D incremental solve (RVO2's ``linearProgram2``). Returns (fail, x, y): fail == k
    when all k rows hold, the first row that cannot be met otherwise (x, y then optimal
    for rows < fail), FAIL_REGION when the discs do not intersect."""
    ok, x, y = _region2(balls, obj)
    if not ok:
        return FAIL_REGION, x, y
    for i in range(k):
        nx = N[i, 0]
        ny = N[i, 1]
        if nx * x + ny * y < b[i] - EPS:
            # Optimum violates row i: the new optimum lies on its boundary line.
            ok, x2, y2 = _lp1(N, b, i, balls, obj, (b[i] * nx, b[i] * ny), (-ny, nx))
            if not ok:
                return i, x, y
            x = x2
            y = y2
    return k, x, y


@njit
def _perp_basis(nx, ny, nz):
    """Two unit vectors completing the unit n to an orthonormal basis."""
    if abs(nx) <= abs(ny) and abs(nx) <= abs(nz):
        ax, ay, az = 0.0, -nz, ny
    elif abs(ny) <= abs(nz):
        ax, ay, az = -nz, 0.0, nx
    else:
        ax, ay, az = -ny, nx, 0.0
    na = math.sqrt(ax * ax + ay * ay + az * az)
    ax /= na
    ay /= na
    az /= na
    return ax, ay, az, ny * az - nz * ay, nz * ax - nx * az, nx * ay - ny * ax


@njit
def _proj_ball(w, t, c, r):
    """argmin sum w_i (x_i - t_i)^2 over the ball |x - c| <= r (3D, diagonal weights)."""
    g0 = t[0] - c[0]
    g1 = t[1] - c[1]
    g2 = t[2] - c[2]
    gg = g0 * g0 + g1 * g1 + g2 * g2
    if gg <= r * r:
        return t[0], t[1], t[2]
    if w[0] == w[1] and w[1] == w[2]:
        s = r / math.sqrt(gg)
        return c[0] + s * g0, c[1] + s * g1, c[2] + s * g2
    lam = _secular(w, (g0, g1, g2), r)
    return (c[0] + w[0] * g0 / (w[0] + lam), c[1] + w[1] * g1 / (w[1] + lam),
            c[2] + w[2] * g2 / (w[2] + lam))  # fmt: skip


@njit
def _in_ball(x, y, z, c, r):
    dx = x - c[0]
    dy = y - c[1]
    dz = z - c[2]
    return dx * dx + dy * dy + dz * dz <= r * r * (1.0 + 1e-12) + 1e-18


@njit
def _f3(w, t, x, y, z):
    return w[0] * (x - t[0]) ** 2 + w[1] * (y - t[1]) ** 2 + w[2] * (z - t[2]) ** 2


@njit
def _region3(balls, obj):
    """Optimum over the ball(s) alone, in 3D: (ok, x, y, z)."""
    C = balls.C
    R = balls.R
    w = obj.w
    t = obj.t
    c0 = (C[0, 0], C[0, 1], C[0, 2])
    dx, dy, dz = obj.d
    if obj.mode == 0:
        x, y, z = _proj_ball(w, t, c0, R[0])
        if balls.m == 1 or _in_ball(x, y, z, (C[1, 0], C[1, 1], C[1, 2]), R[1]):
            return True, x, y, z
        x, y, z = _proj_ball(w, t, (C[1, 0], C[1, 1], C[1, 2]), R[1])
        if _in_ball(x, y, z, c0, R[0]):
            return True, x, y, z
    else:
        nd = math.sqrt(dx * dx + dy * dy + dz * dz)
        if nd > 0.0:
            dx /= nd
            dy /= nd
            dz /= nd
        x = C[0, 0] + R[0] * dx
        y = C[0, 1] + R[0] * dy
        z = C[0, 2] + R[0] * dz
        if balls.m == 1 or _in_ball(x, y, z, (C[1, 0], C[1, 1], C[1, 2]), R[1]):
            return True, x, y, z
        x = C[1, 0] + R[1] * dx
        y = C[1, 1] + R[1] * dy
        z = C[1, 2] + R[1] * dz
        if _in_ball(x, y, z, c0, R[0]):
            return True, x, y, z
    # Both spheres are active: the optimum lies on their circle of intersection.
    ax = C[1, 0] - C[0, 0]
    ay = C[1, 1] - C[0, 1]
    az = C[1, 2] - C[0, 2]
    d = math.sqrt(ax * ax + ay * ay + az * az)
    r0 = R[0]
    r1 = R[1]
    if d <= 0.0 or d > r0 + r1 or d < abs(r0 - r1):
        return False, C[0, 0], C[0, 1], C[0, 2]
    ax /= d
    ay /= d
    az /= d
    a = (r0 * r0 - r1 * r1 + d * d) / (2.0 * d)
    rho = math.sqrt(max(r0 * r0 - a * a, 0.0))
    ccx = C[0, 0] + a * ax
    ccy = C[0, 1] + a * ay
    ccz = C[0, 2] + a * az
    e1x, e1y, e1z, e2x, e2y, e2z = _perp_basis(ax, ay, az)
    if obj.mode == 1:
        qx, qy, qz = dx, dy, dz
    elif w[0] == w[1] and w[1] == w[2]:
        qx, qy, qz = t[0] - ccx, t[1] - ccy, t[2] - ccz
    else:
        # Weighted distance on a circle: sample, then golden-section refine.
        best_t = 0.0
        best_f = np.inf
        n_samp = 64
        for i in range(n_samp):
            th = 2.0 * math.pi * i / n_samp
            ct = math.cos(th)
            st = math.sin(th)
            f = _f3(w, t, ccx + rho * (ct * e1x + st * e2x), ccy + rho * (ct * e1y + st * e2y),
                    ccz + rho * (ct * e1z + st * e2z))  # fmt: skip
            if f < best_f:
                best_f = f
                best_t = th
        lo = best_t - 2.0 * math.pi / n_samp
        hi = best_t + 2.0 * math.pi / n_samp
        gr = 0.5 * (math.sqrt(5.0) - 1.0)
        for _ in range(60):
            t1 = hi - gr * (hi - lo)
            t2 = lo + gr * (hi - lo)
            f1 = _f3(w, t, ccx + rho * (math.cos(t1) * e1x + math.sin(t1) * e2x),
                     ccy + rho * (math.cos(t1) * e1y + math.sin(t1) * e2y),
                     ccz + rho * (math.cos(t1) * e1z + math.sin(t1) * e2z))  # fmt: skip
            f2 = _f3(w, t, ccx + rho * (math.cos(t2) * e1x + math.sin(t2) * e2x),
                     ccy + rho * (math.cos(t2) * e1y + math.sin(t2) * e2y),
                     ccz + rho * (math.cos(t2) * e1z + math.sin(t2) * e2z))  # fmt: skip
            if f1 < f2:
                hi = t2
            else:
                lo = t1
        th = 0.5 * (lo + hi)
        qx = math.cos(th) * e1x + math.sin(th) * e2x
        qy = math.cos(th) * e1y + math.sin(th) * e2y
        qz = math.cos(th) * e1z + math.sin(th) * e2z
    # Closest (or furthest-along) point of the circle: project q onto its plane.
    dq = qx * ax + qy * ay + qz * az
    qx -= dq * ax
    qy -= dq * ay
    qz -= dq * az
    nq = math.sqrt(qx * qx + qy * qy + qz * qz)
    if nq <= 1e-15:
        qx, qy, qz, nq = e1x, e1y, e1z, 1.0
    return True, ccx + rho * qx / nq, ccy + rho * qy / nq, ccz + rho * qz / nq


@njit
def _solve3(N, b, k, balls, obj, ws):
    """3D incremental solve (RVO2-3D's ``linearProgram3``, each plane problem a 2D solve
    in the plane's basis); same return convention as :func:`_solve2`."""
    ok, x, y, z = _region3(balls, obj)
    if not ok:
        return FAIL_REGION, x, y, z
    C = balls.C
    R = balls.R
    m = balls.m
    Nt = ws.Nt
    bt = ws.bt
    w0, w1, w2 = obj.w
    tx, ty, tz = obj.t
    dx, dy, dz = obj.d
    iso = w0 == w1 and w1 == w2
    plane = BallArrays(ws.Ct, ws.Rt, m)
    for i in range(k):
        nx = N[i, 0]
        ny = N[i, 1]
        nz = N[i, 2]
        if nx * x + ny * y + nz * z >= b[i] - EPS:
            continue
        # Optimum violates plane i: solve the 2D problem on it, in a basis (e1, e2).
        p0x = b[i] * nx
        p0y = b[i] * ny
        p0z = b[i] * nz
        e1x, e1y, e1z, e2x, e2y, e2z = _perp_basis(nx, ny, nz)
        for j in range(i):
            a1 = N[j, 0] * e1x + N[j, 1] * e1y + N[j, 2] * e1z
            a2 = N[j, 0] * e2x + N[j, 1] * e2y + N[j, 2] * e2z
            rhs = b[j] - (N[j, 0] * p0x + N[j, 1] * p0y + N[j, 2] * p0z)
            nn2 = a1 * a1 + a2 * a2
            if nn2 <= EPS_PAR:
                # Plane j is parallel to plane i: it keeps all of plane i or none.
                if rhs > EPS:
                    return i, x, y, z
                Nt[j, 0] = 0.0
                Nt[j, 1] = 0.0
                bt[j] = -1.0
            else:
                nn = math.sqrt(nn2)
                Nt[j, 0] = a1 / nn
                Nt[j, 1] = a2 / nn
                bt[j] = rhs / nn
        for s in range(m):
            h = nx * C[s, 0] + ny * C[s, 1] + nz * C[s, 2] - b[i]
            rho2 = R[s] * R[s] - h * h
            if rho2 < 0.0:
                # A ball misses plane i.
                return i, x, y, z
            ox = C[s, 0] - p0x
            oy = C[s, 1] - p0y
            oz = C[s, 2] - p0z
            plane.C[s, 0] = ox * e1x + oy * e1y + oz * e1z
            plane.C[s, 1] = ox * e2x + oy * e2y + oz * e2z
            plane.R[s] = math.sqrt(rho2)
        ox = tx - p0x
        oy = ty - p0y
        oz = tz - p0z
        if iso:
            q00 = w0
            q01 = 0.0
            q11 = w0
            ttx = ox * e1x + oy * e1y + oz * e1z
            tty = ox * e2x + oy * e2y + oz * e2z
        else:
            # Restrict the weighted objective to the plane: Q = B^T W B, t = Q^-1 B^T W o.
            q00 = w0 * e1x * e1x + w1 * e1y * e1y + w2 * e1z * e1z
            q01 = w0 * e1x * e2x + w1 * e1y * e2y + w2 * e1z * e2z
            q11 = w0 * e2x * e2x + w1 * e2y * e2y + w2 * e2z * e2z
            g1 = w0 * e1x * ox + w1 * e1y * oy + w2 * e1z * oz
            g2 = w0 * e2x * ox + w1 * e2y * oy + w2 * e2z * oz
            det = q00 * q11 - q01 * q01
            ttx = (q11 * g1 - q01 * g2) / det
            tty = (q00 * g2 - q01 * g1) / det
        ddx = dx * e1x + dy * e1y + dz * e1z
        ddy = dx * e2x + dy * e2y + dz * e2z
        f2, sx, sy = _solve2(Nt, bt, i, plane,
                             Objective2((q00, q01, q11), (ttx, tty), obj.mode, (ddx, ddy)))  # fmt: skip
        if f2 != i:
            return i, x, y, z
        x = p0x + sx * e1x + sy * e2x
        y = p0y + sx * e1y + sy * e2y
        z = p0z + sx * e1z + sy * e2z
    return k, x, y, z


@njit(inline="always")
def _solve(dim, N, b, k, balls, W, T, mode, D, ws):
    """Rows j < k and the balls, objective from the arrays W, T, D (length dim): the
    dimension dispatch; returns (fail, x, y, z) with z = 0 in 2D."""
    if dim == 2:
        f, x, y = _solve2(N, b, k, balls, _objective2(W, T, mode, D))
        return f, x, y, 0.0
    return _solve3(N, b, k, balls, _objective3(W, T, mode, D), ws)


@njit
def _is_null(N, j, dim):
    for a in range(dim):
        if N[j, a] != 0.0:
            return False
    return True


@njit
def _relax(dim, N, b, k, nhard, begin, balls, v, ws, rs):
    """Least-violation answer (RVO2's linearProgram3 / RVO2-3D's linearProgram4).

    Minimises the largest violation of the soft rows while keeping rows < nhard; v holds
    the partial optimum on entry and the answer on exit.
    """
    PN = rs.PN
    Pb = rs.Pb
    dist = 0.0
    for i in range(begin, k):
        viol = b[i]
        for a in range(dim):
            viol -= N[i, a] * v[a]
        if viol <= dist:
            continue
        cnt = 0
        for j in range(nhard):
            for a in range(dim):
                PN[cnt, a] = N[j, a]
            Pb[cnt] = b[j]
            cnt += 1
        for j in range(nhard, i):
            if _is_null(N, j, dim):
                continue
            # Where row j is violated no more than row i: (n_j - n_i) . v >= b_j - b_i.
            nn = 0.0
            for a in range(dim):
                nn += (N[j, a] - N[i, a]) ** 2
            nn = math.sqrt(nn)
            if nn <= 1e-9:
                # Rows i and j point the same way: j adds nothing.
                continue
            for a in range(dim):
                PN[cnt, a] = (N[j, a] - N[i, a]) / nn
            Pb[cnt] = (b[j] - b[i]) / nn
            cnt += 1
        for a in range(dim):
            rs.dvec[a] = N[i, a]
        f, x, y, z = _solve(dim, PN, Pb, cnt, balls, rs.ones, rs.ones, 1, rs.dvec, ws)
        if f == cnt:
            v[0] = x
            v[1] = y
            if dim == 3:
                v[2] = z
        # else: only floating-point error can make this fail; keep the current answer.
        dist = b[i]
        for a in range(dim):
            dist -= N[i, a] * v[a]


@njit
def _vo_hit(dim, v, va, vo, j, scale):
    """True when velocity v enters VO slot j (exact, not linearised) with its horizon
    scaled by ``scale``: for a cooperative neighbour the reciprocal VO of its share (it
    mirrors the change from va with its own share), else the plain VO."""
    inv = 1.0 / vo.ALPHA[j]
    pp = 0.0
    pw = 0.0
    ww = 0.0
    for a in range(dim):
        w = (v[a] - va[a]) * inv + va[a] - vo.V[j, a]
        pp += vo.P[j, a] * vo.P[j, a]
        pw += vo.P[j, a] * w
        ww += w * w
    return vo_hit(pp, pw, ww, vo.RR[j] * vo.RR[j], vo.TAU[j] * scale)


@njit
def _grid_horizons(dim, qp, balls, goal, vo, G, v, cand, min_tau):
    """Grid search with the full horizons, then halved ones down to min_tau (one time step).

    A velocity free of collision for the next step is a better answer than a least-
    violation one. Returns the scale of the horizons that succeeded (0 if none).
    """
    scale = 1.0
    tmax = 0.0
    for j in range(vo.count):
        tmax = max(tmax, vo.TAU[j])
    while True:
        if _grid(dim, qp, balls, goal, vo, G, v, cand, scale):
            return scale
        if tmax * scale <= min_tau * (1.0 + 1e-12):
            return 0.0
        scale = max(0.5 * scale, min_tau / tmax)


@njit
def _in_limits(dim, qp, balls, x):
    """x inside every ball and every limit row (the hard parts a grid candidate keeps)."""
    for t in range(balls.m):
        d2 = 0.0
        for a in range(dim):
            d2 += (x[a] - balls.C[t, a]) ** 2
        if d2 > balls.R[t] * balls.R[t] * (1.0 + 1e-12) + 1e-18:
            return False
    for r in range(qp.nlim):
        lhs = 0.0
        for a in range(dim):
            lhs += qp.N[r, a] * x[a]
        if lhs < qp.b[r] - EPS:
            return False
    return True


@njit
def _grid(dim, qp, balls, goal, vo, G, v, cand, scale):
    """Nearest (weighted) candidate to the preferred velocity outside every VO slot; True
    if one exists (written to v).

    Candidates: the unit-ball grid G scaled into each ball, plus the projection of the
    preferred velocity onto the balls. Limit rows are tested exactly; obstacles and
    agents by their exact (reciprocal, for cooperative neighbours) truncated VOs.
    """
    best = np.inf
    found = False
    ng = G.shape[0]
    W = goal.W
    T = goal.T
    for s in range(balls.m + 1):
        for g in range(ng if s < balls.m else 1):
            if s < balls.m:
                for a in range(dim):
                    cand[a] = balls.C[s, a] + balls.R[s] * G[g, a]
            else:
                ok, x, y, z = _region_point(dim, balls, W, T)
                if not ok:
                    continue
                cand[0] = x
                cand[1] = y
                if dim == 3:
                    cand[2] = z
            f = 0.0
            for a in range(dim):
                f += W[a] * (cand[a] - T[a]) ** 2
            if f >= best or not _in_limits(dim, qp, balls, cand):
                continue
            inside = True
            for j in range(vo.count):
                if vo.RR[j] > 0.0 and _vo_hit(dim, cand, goal.V0, vo, j, scale):
                    inside = False
                    break
            if inside:
                best = f
                found = True
                for a in range(dim):
                    v[a] = cand[a]
    return found


@njit
def _region_point(dim, balls, W, T):
    """The point of the balls nearest to T under weights W (arrays of length dim)."""
    if dim == 2:
        ok, x, y = _region2(balls, _objective2(W, T, 0, T))
        return ok, x, y, 0.0
    return _region3(balls, _objective3(W, T, 0, T))


@njit
def brake(dim, C, R, m, out):
    """Hover (zero velocity), or the reachable velocity nearest to it: the one braking
    rule, for the ``stop`` answer and for numerically degenerate input."""
    ones = np.ones(dim)
    zeros = np.zeros(dim)
    ok, x, y, z = _region_point(dim, BallArrays(C, R, m), ones, zeros)
    if not ok:
        # The balls do not meet: brake within the acceleration ball alone.
        ok, x, y, z = _region_point(dim, BallArrays(C[1:], R[1:], 1), ones, zeros)
    out[0] = x
    out[1] = y
    if dim == 3:
        out[2] = z


@njit
def solve_one(dim, N, b, k, C, R, m, W, T):
    """One QP solve without fallbacks: (first failing row, or k when feasible; x, y, z)."""
    ws, _ = scratch(N.shape[0], dim)
    return _solve(dim, N, b, k, BallArrays(C, R, m), W, T, 0, W, ws)


# Grouped arguments of the batch chain (struct of arrays over n agents; numba compiles
# namedtuples of arrays like tuples). Agent i's slice is taken with :func:`_agent`.
QPArrays = namedtuple("QPArrays", ["N", "b", "count", "nlim", "nhard"])
GoalArrays = namedtuple("GoalArrays", ["W", "T", "V0"])
VOArrays = namedtuple("VOArrays", ["P", "V", "RR", "TAU", "ALPHA", "count", "margin"])
ChainOptions = namedtuple(
    "ChainOptions",
    [
        "G",
        "min_tau",
        "tau",
        "method",
        "force_grid",
        "use_shorten",
        "use_grid",
        "use_relax",
        "use_brake",
    ],
)
ChainOut = namedtuple("ChainOut", ["v", "status", "fail", "horizon"])


@njit
def _agent(i, qp, balls, goal, vo):
    """Agent i's rows, balls, goal and VO slots (views, no copies)."""
    return (
        QPArrays(qp.N[i], qp.b[i], qp.count[i], qp.nlim[i], qp.nhard[i]),
        BallArrays(balls.C[i], balls.R[i], balls.m[i]),
        GoalArrays(goal.W[i], goal.T[i], goal.V0[i]),
        VOArrays(vo.P[i], vo.V[i], vo.RR[i], vo.TAU[i], vo.ALPHA[i], vo.count[i], vo.margin[i]),
    )


@njit(inline="always")
def _rows_at(dim, method, qp, goal, vo, scale, dt, N2, b2):
    """The agent's rows with every VO horizon scaled by ``scale`` (limit rows unchanged),
    rebuilt from the VO slots by the same pair rule, into N2/b2."""
    for r in range(qp.nlim):
        for a in range(dim):
            N2[r, a] = qp.N[r, a]
        b2[r] = qp.b[r]
    tb = tiebreak(goal.T, dim)
    inv_dt = 1.0 / dt
    va = vec1(goal.V0, dim)
    vp = vec1(goal.T, dim)
    for j in range(vo.count):
        r = qp.nlim + j
        if vo.RR[j] <= 0.0:
            for a in range(dim):
                N2[r, a] = 0.0
            b2[r] = -1.0
            continue
        off, nrm = _pair_row(method, dim, vec(vo.P, j, dim), va, vp, vec(vo.V, j, dim), vo.RR[j],
                             vo.ALPHA[j], 1.0 / (vo.TAU[j] * scale), inv_dt, tb)  # fmt: skip
        b2[r] = off
        for a in range(dim):
            N2[r, a] = nrm[a]


@njit(inline="always")
def _horizon(dim, v, goal, vo, tau):
    return safe_horizon(dim, v, goal.V0, vo.P, vo.V, vo.RR, vo.ALPHA, vo.TAU, vo.count,
                        vo.margin, tau)  # fmt: skip


@njit
def solve_batch(dim, qp_all, balls_all, goal_all, vo_all, opt, out):
    """Whole-swarm selection in one call: QP, then grid, then relaxation, then braking.

    Shapes: N (n, K, d), b (n, K), count/nlim/nhard (n,), C (n, 2, d), R (n, 2), m (n,),
    W/T/V0 (n, d), P/V (n, J, d), RR/TAU/ALPHA/margin (n, J), VO count (n,), G (g, d).
    Writes out.v (n, d), out.status (n,), out.fail (n,): the first row the QP could not
    meet (count when feasible, FAIL_REGION when the balls do not meet), and out.horizon
    (n,): the safe horizon of the answer [s] (see :func:`safe_horizon`).

    Every answer is checked, not assumed: ``optimal``/``grid`` only when it is clear of
    every slot for the slot's full horizon (else ``relaxed``); with use_brake a weaker
    answer is replaced by braking when braking stays clear for longer. With force_grid
    the grid search runs first (the ``grid`` backend).
    """
    chain_rows(
        dim, qp_all, balls_all, goal_all, vo_all, opt, out, chain_buffers(qp_all.N.shape[1], dim)
    )


@njit
def chain_buffers(K, dim):
    """Scratch of :func:`chain_rows` for agents of up to K rows."""
    ws, rs = scratch(K, dim)
    return ws, rs, np.empty(dim), np.empty(dim), np.empty(dim), np.empty((K, dim)), np.empty(K)


@njit
def chain_rows(dim, qp_all, balls_all, goal_all, vo_all, opt, out, work):
    """:func:`solve_batch` with its scratch (:func:`chain_buffers`) given; compiled once
    per dimension (the dimension a constant)."""
    if dim == 2:
        _chain_rows(2, qp_all, balls_all, goal_all, vo_all, opt, out, work)
    else:
        _chain_rows(3, qp_all, balls_all, goal_all, vo_all, opt, out, work)


@njit(inline="always")
def _chain_rows(dim, qp_all, balls_all, goal_all, vo_all, opt, out, work):
    n = qp_all.N.shape[0]
    ws, rs, cand, v, vb, N2, b2 = work
    for i in range(n):
        qp, balls, goal, vo = _agent(i, qp_all, balls_all, goal_all, vo_all)
        k = qp.count
        status = STATUS_STOP
        f = k
        if opt.force_grid and _grid(dim, qp, balls, goal, vo, opt.G, v, cand, 1.0):
            status = STATUS_GRID
        else:
            f, x, y, z = _solve(dim, qp.N, qp.b, k, balls, goal.W, goal.T, 0, goal.T, ws)
            v[0] = x
            v[1] = y
            if dim == 3:
                v[2] = z
            if f == k:
                status = STATUS_OPTIMAL
            elif f != FAIL_REGION:
                rows_N = qp.N
                rows_b = qp.b
                if opt.use_shorten:
                    # Shorter horizons: the far pairs give way, the imminent ones stay.
                    tmax = 0.0
                    for j in range(vo.count):
                        tmax = max(tmax, vo.TAU[j])
                    scale = 1.0
                    while tmax * scale > opt.min_tau * (1.0 + 1e-12):
                        scale = max(0.5 * scale, opt.min_tau / tmax)
                        _rows_at(dim, opt.method, qp, goal, vo, scale, opt.min_tau, N2, b2)
                        rows_N = N2
                        rows_b = b2
                        f, x, y, z = _solve(dim, N2, b2, k, balls, goal.W, goal.T, 0, goal.T, ws)
                        v[0] = x
                        v[1] = y
                        if dim == 3:
                            v[2] = z
                        if f == k or f < qp.nhard:
                            break
                    if f == k:
                        status = STATUS_RELAXED
                if status != STATUS_STOP:
                    pass
                elif opt.use_grid and _grid_horizons(dim, qp, balls, goal, vo, opt.G, v, cand,
                                                     opt.min_tau) > 0.0:  # fmt: skip
                    status = STATUS_GRID
                elif opt.use_relax and f >= qp.nhard:
                    _relax(dim, rows_N, rows_b, k, qp.nhard, f, balls, v, ws, rs)
                    status = STATUS_RELAXED
        if status == STATUS_STOP:
            brake(dim, balls.C, balls.R, balls.m, v)
        h, full = _horizon(dim, v, goal, vo, opt.tau)
        if not full:
            if status != STATUS_STOP:
                # Not clear for the full horizon: say so, and brake if that is safer.
                status = STATUS_RELAXED
            if status != STATUS_STOP and opt.use_brake:
                brake(dim, balls.C, balls.R, balls.m, vb)
                hb, fb = _horizon(dim, vb, goal, vo, opt.tau)
                if hb > h * (1.0 + 1e-9) + 1e-12:
                    status = STATUS_STOP
                    h = hb
                    for a in range(dim):
                        v[a] = vb[a]
        out.fail[i] = f
        out.status[i] = status
        out.horizon[i] = h
        for a in range(dim):
            out.v[i, a] = v[a]


#: Agents per block of the whole-swarm selection on one thread: a block's constraint
#: arrays stay in cache between building and solving, and a block's fixed cost (its
#: array views) is spread over many agents.
SELECT_BLOCK = 128


def _select_batch(method, pos, vel, pref, radius, speed, margin, prio, coop, resp, idx, obs_pos,
                  obs_radius, obs_valid, limits, tau, obstacle_tau, dt, accel, weights, x_start,
                  x_rows, X, opt, out, tasks, block):  # fmt: skip
    """A whole swarm's selection in one call, block by block: each block's arrays by
    :func:`fill_batch` (:func:`batch_arrays`'s arguments, then the static shapes' rows
    ``x_start``/``x_rows`` in X columns), then the chain on them
    (:func:`chain_rows`), into ``out`` (a :class:`ChainOut` of the swarm). Blocks of
    ``block`` agents; ``tasks`` runs of consecutive blocks share the work out (one set of
    buffers each). Blocks are independent, so the answer is the same for any block size
    and any number of tasks and threads."""
    blocks, tasks, B = task_split(idx.shape[0], tasks, block)
    for t in prange(tasks):
        c0, c1 = task_blocks(t, tasks, blocks)
        _select_blocks(c0, c1, B, method, pos, vel, pref, radius, speed, margin, prio, coop, resp,
                       idx, obs_pos, obs_radius, obs_valid, limits, tau, obstacle_tau, dt, accel,
                       weights, x_start, x_rows, X, opt, out)  # fmt: skip


@njit(inline="always")
def task_split(n, tasks, block):
    """(blocks, tasks, B) of :func:`select_batch` over n agents: blocks of B = ``block``
    agents (at least one), and at most one task per block."""
    B = max(1, block)
    blocks = (n + B - 1) // B
    return blocks, max(1, min(tasks, blocks)), B


@njit(inline="always")
def task_blocks(t, tasks, blocks):
    """Task t's blocks c0..c1 - 1 (of :func:`task_split`'s): runs of consecutive blocks."""
    return t * blocks // tasks, (t + 1) * blocks // tasks


@njit
def _select_blocks(c0, c1, B, method, pos, vel, pref, radius, speed, margin, prio, coop, resp, idx,
                   obs_pos, obs_radius, obs_valid, limits, tau, obstacle_tau, dt, accel, weights,
                   x_start, x_rows, X, opt, out):  # fmt: skip
    """:func:`select_batch`'s blocks c0..c1 - 1 of B agents, on one set of buffers."""
    n, J = idx.shape
    d = pos.shape[1]
    O = obs_pos.shape[1]
    bufs = batch_buffers(B, d, O, J, X)
    work = chain_buffers(bufs[0].shape[1], d)
    for c in range(c0, c1):
        lo = c * B
        hi = min(n, lo + B)
        m = hi - lo
        fill_batch(bufs, method, pos, vel, pref, radius, speed, margin, prio, coop, resp[lo:hi],
                   idx[lo:hi], obs_pos[lo:hi], obs_radius[lo:hi], obs_valid[lo:hi], limits, tau,
                   obstacle_tau, dt, accel, weights, x_start, x_rows, lo)  # fmt: skip
        N, b, count, nlim, nhard, C, R, nb, W, P0, V0, P, V, RR, TAU, ALPHA, vc, MG, _ = bufs
        chain_rows(d, QPArrays(N[:m], b[:m], count[:m], nlim[:m], nhard[:m]),
                   BallArrays(C[:m], R[:m], nb[:m]), GoalArrays(W[:m], P0[:m], V0[:m]),
                   VOArrays(P[:m], V[:m], RR[:m], TAU[:m], ALPHA[:m], vc[:m], MG[:m]), opt,
                   ChainOut(out.v[lo:hi], out.status[lo:hi], out.fail[lo:hi],
                            out.horizon[lo:hi]), work)  # fmt: skip


def _select_batch_polygons(method, pos, vel, pref, radius, speed, margin, prio, coop, resp, idx,
                           obs_pos, obs_radius, obs_valid, limits, tau, obstacle_tau, dt, accel,
                           weights, polygons, padded, horizon, short, opt, out, tasks,
                           block):  # fmt: skip
    """:func:`select_batch` of a 2D swarm among polygons, in one call: RVO2's obstacle rows
    of every agent (:func:`solver._obstacle_kernels.polygon_lines`, radii ``padded``: the
    radii plus the shapes' margin; horizon ``obstacle_tau``), the blocks with them, then
    the safe-horizon check of every answer against the polygons
    (:func:`solver._obstacle_kernels.polygon_horizons` over ``horizon`` [s]: an
    ``optimal``/``grid`` answer that touches one before ``short`` [s] is ``relaxed``).
    ``polygons``: :meth:`solver.obstacles.ObstacleSet2D.fused_args`. The same answer as
    those three steps one after the other, for any block size and number of tasks."""
    point, unit_dir, convex, nxt, prev, tree, grid, sweep, owner, lo, hi, csq, cq = polygons
    n = idx.shape[0]
    # The agents are the first n bodies (neighbours' perceived bodies may follow).
    x_start, x_rows = polygon_lines_inline(pos[:n], vel[:n], padded, speed[:n], obstacle_tau,
                                           point, unit_dir, convex, nxt, prev, tree, grid,
                                           tasks)  # fmt: skip
    X = 0
    for i in range(n):
        X = max(X, x_start[i + 1] - x_start[i])
    _select_batch_inline(method, pos, vel, pref, radius, speed, margin, prio, coop, resp, idx,
                         obs_pos, obs_radius, obs_valid, limits, tau, obstacle_tau, dt, accel,
                         weights, x_start, x_rows, X, opt, out, tasks, block)  # fmt: skip
    polygon_horizons_inline(pos[:n], out.v, padded, horizon, short, (STATUS_OPTIMAL, STATUS_GRID),
                            STATUS_RELAXED, sweep, owner, lo, hi, csq, cq, out.horizon,
                            out.status, tasks)  # fmt: skip


#: The same kernel on one thread and over all of numba's threads (one answer).
select_batch = njit(_select_batch)
select_batch_parallel = njit(parallel=True)(_select_batch)
_select_batch_inline = njit(inline="always")(_select_batch)
select_batch_polygons = njit(_select_batch_polygons)
select_batch_polygons_parallel = njit(parallel=True)(_select_batch_polygons)


@njit
def safe_horizons(dim, v, V0, P, V, RR, ALPHA, TAU, count, margin, tau, out_h, out_full):
    """:func:`safe_horizon` of velocity v[i] for every agent i of a batch."""
    for i in range(v.shape[0]):
        h, full = safe_horizon(dim, v[i], V0[i], P[i], V[i], RR[i], ALPHA[i], TAU[i], count[i],
                               margin[i], tau)  # fmt: skip
        out_h[i] = h
        out_full[i] = full


@njit
def tight(N, b, v, C, R, m, tol, in_use, at):
    """Which rows of one agent are in use (not padding) and tight at v (|violation| <=
    tol), into ``in_use``/``at`` (K,); returns (speed ball tight, acceleration ball tight)."""
    d = N.shape[1]
    for r in range(N.shape[0]):
        used = False
        lhs = 0.0
        for a in range(d):
            used = used or N[r, a] != 0.0
            lhs += N[r, a] * v[a]
        in_use[r] = used
        at[r] = used and abs(b[r] - lhs) <= tol
    s0 = 0.0
    s1 = 0.0
    for a in range(d):
        s0 += v[a] * v[a]
        s1 += (v[a] - C[1, a]) ** 2 if m == 2 else 0.0
    return abs(math.sqrt(s0) - R[0]) <= tol, m == 2 and abs(math.sqrt(s1) - R[1]) <= tol


@njit
def select_one(method, table, obs_pos, obs_radius, margin, limits, tau, obstacle_tau, dt, accel,
               weights, opt, tol):  # fmt: skip
    """One agent's whole selection with the built-in solver, in one call: the batch of
    the agent (body 0 of ``table``) and its neighbours (the other rows) by
    :func:`batch_arrays`, the chain (:func:`solve_batch`), then which rows are tight
    (:func:`tight`) and the earliest contact at the answer.

    ``table`` (J + 1, 3 d + 5): position, velocity, preferred velocity, radius, speed
    limit, priority, cooperative (0/1), share of the avoiding (NaN: none) per body.
    Returns (velocity, status, first failing row, safe horizon [s], row count, limit rows,
    speed raised, in_use, tight rows, speed tight, acceleration tight, earliest contact
    [s]): scalars and small arrays (boxing objects costs more than the solve)."""
    d = (table.shape[1] - 5) // 3
    J = table.shape[0] - 1
    c = 3 * d
    idx = np.empty((1, J), dtype=np.int64)
    resp = np.empty((1, J))
    for j in range(J):
        idx[0, j] = j + 1
        resp[0, j] = table[j + 1, c + 4]
    coop = np.empty(J + 1, dtype=np.bool_)
    for k in range(J + 1):
        coop[k] = table[k, c + 3] != 0.0
    O = obs_pos.shape[1]
    arrays = batch_arrays(method, np.ascontiguousarray(table[:, 0:d]),
                          np.ascontiguousarray(table[:, d : 2 * d]),
                          np.ascontiguousarray(table[:, 2 * d : c]),
                          np.ascontiguousarray(table[:, c]), np.ascontiguousarray(table[:, c + 1]),
                          margin, np.ascontiguousarray(table[:, c + 2]), coop, resp, idx, obs_pos,
                          obs_radius, np.ones((1, O), dtype=np.bool_), limits, tau, obstacle_tau,
                          dt, accel, weights)  # fmt: skip
    N, b, count, nlim, nhard, C, R, m, W, P0, V0, P, V, RR, TAU, ALPHA, vcount, MARGIN, up = arrays
    out = ChainOut(np.empty((1, d)), np.empty(1, dtype=np.int64), np.empty(1, dtype=np.int64),
                   np.empty(1))  # fmt: skip
    solve_batch(d, QPArrays(N, b, count, nlim, nhard), BallArrays(C, R, m), GoalArrays(W, P0, V0),
                VOArrays(P, V, RR, TAU, ALPHA, vcount, MARGIN), opt, out)  # fmt: skip
    K = N.shape[1]
    in_use = np.empty(K, dtype=np.bool_)
    at = np.empty(K, dtype=np.bool_)
    v = out.v[0]
    speed_at, accel_at = tight(N[0], b[0], v, C[0], R[0], m[0], tol, in_use, at)
    mttc = min_time_to_contact(P[0], V[0], RR[0], MARGIN[0], v)
    return (v, out.status[0], out.fail[0], out.horizon[0], count[0], nlim[0], up[0], in_use, at,
            speed_at, accel_at, mttc)  # fmt: skip
