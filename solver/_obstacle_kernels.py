"""Compiled kernels for polygon (2D) and polytope (3D) obstacles.

2D: RVO2's obstacle ORCA, line for line (src/Agent.cc ``computeNewVelocity``'s obstacle
part and src/KdTree.cc ``queryObstacleTreeRecursive`` of the RVO2 library), in double
precision. Obstacles are RVO2's vertex lists: vertex ``i`` has a point, the unit
direction of the edge to ``next[i]``, and whether it is convex; the edge of vertex ``i``
runs from ``point[i]`` to ``point[next[i]]``. The binary space partition built once by
:func:`solver.obstacles.build_tree` (RVO2's obstacle kd-tree, with the same edge splits)
finds the edges within range of an agent in the order RVO2 finds them, which the
"already covered" test depends on. The swarm path asks a uniform grid of the edges
instead (:func:`neighbor_lists`), which gives the tree traversal's answer -- the same
edges in the same order -- without walking the tree for agents that no edge is near.

3D: one half-space per polytope (or the ground) within range, through the polytope's
point nearest the agent: a conservative linearisation of the truncated VO of the
Minkowski sum polytope + ball (see :mod:`solver.obstacles`).

Rows are written as ``normal . v >= offset`` (the convention of :mod:`solver._kernels`);
an RVO2 line (point p, direction d) is the row ``n . v >= n . p`` with ``n = (-d_y, d_x)``.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit, prange

RVO_EPSILON = 1e-5  # RVO2's Definitions.h


@njit
def _det(ax, ay, bx, by):
    return ax * by - ay * bx


@njit
def left_of(ax, ay, bx, by, cx, cy):
    """RVO2's leftOf(a, b, c) = det(a - c, b - a): > 0 when c is left of a -> b."""
    return _det(ax - cx, ay - cy, bx - ax, by - ay)


@njit(inline="always")
def _filed_edge(ent_pt, k, px, py):
    """Entry k of the edge grid as (ax, ay, bx, by, left_of of the point p, ex, ey): the
    edge's ends, which side of its line p is on, and its direction."""
    ax = ent_pt[k, 0]
    ay = ent_pt[k, 1]
    bx = ent_pt[k, 2]
    by = ent_pt[k, 3]
    return ax, ay, bx, by, left_of(ax, ay, bx, by, px, py), bx - ax, by - ay


@njit
def dist_sq_point_segment(ax, ay, bx, by, cx, cy):
    """Squared distance from c to the segment a-b (RVO2's distSqPointLineSegment)."""
    ex = bx - ax
    ey = by - ay
    ee = ex * ex + ey * ey
    r = ((cx - ax) * ex + (cy - ay) * ey) / ee if ee > 0.0 else 0.0
    if r < 0.0:
        return (cx - ax) ** 2 + (cy - ay) ** 2
    if r > 1.0:
        return (cx - bx) ** 2 + (cy - by) ** 2
    return (cx - ax - r * ex) ** 2 + (cy - ay - r * ey) ** 2


@njit
def _query_tree(px, py, range_sq, point, nxt, node_obs, node_left, node_right, root,
                stack_node, stack_phase, nb, nb_dist):  # fmt: skip
    """Edges an agent at (px, py) sees within sqrt(range_sq), nearest first, ties in
    RVO2's traversal order. Writes vertex ids to nb and returns how many."""
    count = 0
    if root < 0:
        return 0
    top = 0
    stack_node[0] = root
    stack_phase[0] = 0
    top = 1
    while top > 0:
        top -= 1
        node = stack_node[top]
        phase = stack_phase[top]
        o1 = node_obs[node]
        o2 = nxt[o1]
        lo = left_of(point[o1, 0], point[o1, 1], point[o2, 0], point[o2, 1], px, py)
        if phase == 0:
            # Near side first, then this edge and (if in range) the far side.
            stack_node[top] = node
            stack_phase[top] = 1
            top += 1
            child = node_left[node] if lo >= 0.0 else node_right[node]
            if child >= 0:
                stack_node[top] = child
                stack_phase[top] = 0
                top += 1
            continue
        ex = point[o2, 0] - point[o1, 0]
        ey = point[o2, 1] - point[o1, 1]
        dist_line = lo * lo / (ex * ex + ey * ey)
        if dist_line < range_sq:
            if lo < 0.0:
                d = dist_sq_point_segment(point[o1, 0], point[o1, 1], point[o2, 0],
                                          point[o2, 1], px, py)  # fmt: skip
                if d < range_sq and count < nb.shape[0]:
                    # Stable insertion: an equal distance goes after the earlier one.
                    i = count
                    count += 1
                    while i > 0 and d < nb_dist[i - 1]:
                        nb[i] = nb[i - 1]
                        nb_dist[i] = nb_dist[i - 1]
                        i -= 1
                    nb[i] = o1
                    nb_dist[i] = d
            child = node_right[node] if lo >= 0.0 else node_left[node]
            if child >= 0:
                stack_node[top] = child
                stack_phase[top] = 0
                top += 1
    return count


@njit
def _push_line(lp, ld, cnt, ptx, pty, dx, dy):
    lp[cnt, 0] = ptx
    lp[cnt, 1] = pty
    ld[cnt, 0] = dx
    ld[cnt, 1] = dy
    return cnt + 1


@njit
def _legs(rx, ry, dist_sq, radius):
    """Left and right leg directions of the disc seen from a vertex at r (RVO2)."""
    leg = math.sqrt(max(dist_sq - radius * radius, 0.0))
    lx = (rx * leg - ry * radius) / dist_sq
    ly = (rx * radius + ry * leg) / dist_sq
    qx = (rx * leg + ry * radius) / dist_sq
    qy = (-rx * radius + ry * leg) / dist_sq
    return lx, ly, qx, qy


