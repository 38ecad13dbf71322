"""Pluggable dense QP back-ends for the R-CBF-QP.

Every back-end solves

    min_z ½zᵀPz + cᵀz   s.t.   A z ≤ b,   lb ≤ z ≤ ub        (P symmetric positive definite)

and keeps whatever it can between calls (workspace, active set) for warm starts; a fresh instance
per problem structure. Back-ends live in their own modules, imported only when asked for:
``"daqp"`` (:mod:`~boundary_learn.control.qp_daqp`, dual active set, warm-started workspace;
the default) and ``"quadprog"`` (:mod:`~boundary_learn.control.qp_quadprog`, Goldfarb–Idnani).
``"auto"`` picks the first importable one in that order.
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = ["INF", "QPResult", "QPSolver", "Status", "available_solvers", "make_solver"]

INF = 1e30  # "no bound" (daqp's convention); any |bound| >= INF is treated as infinite

Status = Literal["optimal", "infeasible", "failed"]

_BACKENDS = {
    "daqp": ("boundary_learn.control.qp_daqp", "DaqpSolver"),
    "quadprog": ("boundary_learn.control.qp_quadprog", "QuadprogSolver"),
}


@dataclass(slots=True)
class QPResult:
    """x (nz,) or None; status; iteration count; the back-end's own message/flag."""

    x: np.ndarray | None
    status: Status
    iterations: int = 0
    message: str = ""


class QPSolver(ABC):
    """One dense QP back-end instance (not threadsafe; one per problem structure)."""

    name: str = "?"

    def __init__(self, primal_tol: float = 1e-9) -> None:
        self.primal_tol = float(primal_tol)

    @abstractmethod
    def solve(
        self,
        P: np.ndarray,
        c: np.ndarray,
        A: np.ndarray,
        b: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
    ) -> QPResult:
        """Solve the QP above; never raises for infeasible or failed solves (see ``status``)."""

    def reset(self) -> None:  # noqa: B027 - optional hook, no-op for stateless back-ends
        """Drop any warm-start information."""


def make_solver(name: str = "auto", *, primal_tol: float = 1e-9) -> QPSolver:
    """A new back-end instance by name (``"auto"``, ``"daqp"``, ``"quadprog"``)."""
    names = list(_BACKENDS) if name == "auto" else [name]
    if name != "auto" and name not in _BACKENDS:
        raise ValueError(f"unknown QP solver {name!r}; choose from {sorted(_BACKENDS)} or 'auto'")
    errors = []
    for n in names:
        mod, cls = _BACKENDS[n]
        try:
            module = importlib.import_module(mod)
        except ImportError as e:  # the back-end's package is not installed
            errors.append(f"{n}: {e}")
            continue
        solver: QPSolver = getattr(module, cls)(primal_tol=primal_tol)
        return solver
    raise ImportError(
        "no QP back-end available (" + "; ".join(errors) + "). Install one: "
        "pip install daqp==0.11.0  (or quadprog==0.1.14)"
    )


def available_solvers() -> list[str]:
    """Names of the back-ends whose packages import."""
    out = []
    for n, (mod, _) in _BACKENDS.items():
        try:
            importlib.import_module(mod)
        except ImportError:
            continue
        out.append(n)
    return out
