"""The one small interface every backend implements, and the QP form they share.

A backend takes a :class:`~solver.constraints.ConstraintSet` and answers
:class:`BackendResult` with ``optimal``, ``infeasible`` or ``error``; each backend's own
way of saying "infeasible" (``None``, an exit flag, an exception, a status string) is
normalised here, at the edge. The fallback chain lives in :mod:`solver.select`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..constraints import ConstraintSet, speed_polytope

Array = NDArray[np.float64]

#: Facets of the polygon (2D) / polyhedron (3D) that replaces each ball for pure-QP backends.
POLY_FACETS = {2: 64, 3: 128}


class BackendError(RuntimeError):
    """A backend failed for a reason other than infeasibility (raised from the original)."""


class BackendResult(NamedTuple):
    """What a backend answers (a NamedTuple: cheap to build on the per-solve path)."""

    status: Literal["optimal", "infeasible", "error"]
    velocity: Array | None = None
    message: str = ""


class Backend(ABC):
    """A QP/SOCP solver for the constraint sets of one agent.

    Attributes:
        name: the ``solver`` option value selecting it.
        exact_ball: True if the speed/acceleration balls are enforced exactly (SOCP);
            False if replaced by the inscribed polytopes of :func:`qp_form`.
        tolerance: accuracy it is held to against the reference optimum [m/s].
        rank: lower is faster (measured by ``swarmvo bench solvers``); ``auto`` picks the
            lowest-ranked available backend.
    """

    name: str = ""
    exact_ball: bool = True
    tolerance: float = 1e-6
    rank: int = 100
    description: str = ""

    def availability(self) -> tuple[bool, str]:
        """(available, reason): why not, when not."""
        return True, "built in"

    @abstractmethod
    def prepare(self, cs: ConstraintSet) -> Any:
        """The problem in this backend's native form (matrices, cones, arguments)."""

    @abstractmethod
    def solve_prepared(self, data: Any) -> BackendResult:
        """Solve a problem from :meth:`prepare` (what ``bench solvers`` times)."""

    def solve(self, cs: ConstraintSet) -> BackendResult:
        return self.solve_prepared(self.prepare(cs))


@dataclass(frozen=True)
class QPForm:
    """``min 1/2 v'Pv + q'v  s.t.  G v <= h`` (dense), the balls as inscribed polytopes."""

    P: Array
    q: Array
    G: Array
    h: Array
    n_rows: int  # rows from the constraint set (the rest approximate the balls)


def qp_form(cs: ConstraintSet) -> QPForm:
    d = cs.dim
    w = cs.weights
    c = cs.preferred
    act = cs.active_rows
    rows_G = [-cs.normals[act]]
    rows_h = [-cs.offsets[act]]
    U, hfac = speed_polytope(d, POLY_FACETS[d])
    rows_G.append(U)
    rows_h.append(np.full(U.shape[0], hfac * cs.speed_radius))
    if cs.accel_center is not None and cs.accel_radius is not None:
        ctr = np.asarray(cs.accel_center)
        rows_G.append(U)
        rows_h.append(hfac * cs.accel_radius + U @ ctr)
    return QPForm(
        P=np.diag(2.0 * w),
        q=-2.0 * w * c,
        G=np.ascontiguousarray(np.vstack(rows_G)),
        h=np.concatenate(rows_h),
        n_rows=int(act.sum()),
    )


def polytope_form(cs: ConstraintSet) -> ConstraintSet:
    """The same set with the balls' polytopes added as rows (so the exact solver can give
    the reference optimum of the problem a pure-QP backend actually solves)."""
    from dataclasses import replace

    form = qp_form(cs)
    b = cs.batch
    extra_n = form.G[form.n_rows :]
    extra_h = form.h[form.n_rows :]
    normals = np.concatenate([b.normals[0], -extra_n])[None]
    offsets = np.concatenate([b.offsets[0], -extra_h])[None]
    batch = replace(
        b,
        normals=np.ascontiguousarray(normals),
        offsets=np.ascontiguousarray(offsets),
        count=np.array([normals.shape[1]], dtype=np.int64),
        n_hard=b.n_hard,
    )
    labels = cs.labels + tuple(f"polytope:{i}" for i in range(extra_n.shape[0]))
    return replace(cs, batch=batch, labels=labels)