@njit
def agent_obstacle_lines(px, py, vx, vy, radius, tau, point, unit_dir, convex, nxt, prev,
                         nb, count, lp, ld):  # fmt: skip
    """RVO2's obstacle ORCA lines of one agent from its obstacle neighbours nb[:count].

    Writes line points lp and unit directions ld; returns the number of lines.
    """
    inv = 1.0 / tau
    cnt = 0
    rsq = radius * radius
    for k in range(count):
        o1 = nb[k]
        o2 = nxt[o1]
        r1x = point[o1, 0] - px
        r1y = point[o1, 1] - py
        r2x = point[o2, 0] - px
        r2y = point[o2, 1] - py
        covered = False
        for j in range(cnt):
            if (
                _det(inv * r1x - lp[j, 0], inv * r1y - lp[j, 1], ld[j, 0], ld[j, 1]) - inv * radius
                >= -RVO_EPSILON
                and _det(inv * r2x - lp[j, 0], inv * r2y - lp[j, 1], ld[j, 0], ld[j, 1])
                - inv * radius
                >= -RVO_EPSILON
            ):
                covered = True
                break
        if covered:
            continue
        d1 = r1x * r1x + r1y * r1y
        d2 = r2x * r2x + r2y * r2y
        ox = point[o2, 0] - point[o1, 0]
        oy = point[o2, 1] - point[o1, 1]
        s = (-r1x * ox - r1y * oy) / (ox * ox + oy * oy)
        dl = (-r1x - s * ox) ** 2 + (-r1y - s * oy) ** 2
        if s < 0.0 and d1 <= rsq:
            if convex[o1]:
                n = math.sqrt(d1)
                if n > 0.0:
                    cnt = _push_line(lp, ld, cnt, 0.0, 0.0, -r1y / n, r1x / n)
            continue
        if s > 1.0 and d2 <= rsq:
            if convex[o2] and _det(r2x, r2y, unit_dir[o2, 0], unit_dir[o2, 1]) >= 0.0:
                n = math.sqrt(d2)
                if n > 0.0:
                    cnt = _push_line(lp, ld, cnt, 0.0, 0.0, -r2y / n, r2x / n)
            continue
        if s >= 0.0 and s <= 1.0 and dl <= rsq:
            cnt = _push_line(lp, ld, cnt, 0.0, 0.0, -unit_dir[o1, 0], -unit_dir[o1, 1])
            continue
        # No collision: the legs (both from one vertex when seen obliquely).
        if s < 0.0 and dl <= rsq:
            if not convex[o1]:
                continue
            o2 = o1
            llx, lly, rlx, rly = _legs(r1x, r1y, d1, radius)
        elif s > 1.0 and dl <= rsq:
            if not convex[o2]:
                continue
            o1 = o2
            llx, lly, rlx, rly = _legs(r2x, r2y, d2, radius)
        else:
            if convex[o1]:
                llx, lly, _a, _b = _legs(r1x, r1y, d1, radius)
            else:
                llx = -unit_dir[o1, 0]
                lly = -unit_dir[o1, 1]
            if convex[o2]:
                _a, _b, rlx, rly = _legs(r2x, r2y, d2, radius)
            else:
                rlx = unit_dir[o1, 0]
                rly = unit_dir[o1, 1]
        left_nb = prev[o1]
        left_foreign = False
        right_foreign = False
        if convex[o1] and _det(llx, lly, -unit_dir[left_nb, 0], -unit_dir[left_nb, 1]) >= 0.0:
            llx = -unit_dir[left_nb, 0]
            lly = -unit_dir[left_nb, 1]
            left_foreign = True
        if convex[o2] and _det(rlx, rly, unit_dir[o2, 0], unit_dir[o2, 1]) <= 0.0:
            rlx = unit_dir[o2, 0]
            rly = unit_dir[o2, 1]
            right_foreign = True
        lcx = inv * (point[o1, 0] - px)
        lcy = inv * (point[o1, 1] - py)
        rcx = inv * (point[o2, 0] - px)
        rcy = inv * (point[o2, 1] - py)
        cvx = rcx - lcx
        cvy = rcy - lcy
        same = o1 == o2
        t = 0.5 if same else ((vx - lcx) * cvx + (vy - lcy) * cvy) / (cvx * cvx + cvy * cvy)
        t_left = (vx - lcx) * llx + (vy - lcy) * lly
        t_right = (vx - rcx) * rlx + (vy - rcy) * rly
        if (t < 0.0 and t_left < 0.0) or (same and t_left < 0.0 and t_right < 0.0):
            wx = vx - lcx
            wy = vy - lcy
            wn = math.sqrt(wx * wx + wy * wy)
            if wn > 0.0:
                wx /= wn
                wy /= wn
            cnt = _push_line(lp, ld, cnt, lcx + radius * inv * wx, lcy + radius * inv * wy,
                             wy, -wx)  # fmt: skip
            continue
        if t > 1.0 and t_right < 0.0:
            wx = vx - rcx
            wy = vy - rcy
            wn = math.sqrt(wx * wx + wy * wy)
            if wn > 0.0:
                wx /= wn
                wy /= wn
            cnt = _push_line(lp, ld, cnt, rcx + radius * inv * wx, rcy + radius * inv * wy,
                             wy, -wx)  # fmt: skip
            continue
        inf = np.inf
        dsc = inf
        if not (t < 0.0 or t > 1.0 or same):
            dsc = (vx - lcx - t * cvx) ** 2 + (vy - lcy - t * cvy) ** 2
        dsl = (
            inf if t_left < 0.0 else (vx - lcx - t_left * llx) ** 2 + (vy - lcy - t_left * lly) ** 2
        )
        dsr = (
            inf
            if t_right < 0.0
            else (vx - rcx - t_right * rlx) ** 2 + (vy - rcy - t_right * rly) ** 2
        )
        if dsc <= dsl and dsc <= dsr:
            dx = -unit_dir[o1, 0]
            dy = -unit_dir[o1, 1]
            cnt = _push_line(lp, ld, cnt, lcx + radius * inv * -dy, lcy + radius * inv * dx, dx, dy)
            continue
        if dsl <= dsr:
            if left_foreign:
                continue
            cnt = _push_line(lp, ld, cnt, lcx + radius * inv * -lly, lcy + radius * inv * llx,
                             llx, lly)  # fmt: skip
            continue
        if right_foreign:
            continue
        dx = -rlx
        dy = -rly
        cnt = _push_line(lp, ld, cnt, rcx + radius * inv * -dy, rcy + radius * inv * dx, dx, dy)
    return cnt


@njit
def _reached(X, px, py, range_sq, point, nxt, node_obs, node_left, node_parent):
    """Whether RVO2's traversal from an agent at (px, py) enters node X: at every ancestor
    whose far side holds X, the agent is in range of the ancestor's line."""
    C = X
    A = node_parent[X]
    while A >= 0:
        o1 = node_obs[A]
        o2 = nxt[o1]
        lo = left_of(point[o1, 0], point[o1, 1], point[o2, 0], point[o2, 1], px, py)
        if (node_left[A] == C) != (lo >= 0.0):
            ex = point[o2, 0] - point[o1, 0]
            ey = point[o2, 1] - point[o1, 1]
            if not (lo * lo / (ex * ex + ey * ey) < range_sq):
                return False
        C = A
        A = node_parent[A]
    return True


@njit
def _before(X, Y, px, py, point, nxt, node_obs, node_left, node_parent, node_depth):
    """Whether RVO2's traversal from an agent at (px, py) meets node X's edge before node
    Y's (X != Y): at their lowest common ancestor, the near side comes first, then the
    ancestor's own edge, then the far side."""
    x = X
    y = Y
    cx = -1  # the child of the common ancestor on the way to X (-1: X is the ancestor)
    cy = -1
    while node_depth[x] > node_depth[y]:
        cx = x
        x = node_parent[x]
    while node_depth[y] > node_depth[x]:
        cy = y
        y = node_parent[y]
    while x != y:
        cx = x
        x = node_parent[x]
        cy = y
        y = node_parent[y]
    o1 = node_obs[x]
    o2 = nxt[o1]
    lo = left_of(point[o1, 0], point[o1, 1], point[o2, 0], point[o2, 1], px, py)
    near_left = lo >= 0.0
    if cx < 0:  # X is the ancestor: before Y unless Y is on the near side
        return (node_left[x] == cy) != near_left
    return (node_left[x] == cx) == near_left


@njit
def _cell(v, n):
    """floor(v) clamped to [-1, n] before the conversion (no integer overflow)."""
    return int(math.floor(min(max(v, -1.0), n + 0.0)))


