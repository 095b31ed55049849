"""Clarabel called natively with second-order cones: the speed and acceleration balls exact."""

from __future__ import annotations

import importlib.util
from typing import Any

import numpy as np

from ..constraints import ConstraintSet
from .base import Backend, BackendResult


class ClarabelSocBackend(Backend):
    name = "clarabel-soc"
    exact_ball = True
    tolerance = 1e-5
    rank = 30
    description = "Clarabel native interior point, second-order cones (exact balls)"

    def availability(self) -> tuple[bool, str]:
        if importlib.util.find_spec("clarabel") is None:
            return False, "clarabel is not installed (pip install 'swarmvo[solvers]')"
        return True, "clarabel"

    def prepare(self, cs: ConstraintSet) -> tuple[Any, ...]:
        import clarabel
        from scipy import sparse

        d = cs.dim
        act = cs.active_rows
        Nr = cs.normals[act]
        br = cs.offsets[act]
        # Clarabel: min 1/2 x'Px + q'x  s.t.  A x + s = b, s in K.
        # Linear rows: s = N v - b >= 0  ->  A = -N, b = -offsets.
        # Speed ball:  s = (r, v) in SOC  ->  A = [0; -I], b = [r; 0].
        blocks_A = [-Nr, np.vstack([np.zeros((1, d)), -np.eye(d)])]
        blocks_b = [-br, np.concatenate([[cs.speed_radius], np.zeros(d)])]
        cones = []
        if Nr.shape[0]:
            cones.append(clarabel.NonnegativeConeT(Nr.shape[0]))
        cones.append(clarabel.SecondOrderConeT(d + 1))
        if cs.accel_center is not None and cs.accel_radius is not None:
            blocks_A.append(np.vstack([np.zeros((1, d)), -np.eye(d)]))
            blocks_b.append(np.concatenate([[cs.accel_radius], -np.asarray(cs.accel_center)]))
            cones.append(clarabel.SecondOrderConeT(d + 1))
        A = sparse.csc_matrix(np.vstack(blocks_A))
        b = np.concatenate(blocks_b)
        P = sparse.csc_matrix(np.diag(2.0 * cs.weights))
        q = -2.0 * cs.weights * cs.preferred
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.tol_gap_abs = 1e-10
        settings.tol_gap_rel = 1e-10
        settings.tol_feas = 1e-10
        return P, q, A, b, cones, settings

    def solve_prepared(self, data: tuple[Any, ...]) -> BackendResult:
        import clarabel

        try:
            sol = clarabel.DefaultSolver(*data).solve()
        except Exception as exc:
            return BackendResult("error", None, f"{type(exc).__name__}: {exc}")
        status = str(sol.status)
        if status in ("Solved", "AlmostSolved"):
            return BackendResult("optimal", np.asarray(sol.x, dtype=float))
        if "Infeasible" in status:
            return BackendResult("infeasible", None, f"clarabel: {status}")
        return BackendResult("error", None, f"clarabel: {status}")
