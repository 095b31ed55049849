"""Compiled per-step helpers of the simulator."""

from __future__ import annotations

import math

from .._jit import njit


@njit
def right_turn(pref, pos, idx, angle, reach):
    """Turn pref[i] right by angle[i] [rad] (its horizontal part) where a neighbour
    within ``reach`` [m] lies ahead of it (in place)."""
    n, J = idx.shape
    d = pos.shape[1]
    r2 = reach * reach
    for i in range(n):
        hit = False
        for j in range(J):
            k = idx[i, j]
            if k < 0:
                break
            dot = 0.0
            dist2 = 0.0
            for a in range(d):
                rel = pos[k, a] - pos[i, a]
                dot += rel * pref[i, a]
                dist2 += rel * rel
            if dot > 0.0 and dist2 < r2:
                hit = True
                break
        if hit:
            c = math.cos(angle[i])
            s = math.sin(angle[i])
            x = pref[i, 0]
            y = pref[i, 1]
            pref[i, 0] = c * x + s * y
            pref[i, 1] = -s * x + c * y


@njit
def nearest_ratio(pos, idx, radii):
    """Smallest distance / sum of radii between each agent and its nearest neighbour."""
    n = idx.shape[0]
    d = pos.shape[1]
    best = math.inf
    if idx.shape[1] == 0:
        return best
    for i in range(n):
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
