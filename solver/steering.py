"""The steering policy: where each agent *wants* to go, before the avoidance.

One definition, used by the simulator (:mod:`solver.sim.engine`, many agents at once)
and by the drone gateway (:mod:`drivers.gateway.loop`, one agent per drone):

* **Goal seeking** (:func:`toward`): the vector to the target, scaled down to the
  preferred speed when longer, so an agent arrives smoothly (as in the RVO2 examples).
* **The right-hand deadlock remedy** (:func:`turn_right`, :func:`turn_angle`,
  :func:`update_blocked`): when a neighbour is within ``reach`` ahead, the preferred
  velocity turns right (its horizontal part, x east / y north) by a base angle plus up to
  a right angle in proportion to how *blocked* the agent is, the share of its preferred
  speed it has not been making, smoothed over a block time. A free agent barely turns; a
  jammed one sidesteps to its right and straightens out once moving, so that symmetric
  jams become roundabouts. Neighbours holding at their goals (``parked``) are not traffic
  and do not trigger the turn: passing one is the avoidance's job, and a sidestep into a
  row of parked agents blocks the agent further, which turns it further (the late
  arrivals of the 1000-agent circle circled beside their goals that way).

Arrays: positions and velocities ``(n, d)`` [m, m/s], ``d`` 2 or 3 (z up).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ._jit import njit

Array = NDArray[np.float64]

#: The defaults of the right-hand remedy, for the simulator's scenarios, the gateway and
#: the RVO2 drop-in (:mod:`solver.rvo2`): the base turn [rad] and the block time [s].
DEFAULT_RIGHT_HAND_BIAS = 0.1
DEFAULT_BLOCK_TIME = 2.0


def toward(
    target: Array,
    pos: Array,
    speed: Array,
    has_goal: NDArray[np.bool_] | None = None,
    fixed: Array | None = None,
    out: Array | None = None,
) -> Array:
    """Preferred velocities [m/s] toward ``target`` (n, d) from ``pos`` (n, d): the vector
    to it, scaled to ``speed`` (n,) [m/s] when longer (slowing down within one second).

    Rows where ``has_goal`` is False take ``fixed`` instead (agents flying a given
    velocity). ``out`` receives the result when given (the simulator reuses a buffer).
    """
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    n = pos.shape[0]
    res = np.empty_like(pos) if out is None else out
    goal = np.ones(n, dtype=np.bool_) if has_goal is None else has_goal
    _toward(np.ascontiguousarray(target, dtype=np.float64), pos,
            np.ascontiguousarray(speed, dtype=np.float64), goal,
            res if fixed is None else fixed, res)  # fmt: skip
    return res


@njit
def _toward(target, pos, speed, has_goal, fixed, out):  # type: ignore[no-untyped-def]
    for i in range(pos.shape[0]):
        toward_one(i, target, pos, speed, has_goal, fixed, out)


@njit(inline="always")
def toward_one(i, target, pos, speed, has_goal, fixed, out):  # type: ignore[no-untyped-def]
    """Row i of :func:`toward`, into ``out``."""
    d = pos.shape[1]
    if not has_goal[i]:
        for a in range(d):
            out[i, a] = fixed[i, a]
        return
    dist2 = 0.0
    for a in range(d):
        g = target[i, a] - pos[i, a]
        out[i, a] = g
        dist2 += g * g
    dist = math.sqrt(dist2)
    if dist > speed[i]:
        scale = speed[i] / dist
        for a in range(d):
            out[i, a] *= scale


def turn_angle(base: float, blocked: Array) -> Array:
    """The right turn [rad] of each agent: ``base`` [rad] plus up to a right angle as
    ``blocked`` (n,) in [0, 1] grows."""
    out: Array = base + (0.5 * math.pi - base) * blocked
    return out


def update_blocked(blocked: Array, wanted: Array, made: Array, smooth: float) -> Array:
    """The smoothed share of the wanted speed not being made, in [0, 1], updated in place
    and returned.

    Args:
        blocked: the previous value (n,), float64; overwritten.
        wanted: the goal-seeking preferred velocities (n, d) [m/s], before any turn.
        made: the velocities actually flown (or commanded) (n, d) [m/s].
        smooth: the smoothing factor per step, ``min(1, dt / block_time)``.
    """
    _update_blocked(blocked, np.ascontiguousarray(wanted, dtype=np.float64),
                    np.ascontiguousarray(made, dtype=np.float64), float(smooth))  # fmt: skip
    return blocked


@njit
def _update_blocked(blocked, wanted, made, smooth):  # type: ignore[no-untyped-def]
    n, d = made.shape
    for i in range(n):
        w2 = 0.0
        m2 = 0.0
        for a in range(d):
            w2 += wanted[i, a] * wanted[i, a]
            m2 += made[i, a] * made[i, a]
        want = math.sqrt(w2)
        short = 0.0
        if want > 1e-9:
            short = 1.0 - min(max(math.sqrt(m2) / want, 0.0), 1.0)
        blocked[i] += smooth * (short - blocked[i])


def smoothing(dt: float, block_time: float) -> float:
    """The per-step factor of :func:`update_blocked` for a period ``dt`` [s] and a block
    time [s] (0: no smoothing)."""
    return min(1.0, dt / block_time) if block_time > 0 else 1.0


def turn_right(
    pref: Array,
    pos: Array,
    idx: NDArray[np.int64],
    angle: Array,
    reach: float,
    parked: NDArray[np.bool_] | None = None,
) -> Array:
    """``pref`` with row i turned right by ``angle[i]`` [rad] (horizontally) where one of
    its neighbours ``idx[i]`` (indices into ``pos``, -1 padded) lies ahead of it, its
    offset having a positive dot product with ``pref[i]``, within ``reach`` [m]. Agent i
    is at ``pos[i]``: the first ``len(pref)`` rows of ``pos`` are the agents, any further
    rows neighbours only (the gateway's own drone and its beacons). ``parked`` (one per
    row of ``pos``, default none): neighbours holding at their goals, which never count
    as ahead."""
    out = np.array(pref, dtype=np.float64, copy=True)
    P = np.asarray(pos, dtype=np.float64)
    skip = np.zeros(P.shape[0], dtype=np.bool_) if parked is None else np.asarray(parked, np.bool_)
    if skip.shape != (P.shape[0],):
        raise ValueError(f"parked: expected shape ({P.shape[0]},), got {skip.shape}")
    _turn_right(out, P, np.asarray(idx, dtype=np.int64), np.asarray(angle, dtype=np.float64),
                float(reach), skip)  # fmt: skip
    return out


@njit
def _turn_right(pref, pos, idx, angle, reach, parked):  # type: ignore[no-untyped-def]
    """In place; compiled, since the simulator calls it every step for every agent."""
    for i in range(idx.shape[0]):
        turn_one(i, pref, pos, idx, angle[i], reach, parked)


@njit(inline="always")
def turn_one(i, pref, pos, idx, angle, reach, parked):  # type: ignore[no-untyped-def]
    """Row i of :func:`turn_right` in place, turned by ``angle`` [rad] (agent i's)."""
    J = idx.shape[1]
    d = pos.shape[1]
    r2 = reach * reach
    hit = False
    for j in range(J):
        k = idx[i, j]
        if k < 0:
            break
        if parked[k]:
            continue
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
        c = math.cos(angle)
        s = math.sin(angle)
        x = pref[i, 0]
        y = pref[i, 1]
        pref[i, 0] = c * x + s * y
        pref[i, 1] = -s * x + c * y


def warmup() -> None:
    """Compile (or load) the kernels, so that no control cycle pays for them."""
    toward(np.ones((1, 2)), np.zeros((1, 2)), np.ones(1))
    update_blocked(np.zeros(1), np.ones((1, 2)), np.zeros((1, 2)), 0.5)
    turn_right(
        np.ones((1, 2)), np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([[1]]), np.ones(1), 2.0
    )
