"""The built-in exact solver: incremental (Seidel/RVO2-style) QP with true disc/ball limits."""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import _kernels as K
from .._jit import NUMBA_AVAILABLE, NUMBA_REASON
from ..constraints import ConstraintSet
from .base import Backend, BackendResult


class ExactBackend(Backend):
    name = "exact"
    exact_ball = True
    tolerance = 1e-9
    rank = 0 if NUMBA_AVAILABLE else 50
    description = "built-in incremental solver, exact speed/acceleration balls, per-axis weights"

    def availability(self) -> tuple[bool, str]:
        return True, f"built in ({NUMBA_REASON})"

    def prepare(self, cs: ConstraintSet) -> tuple[Any, ...]:
        b = cs.batch
        return (
            b.dim, b.normals[0], b.offsets[0], int(b.count[0]), b.ball_centers[0],
            b.ball_radii[0], int(b.n_balls[0]), b.weights[0], b.preferred[0],
        )  # fmt: skip

    def solve_prepared(self, data: tuple[Any, ...]) -> BackendResult:
        f, x, y, z = K.solve_one(*data)
        if f == data[3]:
            return BackendResult("optimal", np.array((x, y) if data[0] == 2 else (x, y, z)))
        return BackendResult("infeasible", None, f"row {f} cannot be met")


def solve_one(cs: ConstraintSet) -> tuple[int, float, float, float]:
    """One compiled QP solve, no fallbacks: (first failing row or count, x, y, z)."""
    return K.solve_one(*ExactBackend().prepare(cs))  # type: ignore[no-any-return]