@njit
def neighbor_lists(P, radius, max_speed, tau, point, nxt, tree, grid):
    """RVO2's obstacle neighbours of every agent (the edges :func:`_query_tree` returns, in
    its order): vertex ids ``ids[start[i]:start[i + 1]]`` of agent i, nearest first. Range
    as RVO2's computeNeighbors: tau * max_speed + radius. ``tree`` and ``grid``:
    :meth:`solver.obstacles.ObstacleSet2D.kernel_args`.

    Through the cells of a uniform grid (:func:`build_grid`) around each agent instead of
    a tree traversal, when there is a grid and the query is finite. Every edge within
    range is filed in a cell of the block around the range circle. An edge counts when
    RVO2's traversal would take it: its own node's tests, as :func:`_query_tree` makes
    them, and the traversal reaching its node -- sure when the edge is nearer than the
    range by more than ``slack`` (how far the edge reaches across the lines of the
    ancestors whose far side holds it), else checked along its ancestors. Equal distances
    keep RVO2's traversal order. One loop, no call per agent (a call with this many
    arrays costs more than most agents' whole query).
    """
    node_obs, node_left, node_right, root, node_parent, node_depth, node_of, slack = tree
    grid_f, grid_i, cell_start, ent_id, ent_pt, ring, ent_code = grid
    n = P.shape[0]
    m = point.shape[0]
    T = max(node_obs.shape[0], 1)
    stack_node = np.empty(2 * T + 2, dtype=np.int64)
    stack_phase = np.empty(2 * T + 2, dtype=np.int64)
    nb = np.empty(max(m, 1), dtype=np.int64)
    nb_dist = np.empty(max(m, 1))
    cand = np.empty(max(ent_id.shape[0], 1), dtype=np.int64)
    start = np.zeros(n + 1, dtype=np.int64)
    ids = np.empty(max(4 * n, 16), dtype=np.int64)
    used = 0
    x0 = grid_f[0]
    y0 = grid_f[1]
    h = grid_f[2]
    NX = grid_i[0]
    NY = grid_i[1]
    for agent in range(n):
        px = P[agent, 0]
        py = P[agent, 1]
        rng = tau * max_speed[agent] + radius[agent]
        range_sq = rng * rng
        count = 0
        if not (NX > 0 and math.isfinite(px) and math.isfinite(py) and math.isfinite(range_sq)):
            count = _query_tree(px, py, range_sq, point, nxt, node_obs, node_left, node_right,
                                root, stack_node, stack_phase, nb, nb_dist)  # fmt: skip
        else:
            r = math.sqrt(range_sq) * (1.0 + 1e-9) + grid_f[3]
            fx = _cell((px - x0) / h, NX)
            fy = _cell((py - y0) / h, NY)
            # The cells in reach (none when no edge is filed within ring[cell] cells of the
            # agent's: then none is in range).
            ix0 = max(_cell((px - r - x0) / h, NX), 0)
            ix1 = min(_cell((px + r - x0) / h, NX), NX - 1)
            iy0 = max(_cell((py - r - y0) / h, NY), 0)
            iy1 = min(_cell((py + r - y0) / h, NY), NY - 1)
            if iy1 < iy0 or (0 <= fx < NX and 0 <= fy < NY and (ring[fx * NY + fy] - 2) * h > r):
                ix1 = -1
            pre = range_sq * (1.0 + 1e-9) + grid_f[3] * grid_f[3]
            nc = 0
            for ix in range(ix0, ix1 + 1):
                for k in range(cell_start[ix * NY + iy0], cell_start[ix * NY + iy1 + 1]):
                    ax, ay, bx, by, lo, ex, ey = _filed_edge(ent_pt, k, px, py)
                    # A cheap superset of the tests below (no division, one branch):
                    # facing, and line and bounding box in range.
                    gx = max(min(ax, bx) - px, px - max(ax, bx), 0.0)
                    gy = max(min(ay, by) - py, py - max(ay, by), 0.0)
                    # The first cell of the block that holds the edge takes it.
                    code = ent_code[k]
                    once = (((code & 2) != 0) | (ix == ix0)) & (
                        ((code & 1) != 0) | (code >> 2 == iy0)
                    )
                    # Kept without a branch (which would mispredict about every other
                    # entry): the candidates are tested in a second loop.
                    cand[nc] = k
                    nc += (
                        once
                        & (lo < 0.0)
                        & (lo * lo < pre * (ex * ex + ey * ey))
                        & (gx * gx + gy * gy < pre)
                    )
            for c in range(nc):
                k = cand[c]
                ax, ay, bx, by, lo, ex, ey = _filed_edge(ent_pt, k, px, py)
                # The tests of _query_tree, as it makes them.
                if not (lo * lo / (ex * ex + ey * ey) < range_sq):
                    continue
                d = dist_sq_point_segment(ax, ay, bx, by, px, py)
                if not (d < range_sq):
                    continue
                e = ent_id[k]
                if count >= nb.shape[0]:
                    continue
                X = node_of[e]
                sure = (math.sqrt(d) + slack[X]) ** 2 < range_sq * (1.0 - 1e-9)
                if not sure and not _reached(X, px, py, range_sq, point, nxt, node_obs,
                                             node_left, node_parent):  # fmt: skip
                    continue
                i = count
                count += 1
                while i > 0 and (
                    d < nb_dist[i - 1]
                    or (
                        d == nb_dist[i - 1]
                        and _before(
                            X,
                            node_of[nb[i - 1]],
                            px,
                            py,
                            point,
                            nxt,
                            node_obs,
                            node_left,
                            node_parent,
                            node_depth,
                        )  # fmt: skip
                    )
                ):
                    nb[i] = nb[i - 1]
                    nb_dist[i] = nb_dist[i - 1]
                    i -= 1
                nb[i] = e
                nb_dist[i] = d
        if used + count > ids.shape[0]:
            grown = np.empty(2 * (used + count), dtype=np.int64)
            grown[:used] = ids[:used]
            ids = grown
        ids[used : used + count] = nb[:count]
        used += count
        start[agent + 1] = used
    return start, ids[:used]


@njit
def tree_links(node_obs, node_left, node_right, m, node_parent, node_depth, node_of):
    """Each node's parent (-1 at the root) and depth, and each edge's node."""
    T = node_obs.shape[0]
    for v in range(m):
        node_of[v] = -1
    for node in range(T):
        node_parent[node] = -1
    for node in range(T):
        node_of[node_obs[node]] = node
        for child in (node_left[node], node_right[node]):
            if child >= 0:
                node_parent[child] = node
    for node in range(T):  # parents come before their children
        p = node_parent[node]
        node_depth[node] = 0 if p < 0 else node_depth[p] + 1


@njit
def tree_slack(point, nxt, node_obs, node_left, node_parent, tol, out):
    """out[node]: how far [m] the node's edge reaches across the line of an ancestor whose
    other side it was filed under (0 but for RVO2's 1e-5 classification tolerance and
    split points' rounding), plus ``tol``; inf under a zero-length line."""
    for X in range(node_obs.shape[0]):
        o1 = node_obs[X]
        o2 = nxt[o1]
        s = 0.0
        C = X
        A = node_parent[X]
        while A >= 0:
            a1 = node_obs[A]
            a2 = nxt[a1]
            ex = point[a2, 0] - point[a1, 0]
            ey = point[a2, 1] - point[a1, 1]
            ee = ex * ex + ey * ey
            if not (ee > 0.0):
                s = np.inf
                break
            l1 = left_of(point[a1, 0], point[a1, 1], point[a2, 0], point[a2, 1], point[o1, 0],
                         point[o1, 1])  # fmt: skip
            l2 = left_of(point[a1, 0], point[a1, 1], point[a2, 0], point[a2, 1], point[o2, 0],
                         point[o2, 1])  # fmt: skip
            v = max(-l1, -l2, 0.0) if node_left[A] == C else max(l1, l2, 0.0)
            s = max(s, v / math.sqrt(ee))
            C = A
            A = node_parent[A]
        out[X] = s + tol


