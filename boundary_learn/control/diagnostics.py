"""What one control step did, returned with every τ (see :meth:`RCBFQP.step`).

The scalar fields are filled during the step; the per-constraint dictionaries (``h``, ``hdot``,
``active``, ``slacks``, ``hard_slacks``) are built from the step's own arrays the first time they
are read, so a 1 kHz loop that does not look at them does not pay for them. Every array a
:class:`StepDiagnostics` refers to belongs to that step (nothing is overwritten later).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from boundary_learn.control.constraints.base import Constraint

__all__ = ["FALLBACK_LEVELS", "StepDiagnostics"]

#: Fallback levels of :class:`~boundary_learn.control.qp.RCBFQP`, in the order they are tried.
FALLBACK_LEVELS = {
    0: "R-CBF-QP solved: hard rows kept, soft rows relaxed by their slacks as needed",
    1: "hard rows relaxed with very large penalties, velocity rows first (hard conditions could "
    "not all hold within the torque and torque-rate box); the torque is pulled towards braking",
    2: "safe braking torque τ = Cq̇ + G − τ_ext − H·k_b·q̇, clipped to the torque and torque-rate "
    "box (no QP solution)",
}


@dataclass
class StepDiagnostics:
    """Per-step record (units: N·m for torques, each barrier's own units for h and slacks).

    Attributes:
        tau: (n,) commanded torque (always finite, within the torque limits and, when the
            controller has one, the torque-rate box around the last command).
        tau_ref: (n,) nominal passive torque G + JᵀF + nullspace damping.
        F: (d,) task force of the passive law (N).
        passive: τ == τ_ref to ``passive_tol`` at level 0 ("passive when feasible").
        fallback_level: 0, 1 or 2 (see :data:`FALLBACK_LEVELS`).
        fallback_reason: why a higher level was used ("" at level 0).
        solver: back-end name; solver_status: its status; iterations: its iteration count.
        solve_time_s: time spent inside QP back-ends this step (s).
        step_time_s: the whole :meth:`RCBFQP.step` (s).
        power_W: q̇ᵀ(τ − G), the command's power beyond gravity compensation (W; the rate at
            which it adds energy to the arm, on the controller's model).
        dissipative: on a fallback step, whether that power is ≤ 0 (the certificate of
            ``ControllerConfig.fallback_dissipative``); None on level-0 steps.

    Lazily computed (read-only properties): ``constraints`` (the step's :class:`Constraint`
    rows), ``h``, ``hdot`` (per constraint name, (m,) arrays;
    h ≥ 0 inside the safe set), ``active`` (per name, (m,) bool: the row is tight at the
    solution; plus ``"torque_limits"``), ``slacks`` (per soft constraint, δ ≥ 0), ``hard_slacks``
    (per hard constraint, the violation allowed at level 1; empty otherwise).
    """

    tau: np.ndarray
    tau_ref: np.ndarray
    F: np.ndarray
    passive: bool
    fallback_level: int
    fallback_reason: str
    solver: str = ""
    solver_status: str = ""
    iterations: int = 0
    solve_time_s: float = 0.0
    step_time_s: float = 0.0
    power_W: float = 0.0
    dissipative: bool | None = None
    # raw material of the lazy views (this step's arrays)
    _problem: Any = field(default=None, repr=False)
    _slices: list[slice] = field(default_factory=list, repr=False)
    _delta: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    _dhard: np.ndarray | None = field(default=None, repr=False)
    _row_scale: np.ndarray | None = field(default=None, repr=False)
    _n_hard: int = field(default=0, repr=False)
    _active_tol: float = field(default=1e-6, repr=False)
    _tau_bounds: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    @property
    def constraints(self) -> list[Constraint]:
        """This step's :class:`Constraint` rows (barrier values, ḣ, G, h_qp) per barrier."""
        return [] if self._problem is None else self._problem.constraints

    @cached_property
    def h(self) -> dict[str, np.ndarray]:
        return {c.name: c.barrier for c in self.constraints}

    @cached_property
    def hdot(self) -> dict[str, np.ndarray]:
        return {c.name: c.hdot for c in self.constraints}

    @cached_property
    def slacks(self) -> dict[str, np.ndarray]:
        mh = self._n_hard
        return {
            c.name: self._delta[sl.start - mh : sl.stop - mh]
            for c, sl in zip(self.constraints, self._slices, strict=True)
            if c.soft
        }

    @cached_property
    def hard_slacks(self) -> dict[str, np.ndarray]:
        if self._dhard is None or self._row_scale is None:
            return {}
        return {
            c.name: self._dhard[sl] / self._row_scale[sl]
            for c, sl in zip(self.constraints, self._slices, strict=True)
            if not c.soft
        }

    @cached_property
    def active(self) -> dict[str, np.ndarray]:
        # residual of the scaled QP rows at τ: s ⊙ (G τ − h_qp) with this step's own arrays
        if self._problem is None or self._row_scale is None:
            return {}
        G, rhs = self._problem.rows[0], self._problem.rows[1]
        scale = self._row_scale
        b = rhs * scale
        r = (G @ self.tau - rhs) * scale
        mh = self._n_hard
        r[mh:] -= self._delta
        if self._dhard is not None:
            r[:mh] -= self._dhard
        rows = r > -self._active_tol * np.maximum(1.0, np.abs(b))
        out = {c.name: rows[sl] for c, sl in zip(self.constraints, self._slices, strict=True)}
        if self._tau_bounds is not None:
            lo, hi = self._tau_bounds
            out["torque_limits"] = (self.tau >= hi - 1e-9) | (self.tau <= lo + 1e-9)
        return out

    @property
    def active_constraints(self) -> list[str]:
        """Names of the constraints (and ``"torque_limits"``) with at least one active row."""
        return [k for k, v in self.active.items() if bool(np.any(v))]

    @property
    def max_slack(self) -> float:
        """Largest slack over all soft rows (0 if none)."""
        return float(self._delta.max()) if self._delta.size else 0.0

    @property
    def min_h(self) -> dict[str, float]:
        """Smallest barrier value per constraint."""
        return {k: float(v.min()) for k, v in self.h.items() if v.size}

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly summary (lists, floats)."""
        return {
            "tau": self.tau.tolist(),
            "tau_ref": self.tau_ref.tolist(),
            "passive": self.passive,
            "fallback_level": self.fallback_level,
            "fallback_reason": self.fallback_reason,
            "active_constraints": self.active_constraints,
            "min_h": self.min_h,
            "max_slack": self.max_slack,
            "solver": self.solver,
            "solver_status": self.solver_status,
            "iterations": self.iterations,
            "solve_time_s": self.solve_time_s,
            "step_time_s": self.step_time_s,
        }
