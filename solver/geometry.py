"""Truncated velocity obstacles of disc/sphere neighbours, in 2D and 3D.

Conventions (arrays broadcast over leading axes, the last axis is the dimension):

* ``p``: neighbour position minus agent position [m];
* ``x``: a relative velocity, agent minus neighbour [m/s];
* ``radius``: combined radius of the pair (plus any safety margin) [m];
* the truncated VO with horizon ``tau`` [s] is ``{x : |x t - p| < radius for some t in
  (0, tau]}``: the cone from the origin over the disc ``p/tau`` of radius
  ``radius/tau`` and beyond. It is convex, so the half-space through its closest
  boundary point, with the outward normal there, contains no point of it.

:func:`closest_boundary` is the "u" of ORCA (van den Berg et al. 2011): the smallest
change of relative velocity that leaves the VO (or reaches its boundary from outside),
with the same case split as RVO2 and RVO2-3D, plus a well-defined answer where those
libraries divide by zero (relative velocity on the cone's axis in 3D: the generator on
the agent's right, so both agents of a head-on pair turn right; coincident centres).

The computations are the compiled ones of :mod:`solver._geom_kernels`, vectorised here.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ._geom_kernels import closest_boundary_flat, contact_times_flat, vo_hits_flat

Array = NDArray[np.float64]


def _flat(p: Array, x: Array, *scalars: Array | float) -> tuple[tuple[int, ...], list[Array]]:
    p = np.asarray(p, dtype=float)
    x = np.asarray(x, dtype=float)
    shape = np.broadcast_shapes(p.shape, x.shape, *[np.shape(s) + (1,) for s in scalars])
    d = shape[-1]
    if d not in (2, 3):
        raise ValueError(f"vectors must have 2 or 3 components, got {d}")
    lead = shape[:-1]
    out = [np.ascontiguousarray(np.broadcast_to(p, shape).reshape(-1, d)),
           np.ascontiguousarray(np.broadcast_to(x, shape).reshape(-1, d))]  # fmt: skip
    out += [np.ascontiguousarray(np.broadcast_to(np.asarray(s, dtype=float), lead).reshape(-1))
            for s in scalars]  # fmt: skip
    return shape, out


def closest_boundary(
    p: Array,
    x: Array,
    radius: Array | float,
    tau: Array | float,
    dt: Array | float,
    tiebreak: Array | None = None,
) -> tuple[Array, Array]:
    """ORCA's ``u`` and the outward unit normal of the truncated VO at ``x + u``.

    Args:
        p: relative position [m], shape (..., d).
        x: relative velocity [m/s], shape (..., d).
        radius: combined radius [m].
        tau: time horizon [s] (the cut-off disc is at ``p / tau``).
        dt: time step [s], used instead of ``tau`` once the pair overlaps.
        tiebreak: unit direction used where none is defined (coincident centres with
            zero relative velocity); default +x.

    Returns:
        ``(u, n)``: ``x + u`` is the closest point of the VO boundary to ``x`` and ``n``
        the outward normal there, so ``{v : n . (v - (v_ref + alpha u)) >= 0}`` is the
        ORCA half-space for a responsibility ``alpha``.
    """
    shape, (P, X, R, T, D) = _flat(p, x, radius, 1.0 / np.asarray(tau, dtype=float),
                                   1.0 / np.asarray(dt, dtype=float))  # fmt: skip
    TB = np.zeros_like(P)
    if tiebreak is None:
        TB[:, 0] = 1.0
    else:
        TB[:] = np.broadcast_to(np.asarray(tiebreak, dtype=float), shape).reshape(P.shape)
    U = np.empty_like(P)
    N = np.empty_like(P)
    closest_boundary_flat(P, X, R, T, D, TB, U, N)
    return U.reshape(shape), N.reshape(shape)


def in_truncated_vo(
    p: Array, x: Array, radius: Array | float, tau: Array | float
) -> NDArray[np.bool_]:
    """True where relative velocity ``x`` brings the pair closer than ``radius`` within
    ``tau`` (exact, not linearised); for a pair already overlapping, True unless ``x``
    moves the centres apart."""
    shape, (P, X, R, T) = _flat(p, x, radius, tau)
    out = np.empty(P.shape[0], dtype=np.bool_)
    vo_hits_flat(P, X, R, T, out)
    return out.reshape(shape[:-1])


def time_to_collision(p: Array, x: Array, radius: Array | float) -> Array:
    """Earliest t >= 0 at which |p - x t| = radius; 0 if overlapping, inf if never [s]."""
    shape, (P, X, R) = _flat(p, x, radius)
    out = np.empty(P.shape[0])
    contact_times_flat(P, X, R, out)
    return out.reshape(shape[:-1])