@njit
def _file_edges(point, nxt, x0, y0, h, NX, NY, counts, ent_id, ent_pt, ent_code):
    """build_grid's two passes: count the edges of each cell in counts[c + 1] (ent_id
    empty), or file them at counts[c], counts[c] + 1, ... (then counts[c] ends where the
    cell's list ends)."""
    fill = ent_id.shape[0] > 0
    for e in range(point.shape[0]):
        f = nxt[e]
        ax = point[e, 0]
        ay = point[e, 1]
        bx = point[f, 0]
        by = point[f, 1]
        jx0 = min(max(_cell((min(ax, bx) - x0) / h, NX), 0), NX - 1)
        jx1 = min(max(_cell((max(ax, bx) - x0) / h, NX), 0), NX - 1)
        jy0 = min(max(_cell((min(ay, by) - y0) / h, NY), 0), NY - 1)
        jy1 = min(max(_cell((max(ay, by) - y0) / h, NY), 0), NY - 1)
        for ix in range(jx0, jx1 + 1):
            for iy in range(jy0, jy1 + 1):
                c = ix * NY + iy
                if not fill:
                    counts[c + 1] += 1
                    continue
                k = counts[c]
                counts[c] += 1
                ent_id[k] = e
                ent_pt[k, 0] = ax
                ent_pt[k, 1] = ay
                ent_pt[k, 2] = bx
                ent_pt[k, 3] = by
                # The entry's row, and whether it is in the first column / row of the edge.
                ent_code[k] = 4 * iy + (2 if ix == jx0 else 0) + (1 if iy == jy0 else 0)


@njit
def build_grid(point, nxt, x0, y0, h, NX, NY):
    """A uniform grid of cells h [m] wide from (x0, y0), NX by NY: for each cell (row-major,
    cell ix * NY + iy) the edges whose bounding box reaches it. Returns (cell_start, ent_id,
    ent_pt, ring, ent_code): the edges of cell c are ent_id[cell_start[c]:cell_start[c +
    1]], ent_pt their end points, ent_code 4 * the cell's row + 2 (the edge's first column)
    + 1 (its first row), so that a query over a block of cells takes each edge once, in
    the first cell of the block it is filed in; ring, per cell, how many cells away the
    nearest cell with an edge is."""
    cells = NX * NY
    start = np.zeros(cells + 1, dtype=np.int64)
    _file_edges(point, nxt, x0, y0, h, NX, NY, start, np.empty(0, dtype=np.int64),
                np.empty((0, 4)), np.empty(0, dtype=np.int64))  # fmt: skip
    for c in range(cells):
        start[c + 1] += start[c]
    total = start[cells]
    ent_id = np.empty(total, dtype=np.int64)
    ent_pt = np.empty((total, 4))
    ent_code = np.empty(total, dtype=np.int64)
    cursor = start.copy()
    if total > 0:
        _file_edges(point, nxt, x0, y0, h, NX, NY, cursor, ent_id, ent_pt, ent_code)
    # ring[c]: the Chebyshev distance (in cells) from c to the nearest cell with an edge
    # (two chamfer sweeps, exact for that metric).
    big = NX + NY + 2
    ring = np.empty(cells, dtype=np.int64)
    for c in range(cells):
        ring[c] = 0 if start[c + 1] > start[c] else big
    for ix in range(NX):
        for iy in range(NY):
            c = ix * NY + iy
            for jx, jy in ((ix - 1, iy - 1), (ix - 1, iy), (ix - 1, iy + 1), (ix, iy - 1)):
                if 0 <= jx < NX and 0 <= jy < NY:
                    ring[c] = min(ring[c], ring[jx * NY + jy] + 1)
    for ix in range(NX - 1, -1, -1):
        for iy in range(NY - 1, -1, -1):
            c = ix * NY + iy
            for jx, jy in ((ix + 1, iy + 1), (ix + 1, iy), (ix + 1, iy - 1), (ix, iy + 1)):
                if 0 <= jx < NX and 0 <= jy < NY:
                    ring[c] = min(ring[c], ring[jx * NY + jy] + 1)
    return start, ent_id, ent_pt, ring, ent_code


