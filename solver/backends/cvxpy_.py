"""cvxpy + Clarabel: the SOCP form as a DPP-parametrised problem built once per shape."""

from __future__ import annotations

import importlib.util
import threading
from typing import Any

import numpy as np

from ..constraints import ConstraintSet
from .base import Backend, BackendResult

_INFEASIBLE = ("infeasible", "infeasible_inaccurate")
_OPTIMAL = ("optimal", "optimal_inaccurate")


def _bucket(k: int) -> int:
    """Row counts are padded up to a power of two so few problems need building."""
    size = 4
    while size < k:
        size *= 2
    return size


class CvxpyBackend(Backend):
    name = "cvxpy"
    exact_ball = True
    tolerance = 1e-5
    rank = 90
    description = "cvxpy (DPP problem built once per shape, re-solved) with Clarabel; exact balls"

    def __init__(self) -> None:
        self._cache: dict[tuple[int, int, bool], tuple[Any, dict[str, Any]]] = {}
        self._lock = threading.Lock()

    def availability(self) -> tuple[bool, str]:
        if importlib.util.find_spec("cvxpy") is None:
            return False, "cvxpy is not installed (pip install 'swarmvo[solvers]')"
        try:
            import cvxpy as cp
        except Exception as exc:  # pragma: no cover - broken installs only
            return False, f"cvxpy failed to import: {exc}"
        if "CLARABEL" not in cp.installed_solvers():
            return False, "cvxpy has no CLARABEL solver installed"
        return True, f"cvxpy {cp.__version__}"

    def _problem(self, d: int, k: int, accel: bool) -> tuple[Any, dict[str, Any]]:
        import cvxpy as cp

        key = (d, k, accel)
        if key not in self._cache:
            v = cp.Variable(d)
            par: dict[str, Any] = {
                "N": cp.Parameter((k, d)),
                "b": cp.Parameter(k),
                "sqrt_w": cp.Parameter(d, nonneg=True),
                "target": cp.Parameter(d),
                "speed": cp.Parameter(nonneg=True),
            }
            cons = [par["N"] @ v >= par["b"], cp.norm(v, 2) <= par["speed"]]
            if accel:
                par["center"] = cp.Parameter(d)
                par["reach"] = cp.Parameter(nonneg=True)
                cons.append(cp.norm(v - par["center"], 2) <= par["reach"])
            obj = cp.Minimize(cp.sum_squares(cp.multiply(par["sqrt_w"], v) - par["target"]))
            prob = cp.Problem(obj, cons)
            assert prob.is_dpp()
            par["v"] = v
            self._cache[key] = (prob, par)
        return self._cache[key]

    def prepare(self, cs: ConstraintSet) -> tuple[tuple[int, int, bool], dict[str, Any]]:
        d = cs.dim
        act = cs.active_rows
        Nr = cs.normals[act]
        br = cs.offsets[act]
        k = _bucket(Nr.shape[0])
        accel = cs.accel_center is not None
        Np = np.zeros((k, d))
        bp = np.full(k, -1.0)
        Np[: Nr.shape[0]] = Nr
        bp[: Nr.shape[0]] = br
        sw = np.sqrt(cs.weights)
        values: dict[str, Any] = {
            "N": Np, "b": bp, "sqrt_w": sw, "target": sw * cs.preferred, "speed": cs.speed_radius,
        }  # fmt: skip
        if accel:
            values["center"] = np.asarray(cs.accel_center)
            values["reach"] = cs.accel_radius
        return (d, k, accel), values

    def solve_prepared(self, data: tuple[tuple[int, int, bool], dict[str, Any]]) -> BackendResult:
        import cvxpy as cp

        key, values = data
        with self._lock:
            prob, par = self._problem(*key)
            for name, value in values.items():
                par[name].value = value
            try:
                prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10,
                           tol_feas=1e-10)  # fmt: skip
            except cp.error.SolverError as exc:
                return BackendResult("error", None, f"cvxpy: {exc}")
            status = prob.status
            x = par["v"].value
        if status in _OPTIMAL and x is not None:
            return BackendResult("optimal", np.asarray(x, dtype=float))
        if status in _INFEASIBLE:
            return BackendResult("infeasible", None, f"cvxpy: {status}")
        return BackendResult("error", None, f"cvxpy: {status}")
