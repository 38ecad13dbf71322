"""quadprog back-end (Goldfarb–Idnani dual method): ``pip install quadprog==0.1.14``.

No warm start. Solves min ½zᵀPz − aᵀz s.t. Cᵀz ≥ b', with a = −c and the rows −A z ≥ −b,
z ≥ lb, −z ≥ −ub (only the finite bounds).
"""

from __future__ import annotations

import numpy as np
import quadprog  # guarded: make_solver("quadprog") turns an ImportError into a clear message

from boundary_learn.control.qp_solvers import INF, QPResult, QPSolver, Status

__all__ = ["QuadprogSolver"]


class QuadprogSolver(QPSolver):
    name = "quadprog"

    def solve(
        self,
        P: np.ndarray,
        c: np.ndarray,
        A: np.ndarray,
        b: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
    ) -> QPResult:
        nz = P.shape[0]
        eye = np.eye(nz)
        lo = lb > -INF
        hi = ub < INF
        C = np.concatenate((-A, eye[lo], -eye[hi]), axis=0).T
        bb = np.concatenate((-b, lb[lo], -ub[hi]))
        try:
            x, _f, _xu, iters, _lag, _act = quadprog.solve_qp(
                np.ascontiguousarray(P), -c, np.ascontiguousarray(C), bb, 0
            )
        except ValueError as e:
            msg = str(e)
            status: Status = "infeasible" if "inconsistent" in msg else "failed"
            return QPResult(None, status, 0, msg)
        return QPResult(np.asarray(x, dtype=np.float64), "optimal", int(iters[0]), "ok")