def _polygon_lines(P, V, radius, max_speed, tau, point, unit_dir, convex, nxt, prev, tree, grid,
                   tasks):  # fmt: skip
    """RVO2's obstacle rows of every agent, from the obstacle neighbours of
    :func:`neighbor_lists` (same ``tree``, ``grid``): rows[start[i]:start[i + 1]] are agent
    i's, each (normal x, normal y, offset).

    ``tasks`` runs of consecutive agents share the work out, each writing its rows into a
    region of its own (a run whose rows overflow it is redone once the row counts are
    known); then the regions are joined. The same answer for any number of tasks."""
    n = P.shape[0]
    T = max(1, min(tasks, n))
    cap = max(64, 4 * ((n + T - 1) // T))
    region = np.empty((T, cap, 3))
    cnt = np.zeros(n, dtype=np.int64)
    need = np.zeros(T, dtype=np.int64)
    for t in prange(T):
        need[t] = _lines_of_run(P, V, radius, max_speed, tau, point, unit_dir, convex, nxt, prev,
                                tree, grid, t * n // T, (t + 1) * n // T, cnt, region[t],
                                0)  # fmt: skip
    return _join_runs(P, V, radius, max_speed, tau, point, unit_dir, convex, nxt, prev, tree,
                      grid, cnt, region, need)  # fmt: skip


@njit
def _join_runs(P, V, radius, max_speed, tau, point, unit_dir, convex, nxt, prev, tree, grid, cnt,
               region, need):  # fmt: skip
    """:func:`polygon_lines`'s (start, rows) from its runs' regions (``region[t]``: run t's
    rows, ``need[t]`` of them; a run that overflowed its region is redone into the rows).
    The agents are the first ``cnt.shape[0]`` bodies of P (after them may come others)."""
    n = cnt.shape[0]
    T = region.shape[0]
    cap = region.shape[1]
    start = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        start[i + 1] = start[i] + cnt[i]
    rows = np.empty((start[n], 3))
    for t in range(T):
        lo = t * n // T
        if need[t] <= cap:
            rows[start[lo] : start[lo] + need[t]] = region[t, : need[t]]
        else:
            _lines_of_run(P, V, radius, max_speed, tau, point, unit_dir, convex, nxt, prev, tree,
                          grid, lo, (t + 1) * n // T, cnt, rows, start[lo])  # fmt: skip
    return start, rows


@njit
def _lines_of_run(P, V, radius, max_speed, tau, point, unit_dir, convex, nxt, prev, tree, grid,
                  lo, hi, cnt, out, at):  # fmt: skip
    """:func:`polygon_lines` of agents lo..hi - 1: their row counts into cnt, their rows
    into out[at:] while it has room; returns how many rows they have."""
    nb_start, ids = neighbor_lists(P[lo:hi], radius[lo:hi], max_speed[lo:hi], tau, point, nxt,
                                   tree, grid)  # fmt: skip
    w = 1
    for i in range(hi - lo):
        w = max(w, nb_start[i + 1] - nb_start[i])
    lp = np.empty((w, 2))
    ld = np.empty((w, 2))
    u = at
    for i in range(lo, hi):
        c = nb_start[i - lo + 1] - nb_start[i - lo]
        k = 0
        if c > 0:
            k = agent_obstacle_lines(P[i, 0], P[i, 1], V[i, 0], V[i, 1], radius[i], tau, point,
                                     unit_dir, convex, nxt, prev,
                                     ids[nb_start[i - lo] : nb_start[i - lo + 1]], c, lp,
                                     ld)  # fmt: skip
        cnt[i] = k
        for j in range(k):
            if u + j < out.shape[0]:
                nx = -ld[j, 1]
                ny = ld[j, 0]
                out[u + j, 0] = nx
                out[u + j, 1] = ny
                out[u + j, 2] = nx * lp[j, 0] + ny * lp[j, 1]
        u += k
    return u - at


#: The same kernel on one thread and over all of numba's threads (one answer).
polygon_lines = njit(_polygon_lines)
polygon_lines_parallel = njit(parallel=True)(_polygon_lines)
#: Inlined into a caller's body (its twin decides whether the runs are parallel).
polygon_lines_inline = njit(inline="always")(_polygon_lines)


@njit
def insert_rows(normals, offsets, L, start, rows):
    """normals (n, K, d) and offsets (n, K) with agent i's rows rows[start[i]:start[i + 1]]
    ((normal, offset) each) in k new columns after the first L, k the most any agent has
    (padding, N = 0 and b = -1, after an agent's own). Returns (normals, offsets, k)."""
    n, K, d = normals.shape
    k = 0
    for i in range(n):
        k = max(k, start[i + 1] - start[i])
    N = np.empty((n, K + k, d))
    b = np.empty((n, K + k))
    N[:, :L] = normals[:, :L]
    b[:, :L] = offsets[:, :L]
    N[:, L + k :] = normals[:, L:]
    b[:, L + k :] = offsets[:, L:]
    for i in range(n):
        r = start[i]
        for j in range(L, L + k):
            if r < start[i + 1]:
                for a in range(d):
                    N[i, j, a] = rows[r, a]
                b[i, j] = rows[r, d]
                r += 1
            else:
                for a in range(d):
                    N[i, j, a] = 0.0
                b[i, j] = -1.0
    return N, b, k


# ------------------------------------------------------------------------------ 3D


@njit
def closest_on_triangle(px, py, pz, a, b, c):
    """Point of triangle abc nearest p (Ericson, Real-Time Collision Detection 5.1.5)."""
    abx = b[0] - a[0]
    aby = b[1] - a[1]
    abz = b[2] - a[2]
    acx = c[0] - a[0]
    acy = c[1] - a[1]
    acz = c[2] - a[2]
    apx = px - a[0]
    apy = py - a[1]
    apz = pz - a[2]
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return a[0], a[1], a[2]
    bpx = px - b[0]
    bpy = py - b[1]
    bpz = pz - b[2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return b[0], b[1], b[2]
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return a[0] + v * abx, a[1] + v * aby, a[2] + v * abz
    cpx = px - c[0]
    cpy = py - c[1]
    cpz = pz - c[2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return c[0], c[1], c[2]
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return a[0] + w * acx, a[1] + w * acy, a[2] + w * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return b[0] + w * (c[0] - b[0]), b[1] + w * (c[1] - b[1]), b[2] + w * (c[2] - b[2])
    den = 1.0 / (va + vb + vc)
    v = vb * den
    w = vc * den
    return a[0] + abx * v + acx * w, a[1] + aby * v + acy * w, a[2] + abz * v + acz * w


@njit
def polytope_gap(px, py, pz, tri, t0, t1, planes, h0, h1):
    """Signed distance from p to a convex polytope [m] and the unit normal pointing from
    the polytope to p: outside, through the nearest point of its boundary triangles
    tri[t0:t1]; inside (negative), the face plane planes[h0:h1] nearest (a.x <= d form)."""
    worst = -np.inf
    wk = h0
    for k in range(h0, h1):
        s = planes[k, 0] * px + planes[k, 1] * py + planes[k, 2] * pz - planes[k, 3]
        if s > worst:
            worst = s
            wk = k
    if worst <= 0.0:
        return worst, planes[wk, 0], planes[wk, 1], planes[wk, 2]
    best = np.inf
    bx = 0.0
    by = 0.0
    bz = 0.0
    for t in range(t0, t1):
        qx, qy, qz = closest_on_triangle(px, py, pz, tri[t, 0], tri[t, 1], tri[t, 2])
        d2 = (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2
        if d2 < best:
            best = d2
            bx = px - qx
            by = py - qy
            bz = pz - qz
    d = math.sqrt(best)
    if d <= 0.0:
        return 0.0, planes[wk, 0], planes[wk, 1], planes[wk, 2]
    return d, bx / d, by / d, bz / d


@njit
def polytope_rows(P, radius, max_speed, tau, dt, margin, tri, tri_start, planes, plane_start,
                  centers, bound, ground, out_N, out_b, out_count):  # fmt: skip
    """One half-space per polytope within range, plus the ground (z >= ground) when finite.

    Through the point q of the polytope nearest the agent (gap d, normal u from q to the
    agent): ``u . v >= (R - d) / tau`` when clear (R = radius + margin), else
    ``(R - d) / dt`` (push out within one step, as RVO2 does for a collision). Returns the
    largest number of rows needed (the caller grows K when it exceeds it).
    """
    n = P.shape[0]
    K = out_N.shape[1]
    Q = centers.shape[0]
    need = 0
    for i in range(n):
        R = radius[i] + margin
        reach = tau * max_speed[i] + R
        cnt = 0
        if math.isfinite(ground):
            d = P[i, 2] - ground
            if d <= reach:
                if cnt < K:
                    out_N[i, cnt, 0] = 0.0
                    out_N[i, cnt, 1] = 0.0
                    out_N[i, cnt, 2] = 1.0
                    out_b[i, cnt] = (R - d) / (tau if d > R else dt)
                cnt += 1
        for q in range(Q):
            cx = P[i, 0] - centers[q, 0]
            cy = P[i, 1] - centers[q, 1]
            cz = P[i, 2] - centers[q, 2]
            if math.sqrt(cx * cx + cy * cy + cz * cz) - bound[q] > reach:
                continue
            d, ux, uy, uz = polytope_gap(P[i, 0], P[i, 1], P[i, 2], tri, tri_start[q],
                                         tri_start[q + 1], planes, plane_start[q],
                                         plane_start[q + 1])  # fmt: skip
            if d > reach:
                continue
            if cnt < K:
                out_N[i, cnt, 0] = ux
                out_N[i, cnt, 1] = uy
                out_N[i, cnt, 2] = uz
                out_b[i, cnt] = (R - d) / (tau if d > R else dt)
            cnt += 1
        need = max(need, cnt)
        for k in range(min(cnt, K), K):
            out_N[i, k, 0] = 0.0
            out_N[i, k, 1] = 0.0
            out_N[i, k, 2] = 0.0
            out_b[i, k] = -1.0
        out_count[i] = cnt
    return need


# ---------------------------------------------------------------- collision checks


@njit
def _seg_seg_dist2_2d(ax, ay, bx, by, cx, cy, dx, dy):
    """Squared distance between segments a-b and c-d in the plane."""
    d1 = _det(bx - ax, by - ay, cx - ax, cy - ay)
    d2 = _det(bx - ax, by - ay, dx - ax, dy - ay)
    d3 = _det(dx - cx, dy - cy, ax - cx, ay - cy)
    d4 = _det(dx - cx, dy - cy, bx - cx, by - cy)
    if ((d1 > 0.0 and d2 < 0.0) or (d1 < 0.0 and d2 > 0.0)) and (
        (d3 > 0.0 and d4 < 0.0) or (d3 < 0.0 and d4 > 0.0)
    ):
        return 0.0
    best = dist_sq_point_segment(cx, cy, dx, dy, ax, ay)
    best = min(best, dist_sq_point_segment(cx, cy, dx, dy, bx, by))
    best = min(best, dist_sq_point_segment(ax, ay, bx, by, cx, cy))
    return min(best, dist_sq_point_segment(ax, ay, bx, by, dx, dy))


@njit
def edge_contacts(P, V, dt, radius, ea, eb, agent_idx, edge_idx, out_ratio):
    """Smallest distance / radius over the step between agent motions and edges, for the
    candidate pairs (agent_idx[k], edge_idx[k]); out_ratio (k,)."""
    for k in range(agent_idx.shape[0]):
        i = agent_idx[k]
        e = edge_idx[k]
        d2 = _seg_seg_dist2_2d(P[i, 0], P[i, 1], P[i, 0] + V[i, 0] * dt, P[i, 1] + V[i, 1] * dt,
                               ea[e, 0], ea[e, 1], eb[e, 0], eb[e, 1])  # fmt: skip
        out_ratio[k] = math.sqrt(d2) / radius[i]


@njit
def point_in_polygon(x, y, verts, v0, v1):
    """Even-odd test of (x, y) against the closed ring verts[v0:v1]."""
    inside = False
    j = v1 - 1
    for i in range(v0, v1):
        yi = verts[i, 1]
        yj = verts[j, 1]
        if (yi > y) != (yj > y):
            xc = verts[i, 0] + (y - yi) * (verts[j, 0] - verts[i, 0]) / (yj - yi)
            if x < xc:
                inside = not inside
        j = i
    return inside


@njit
def polytope_contacts(P, V, dt, radius, tri, tri_start, planes, plane_start, agent_idx, poly_idx,
                      out_ratio):  # fmt: skip
    """Smallest gap / radius over the step between agent motions and polytopes (0 when
    inside) for candidate pairs; the gap along a straight motion is convex in time, so a
    golden-section search finds its minimum (to ~1e-12 of the step)."""
    g = 0.5 * (math.sqrt(5.0) - 1.0)
    for k in range(agent_idx.shape[0]):
        i = agent_idx[k]
        q = poly_idx[k]
        lo = 0.0
        hi = dt
        best = np.inf
        for t in (0.0, dt):
            d, _a, _b, _c = polytope_gap(P[i, 0] + V[i, 0] * t, P[i, 1] + V[i, 1] * t,
                                         P[i, 2] + V[i, 2] * t, tri, tri_start[q],
                                         tri_start[q + 1], planes, plane_start[q],
                                         plane_start[q + 1])  # fmt: skip
            best = min(best, d)
        speed = math.sqrt(V[i, 0] ** 2 + V[i, 1] ** 2 + V[i, 2] ** 2)
        if best - speed * dt > radius[i]:
            # Cannot touch within the step: the end points' gap stands for the minimum
            # (exact whenever it matters, i.e. below contact distance).
            out_ratio[k] = best / radius[i]
            continue
        x1 = hi - g * (hi - lo)
        x2 = lo + g * (hi - lo)
        f1, _a, _b, _c = polytope_gap(P[i, 0] + V[i, 0] * x1, P[i, 1] + V[i, 1] * x1,
                                      P[i, 2] + V[i, 2] * x1, tri, tri_start[q], tri_start[q + 1],
                                      planes, plane_start[q], plane_start[q + 1])  # fmt: skip
        f2, _a, _b, _c = polytope_gap(P[i, 0] + V[i, 0] * x2, P[i, 1] + V[i, 1] * x2,
                                      P[i, 2] + V[i, 2] * x2, tri, tri_start[q], tri_start[q + 1],
                                      planes, plane_start[q], plane_start[q + 1])  # fmt: skip
        for _ in range(60):
            if f1 < f2:
                hi = x2
                x2 = x1
                f2 = f1
                x1 = hi - g * (hi - lo)
                f1, _a, _b, _c = polytope_gap(P[i, 0] + V[i, 0] * x1, P[i, 1] + V[i, 1] * x1,
                                              P[i, 2] + V[i, 2] * x1, tri, tri_start[q],
                                              tri_start[q + 1], planes, plane_start[q],
                                              plane_start[q + 1])  # fmt: skip
            else:
                lo = x1
                x1 = x2
                f1 = f2
                x2 = lo + g * (hi - lo)
                f2, _a, _b, _c = polytope_gap(P[i, 0] + V[i, 0] * x2, P[i, 1] + V[i, 1] * x2,
                                              P[i, 2] + V[i, 2] * x2, tri, tri_start[q],
                                              tri_start[q + 1], planes, plane_start[q],
                                              plane_start[q + 1])  # fmt: skip
        best = min(best, f1, f2)
        out_ratio[k] = max(best, 0.0) / radius[i]


@njit
def polygon_contacts(P, V, dt, radius, verts, v_start, closed, agent_idx, poly_idx, out_ratio):
    """Smallest distance / radius over the step between agent motions and polygons (their
    edges; 0 when the agent starts inside a closed one) for candidate pairs; out_ratio (k,)."""
    for k in range(agent_idx.shape[0]):
        i = agent_idx[k]
        q = poly_idx[k]
        v0 = v_start[q]
        v1 = v_start[q + 1]
        ax = P[i, 0]
        ay = P[i, 1]
        bx = ax + V[i, 0] * dt
        by = ay + V[i, 1] * dt
        best = np.inf
        last = v1 if closed[q] else v1 - 1
        for e in range(v0, last):
            f = e + 1 if e + 1 < v1 else v0
            d2 = _seg_seg_dist2_2d(
                ax, ay, bx, by, verts[e, 0], verts[e, 1], verts[f, 0], verts[f, 1]
            )
            if d2 < best:
                best = d2
        if closed[q] and v1 - v0 >= 3 and point_in_polygon(ax, ay, verts, v0, v1):
            best = 0.0
        out_ratio[k] = math.sqrt(best) / radius[i]


@njit
def solid_cells(lo, hi, solid, x0, y0, h, NX, NY, cap):
    """Per cell of the edge grid (:func:`build_grid`'s origin, cell size and shape), the
    solid (closed, >= 3 vertices) polygons whose bounding box ``lo``/``hi`` (Q, 2) reaches
    it: polygons ids[start[c]:start[c + 1]] of cell c. More than ``cap`` entries in all
    (many large overlapping polygons): one list of every solid polygon instead, for every
    cell (``start`` then has 2 entries)."""
    Q = solid.shape[0]
    cells = NX * NY
    total = 0
    for q in range(Q):
        if solid[q]:
            jx0 = min(max(_cell((lo[q, 0] - x0) / h, NX), 0), NX - 1)
            jx1 = min(max(_cell((hi[q, 0] - x0) / h, NX), 0), NX - 1)
            jy0 = min(max(_cell((lo[q, 1] - y0) / h, NY), 0), NY - 1)
            jy1 = min(max(_cell((hi[q, 1] - y0) / h, NY), 0), NY - 1)
            total += (jx1 - jx0 + 1) * (jy1 - jy0 + 1)
    if total > cap:
        ids = np.empty(Q, dtype=np.int64)
        k = 0
        for q in range(Q):
            if solid[q]:
                ids[k] = q
                k += 1
        start = np.zeros(2, dtype=np.int64)
        start[1] = k
        return start, ids[:k]
    start = np.zeros(cells + 1, dtype=np.int64)
    ids = np.empty(total, dtype=np.int64)
    for fill in range(2):
        for q in range(Q):
            if not solid[q]:
                continue
            jx0 = min(max(_cell((lo[q, 0] - x0) / h, NX), 0), NX - 1)
            jx1 = min(max(_cell((hi[q, 0] - x0) / h, NX), 0), NX - 1)
            jy0 = min(max(_cell((lo[q, 1] - y0) / h, NY), 0), NY - 1)
            jy1 = min(max(_cell((hi[q, 1] - y0) / h, NY), 0), NY - 1)
            for ix in range(jx0, jx1 + 1):
                for iy in range(jy0, jy1 + 1):
                    c = ix * NY + iy
                    if fill == 0:
                        start[c + 1] += 1
                    else:
                        ids[start[c]] = q
                        start[c] += 1
        if fill == 0:
            for c in range(cells):
                start[c + 1] += start[c]
        else:  # start[c] moved to where cell c's list ends: shift back
            for c in range(cells, 0, -1):
                start[c] = start[c - 1]
            start[0] = 0
    return start, ids


@njit
def polygon_touching(P, radius, grid, owner, lo, hi, cell_start_q, cell_q, out):
    """out[i]: whether the disc of ``radius[i]`` at P[i] touches a polygon edge (distance
    < radius (1 - 1e-9), open polylines included) or lies inside a solid polygon -- the
    answer of :class:`solver.obstacles.ShapeContacts` at zero velocity (``gap / radius <
    1 - 1e-9``; a radius that is not positive and finite, or a position that is not
    finite, touches nothing).

    ``grid``: :meth:`solver.obstacles.ObstacleSet2D.kernel_args`'s (any cell size: the
    cells covering [P - r, P + r] are visited). ``owner`` (m,): the polygon of each edge;
    ``lo``/``hi`` (Q, 2): polygons' bounding boxes; ``cell_start_q``/``cell_q``:
    :func:`solid_cells` of the same grid. Inside: an even-odd ray cast to +x with
    :func:`point_in_polygon`'s crossing rule, per polygon whose box holds the point (so
    that overlapping polygons do not cancel), over that polygon's edges filed in the
    agent's row of cells from its column to the box's last, each taken once (in its first
    column, or the agent's column if it starts left of it)."""
    grid_f, grid_i, cell_start, ent_id, ent_pt, ring, ent_code = grid
    x0 = grid_f[0]
    y0 = grid_f[1]
    h = grid_f[2]
    NX = grid_i[0]
    NY = grid_i[1]
    shared = cell_start_q.shape[0] == 2
    for a in range(P.shape[0]):
        out[a] = False
        px = P[a, 0]
        py = P[a, 1]
        r = radius[a]
        if not (NX > 0 and r > 0.0 and math.isfinite(r) and math.isfinite(px)
                and math.isfinite(py)):  # fmt: skip
            continue
        lim = r * (1.0 - 1e-9)
        lim_sq = lim * lim
        reach = r * (1.0 + 1e-9) + grid_f[3]
        fx = _cell((px - x0) / h, NX)
        fy = _cell((py - y0) / h, NY)
        in_grid = 0 <= fx < NX and 0 <= fy < NY
        hit = False
        # 1. An edge within the radius (none when no edge is filed within ring cells).
        if not (in_grid and (ring[fx * NY + fy] - 2) * h > reach):
            ix0 = max(_cell((px - reach - x0) / h, NX), 0)
            ix1 = min(_cell((px + reach - x0) / h, NX), NX - 1)
            iy0 = max(_cell((py - reach - y0) / h, NY), 0)
            iy1 = min(_cell((py + reach - y0) / h, NY), NY - 1)
            if iy1 >= iy0:
                for ix in range(ix0, ix1 + 1):
                    for k in range(cell_start[ix * NY + iy0], cell_start[ix * NY + iy1 + 1]):
                        d = dist_sq_point_segment(ent_pt[k, 0], ent_pt[k, 1], ent_pt[k, 2],
                                                  ent_pt[k, 3], px, py)  # fmt: skip
                        if d < lim_sq:
                            hit = True
                            break
                    if hit:
                        break
        # 2. Inside a solid polygon (the grid covers every polygon's box).
        if not hit and in_grid:
            c = 0 if shared else fx * NY + fy
            for j in range(cell_start_q[c], cell_start_q[c + 1]):
                q = cell_q[j]
                if not (lo[q, 0] <= px <= hi[q, 0] and lo[q, 1] <= py <= hi[q, 1]):
                    continue
                last = min(_cell((hi[q, 0] - x0) / h, NX), NX - 1)
                odd = False
                for ix in range(fx, last + 1):
                    cc = ix * NY + fy
                    for k in range(cell_start[cc], cell_start[cc + 1]):
                        if owner[ent_id[k]] != q or (ix != fx and (ent_code[k] & 2) == 0):
                            continue
                        ax = ent_pt[k, 0]
                        ay = ent_pt[k, 1]
                        bx = ent_pt[k, 2]
                        by = ent_pt[k, 3]
                        # point_in_polygon's test of the edge a -> b (its j -> i).
                        if (by > py) != (ay > py):
                            xc = bx + (py - by) * (ax - bx) / (ay - by)
                            if px < xc:
                                odd = not odd
                if odd:
                    hit = True
                    break
        out[a] = hit


@njit(inline="always")
def _first_touch_segment(px, py, vx, vy, lim, ax, ay, bx, by, tmax):
    """The first time in [0, tmax] at which the centre p + v t, approaching, comes within
    ``lim`` of the segment a-b (0 when it already is; inf when it does not): the earlier
    of the end points' circles (a quadratic) and the two lines parallel to the segment at
    ``lim`` (the interior, where the foot of the perpendicular lies on the segment;
    entering the band across an end meets that end's circle first)."""
    best = np.inf
    lim_sq = lim * lim
    # The direction of motion and the speed, without overflow (|v|^2 can be inf).
    m = max(abs(vx), abs(vy))
    if m > 0.0:
        ux = vx / m
        uy = vy / m
        w = math.sqrt(ux * ux + uy * uy)
        ux /= w
        uy /= w
        speed = m * w
        for k in range(2):
            qx = (px - ax) if k == 0 else (px - bx)
            qy = (py - ay) if k == 0 else (py - by)
            b = qx * ux + qy * uy  # approaching the end when < 0
            cr = qx * uy - qy * ux  # the miss distance of the line of motion
            disc = lim_sq - cr * cr
            if b < 0.0 and disc >= 0.0:
                # The distance along the motion to the circle: the smaller root of
                # s^2 + 2 b s + c = 0, in the form without cancellation.
                c = qx * qx + qy * qy - lim_sq
                t = (c / (-b + math.sqrt(disc)) if c > 0.0 else 0.0) / speed
                if t < best:
                    best = t
    ex = bx - ax
    ey = by - ay
    L = math.sqrt(ex * ex + ey * ey)
    if L > 0.0:
        nx = -ey / L
        ny = ex / L
        s0 = (px - ax) * nx + (py - ay) * ny
        sv = vx * nx + vy * ny
        if s0 * sv < 0.0:
            t = max(abs(s0) - lim, 0.0) / abs(sv)
            u = ((px + vx * t - ax) * ex + (py + vy * t - ay) * ey) / (L * L)
            if 0.0 <= u <= 1.0 and t < best:
                best = t
    return best if best <= tmax else np.inf


def _polygon_horizons(P, V, radius, horizon, short, claims, weaker, grid, owner, lo, hi,
                      cell_start_q, cell_q, out_h, out_status, tasks):  # fmt: skip
    """The safe-horizon check of answers V among polygons, in place: out_h[i] (the answer's
    safe horizon) becomes at most the first time [s] within ``horizon`` at which the disc
    of ``radius[i]`` at P[i] moving at V[i] (0 when not finite) reaches a polygon edge, and
    an answer whose status is one of ``claims`` (codes) becomes ``weaker`` when that time
    is below ``short`` [s]. ``tasks`` runs of consecutive agents share the work out.

    Contact is :class:`solver.obstacles.ShapeContacts`'s rule: nearer than radius (1 -
    1e-9) to an edge, or inside a solid polygon (a motion that only grazes the full
    radius, as an answer on a row's line does, is none). The time: 0 for an agent that
    touches a shape at the start (:func:`polygon_touching`, with its arguments ``owner``
    ... ``cell_q``; an agent outside the solid ones enters one only across an edge); else
    exact, when the centre first comes within the full radius of an edge that the motion
    then comes nearer than the rule's distance to (never later than the rule's contact),
    the earliest over the edges filed
    in the grid's cells that the swept disc's bounding box covers (each taken once, in
    the first cell of that block it is filed in) of :func:`_first_touch_segment`.
    ``grid``: :meth:`solver.obstacles.ObstacleSet2D.kernel_args`'s (any cell size). A
    radius that is not positive and finite, or a position that is not finite, touches
    nothing."""
    n = P.shape[0]
    T = max(1, min(tasks, n))
    touch = np.zeros(n, dtype=np.bool_)
    for t in prange(T):
        a0 = t * n // T
        a1 = (t + 1) * n // T
        polygon_touching(P[a0:a1], radius[a0:a1], grid, owner, lo, hi, cell_start_q, cell_q,
                         touch[a0:a1])  # fmt: skip
        _horizons_of_run(P, V, radius, horizon, short, claims, weaker, grid, touch, a0, a1,
                         out_h, out_status)  # fmt: skip


@njit
def _horizons_of_run(P, V, radius, horizon, short, claims, weaker, grid, touch, a0, a1, out_h,
                     out_status):  # fmt: skip
    """:func:`polygon_horizons` of agents a0..a1 - 1 (``touch``: whether each touches a
    shape at the start)."""
    grid_f, grid_i, cell_start, ent_id, ent_pt, ring, ent_code = grid
    x0 = grid_f[0]
    y0 = grid_f[1]
    h = grid_f[2]
    NX = grid_i[0]
    NY = grid_i[1]
    for a in range(a0, a1):
        px = P[a, 0]
        py = P[a, 1]
        vx = V[a, 0]
        vy = V[a, 1]
        if not (math.isfinite(vx) and math.isfinite(vy)):
            vx = 0.0
            vy = 0.0
        r = radius[a]
        best = np.inf
        if touch[a]:
            best = 0.0
        elif NX > 0 and r > 0.0 and math.isfinite(r) and math.isfinite(px) and math.isfinite(py):
            lim = r * (1.0 - 1e-9)
            pad = r * (1.0 + 1e-9) + grid_f[3]
            qx = px + vx * horizon
            qy = py + vy * horizon
            fx = _cell((px - x0) / h, NX)
            fy = _cell((py - y0) / h, NY)
            # The sweep's bounding box (an edge whose box misses it is not reached); none
            # when no edge is filed within ring cells of the agent's.
            sweep = math.sqrt(vx * vx + vy * vy) * horizon + pad
            far = 0 <= fx < NX and 0 <= fy < NY and (ring[fx * NY + fy] - 2) * h > sweep
            bx0 = min(px, qx) - pad
            bx1 = max(px, qx) + pad
            by0 = min(py, qy) - pad
            by1 = max(py, qy) + pad
            ix0 = max(_cell((bx0 - x0) / h, NX), 0)
            ix1 = -1 if far else min(_cell((bx1 - x0) / h, NX), NX - 1)
            iy0 = max(_cell((by0 - y0) / h, NY), 0)
            iy1 = min(_cell((by1 - y0) / h, NY), NY - 1)
            if iy1 < iy0:
                ix1 = -1
            for ix in range(ix0, ix1 + 1):
                for k in range(cell_start[ix * NY + iy0], cell_start[ix * NY + iy1 + 1]):
                    code = ent_code[k]
                    if not (
                        (((code & 2) != 0) | (ix == ix0))
                        & (((code & 1) != 0) | (code >> 2 == iy0))
                        & (min(ent_pt[k, 0], ent_pt[k, 2]) <= bx1)
                        & (max(ent_pt[k, 0], ent_pt[k, 2]) >= bx0)
                        & (min(ent_pt[k, 1], ent_pt[k, 3]) <= by1)
                        & (max(ent_pt[k, 1], ent_pt[k, 3]) >= by0)
                    ):
                        continue
                    # Contact by the rule (nearer than lim); its time at the full radius.
                    t = _first_touch_segment(px, py, vx, vy, lim, ent_pt[k, 0], ent_pt[k, 1],
                                             ent_pt[k, 2], ent_pt[k, 3], horizon)  # fmt: skip
                    if t < best:
                        best = min(t, _first_touch_segment(px, py, vx, vy, r, ent_pt[k, 0],
                                                           ent_pt[k, 1], ent_pt[k, 2],
                                                           ent_pt[k, 3], horizon))  # fmt: skip
        if best < out_h[a]:
            out_h[a] = best
        if best < short:
            for c in claims:
                if out_status[a] == c:
                    out_status[a] = weaker


#: The same kernel on one thread and over all of numba's threads (one answer).
polygon_horizons = njit(_polygon_horizons)
polygon_horizons_parallel = njit(parallel=True)(_polygon_horizons)
#: Inlined into a caller's body (its twin decides whether the runs are parallel).
polygon_horizons_inline = njit(inline="always")(_polygon_horizons)


# ------------------------------------------------------- RVO2's obstacle tree building


@njit
def best_split(obs, point, nxt):
    """Index into obs of the edge whose line splits the others best (RVO2's
    buildObstacleTreeRecursive: smallest (max, min) of the two sides, first on ties)."""
    m = obs.shape[0]
    min_l = m
    min_r = m
    best = 0
    for i in range(m):
        a = obs[i]
        b = nxt[a]
        ls = 0
        rs = 0
        for j in range(m):
            if i == j:
                continue
            c = obs[j]
            d = nxt[c]
            l1 = left_of(
                point[a, 0], point[a, 1], point[b, 0], point[b, 1], point[c, 0], point[c, 1]
            )
            l2 = left_of(
                point[a, 0], point[a, 1], point[b, 0], point[b, 1], point[d, 0], point[d, 1]
            )
            if l1 >= -RVO_EPSILON and l2 >= -RVO_EPSILON:
                ls += 1
            elif l1 <= RVO_EPSILON and l2 <= RVO_EPSILON:
                rs += 1
            else:
                ls += 1
                rs += 1
            hi = max(ls, rs)
            lo = min(ls, rs)
            bh = max(min_l, min_r)
            bl = min(min_l, min_r)
            if hi > bh or (hi == bh and lo >= bl):
                break
        hi = max(ls, rs)
        lo = min(ls, rs)
        bh = max(min_l, min_r)
        bl = min(min_l, min_r)
        if hi < bh or (hi == bh and lo < bl):
            min_l = ls
            min_r = rs
            best = i
    return best


@njit
def classify_edges(obs, split, point, nxt, out_side, out_t):
    """Side of every edge of obs against the line of obs[split]: 0 left, 1 right, 2 split
    with its first vertex left, 3 split with it right (out_t: where, along the edge)."""
    a = obs[split]
    b = nxt[a]
    ex = point[b, 0] - point[a, 0]
    ey = point[b, 1] - point[a, 1]
    for j in range(obs.shape[0]):
        out_side[j] = -1
        if j == split:
            continue
        c = obs[j]
        d = nxt[c]
        l1 = left_of(point[a, 0], point[a, 1], point[b, 0], point[b, 1], point[c, 0], point[c, 1])
        l2 = left_of(point[a, 0], point[a, 1], point[b, 0], point[b, 1], point[d, 0], point[d, 1])
        if l1 >= -RVO_EPSILON and l2 >= -RVO_EPSILON:
            out_side[j] = 0
        elif l1 <= RVO_EPSILON and l2 <= RVO_EPSILON:
            out_side[j] = 1
        else:
            out_t[j] = _det(ex, ey, point[c, 0] - point[a, 0], point[c, 1] - point[a, 1]) / _det(
                ex, ey, point[c, 0] - point[d, 0], point[c, 1] - point[d, 1]
            )
            out_side[j] = 2 if l1 > 0.0 else 3
