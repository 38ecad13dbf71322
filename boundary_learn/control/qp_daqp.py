"""DAQP back-end (dual active-set, Arnström et al. 2022): ``pip install daqp==0.11.0``.

A :class:`daqp.Model` workspace is set up once per problem size and then only updated, so each
solve starts from the previous optimal working set (warm start); after a failed or infeasible
solve the workspace is rebuilt. Box bounds are DAQP's simple bounds (first ``nz`` entries of
``bupper``/``blower``).
"""

from __future__ import annotations

import daqp  # guarded: make_solver("daqp") turns an ImportError into a clear message
import numpy as np

from boundary_learn.control.qp_solvers import INF, QPResult, QPSolver, Status

__all__ = ["DaqpSolver"]

_EXIT = {
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "non-convex",
    -6: "overdetermined initial working set",
}


class DaqpSolver(QPSolver):
    name = "daqp"

    def __init__(self, primal_tol: float = 1e-9) -> None:
        super().__init__(primal_tol)
        self._model: daqp.Model | None = None
        self._shape: tuple[int, int] = (-1, -1)
        self._bu = np.zeros(0)
        self._bl = np.zeros(0)

    def reset(self) -> None:
        self._model = None
        self._shape = (-1, -1)

    def solve(
        self,
        P: np.ndarray,
        c: np.ndarray,
        A: np.ndarray,
        b: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
    ) -> QPResult:
        m, nz = A.shape
        if self._shape != (m, nz):
            self._bu = np.empty(nz + m)
            self._bl = np.empty(nz + m)
            self._bl[nz:] = -INF
        bu, bl = self._bu, self._bl
        np.minimum(ub, INF, out=bu[:nz])
        np.maximum(lb, -INF, out=bl[:nz])
        bu[nz:] = b
        P = np.ascontiguousarray(P)
        A = np.ascontiguousarray(A)
        c = np.ascontiguousarray(c)
        try:
            if self._model is None or self._shape != (m, nz):
                model = daqp.Model()
                model.setup(P, c, A, bu, bl, np.zeros(nz + m, dtype=np.int32))
                model.settings = {"primal_tol": self.primal_tol}
                self._model, self._shape = model, (m, nz)
            else:
                self._model.update(H=P, f=c, A=A, bupper=bu, blower=bl)
            x, _fval, flag, info = self._model.solve()
        except Exception as e:  # pragma: no cover - defensive: never let the loop die here
            self.reset()
            return QPResult(None, "failed", 0, f"daqp raised {type(e).__name__}: {e}")
        it = int(info.get("iterations", 0)) if isinstance(info, dict) else 0
        if flag >= 1:
            return QPResult(np.array(x, dtype=np.float64), "optimal", it, f"exitflag {flag}")
        self.reset()
        status: Status = "infeasible" if flag == -1 else "failed"
        return QPResult(None, status, it, f"exitflag {flag} ({_EXIT.get(int(flag), '?')})")
