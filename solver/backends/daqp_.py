"""DAQP called natively (no qpsolvers layer): dual active-set, exact on the polytope form."""

from __future__ import annotations

import importlib.util

import numpy as np

from ..constraints import ConstraintSet
from .base import Backend, BackendResult, qp_form

_DAQP_OK = (1, 2)  # optimal, soft-optimal
_DAQP_INFEASIBLE = -1


class DaqpBackend(Backend):
    name = "daqp-native"
    exact_ball = False
    tolerance = 1e-6
    rank = 10
    description = "DAQP native API (dense; balls as inscribed polytopes)"

    def availability(self) -> tuple[bool, str]:
        if importlib.util.find_spec("daqp") is None:
            return False, "daqp is not installed (pip install 'swarmvo[solvers]')"
        return True, "daqp"

    def prepare(self, cs: ConstraintSet) -> tuple[np.ndarray, ...]:
        f = qp_form(cs)
        return f.P, f.q, f.G, f.h, np.full(f.h.shape[0], -1e30)

    def solve_prepared(self, data: tuple[np.ndarray, ...]) -> BackendResult:
        import daqp

        try:
            x, _fval, flag, _info = daqp.solve(*data)
        except Exception as exc:
            return BackendResult("error", None, f"{type(exc).__name__}: {exc}")
        if flag in _DAQP_OK:
            return BackendResult("optimal", np.asarray(x, dtype=float))
        if flag == _DAQP_INFEASIBLE:
            return BackendResult("infeasible", None, "daqp exitflag -1")
        return BackendResult("error", None, f"daqp exitflag {flag}")
