"""C4 — singularity avoidance via the manipulability index (soft; paper section IV-E).

    MI(q) = √det(A),  A = JJᵀ  (J the d×n position Jacobian; MI in m³ for d = 3),
    h(q) = MI(q) − ε,
    ∂MI/∂q_i = MI·tr(A⁻¹(∂J/∂q_i)Jᵀ) = MI·⟨B, ∂J/∂q_i⟩_F,   B = A⁻¹J,

with ⟨B, ∂J/∂q_i⟩ in O(n) from the angular Jacobian ``RobotState.Jw``
(:func:`~boundary_learn.control.kinematics.kinematic_hessian_contract`), or from a given kinematic
Hessian ``RobotState.dJ``.

The curvature term q̇ᵀ∇²MI q̇ is the second derivative of φ(t) = MI(q + tq̇) at t = 0. Two ways:

* ``"exact"`` (default): along that line J̇ = Σ q̇_i ∂J/∂q_i, J̈ = Σ q̇_i q̇_k ∂²J/∂q_i∂q_k
  (``RobotState.Jdot``, ``RobotState.Jddot``), and with r = φ'/φ = ⟨B, J̇⟩,
  Ḃ = A⁻¹(J̇ − ȦB), Ȧ = J̇Jᵀ + JJ̇ᵀ:

      q̇ᵀ∇²MI q̇ = MI·(r² + ⟨Ḃ, J̇⟩ + ⟨B, J̈⟩).

* ``"time_difference"`` (paper): (∇MI(q_t) − ∇MI(q_{t−1}))/Δt · q̇_t, which equals q̇ᵀ∇²MI q̇ up to
  O(Δt) and the acceleration; 0 on the first call. Stateful: call :meth:`reset` between runs.

Where det(A) ≤ ``det_floor`` (m⁶), MI is reported as √det_floor and A⁻¹ is replaced by
(A + det_floor^{1/d}·I)⁻¹, so the gradient stays finite at a singularity. One row,
one slack (weight π).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

from boundary_learn.control.constraints.base import Barrier, BarrierValue
from boundary_learn.control.constraints.registry import (
    ConstraintConfig,
    ConstraintContext,
    param,
    register_constraint,
)
from boundary_learn.control.kinematics import kinematic_hessian_contract
from boundary_learn.control.linalg import inv_det
from boundary_learn.control.state import InvalidStateError, RobotState

__all__ = ["SingularityBarrier", "SingularityConfig", "manipulability"]


@dataclass(frozen=True)
class SingularityConfig(ConstraintConfig):
    """C4 singularity avoidance (soft): h = MI(q) − ε, MI = √det(JJᵀ) of the position Jacobian.
    The control period Δt (time-difference curvature) is the context's ``dt``."""

    controller_fields: ClassVar[Mapping[str, str]] = {
        "k1": "k1_sa", "k2": "k2_sa", "eps": "eps_sa", "slack_weight": "sa_weight",
        "curvature": "sa_curvature"}
    k1: float = param(100.0, "s⁻²", "ECBF gain on h", "positive")
    k2: float = param(20.0, "s⁻¹", "ECBF gain on ḣ", "positive")
    eps: float = param(0.03, "m³", "manipulability floor ε (3×n position Jacobian)")
    slack_weight: float = param(1e4, "N²/(m³/s²)²", "π: the slack's penalty", "positive")
    curvature: str = param("exact", "", "q̇ᵀ∇²MI q̇ from the exact second-order kinematics or "
                           "the paper's time difference", ("exact", "time_difference"))
    det_floor: float = param(1e-12, "m⁶", "lower bound on det(JJᵀ) in the gradient", "positive")


def manipulability(J: np.ndarray) -> float:
    """MI = √det(JJᵀ) of a (d, n) Jacobian."""
    return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))


@register_constraint("singularity", SingularityConfig)
class SingularityBarrier(Barrier):
    """Keep MI(q) ≥ ε (soft).

    Args:
        eps: MI floor ε (m³ for the 3×n position Jacobian).
        k1, k2: ECBF gains.
        slack_weight: π.
        curvature: ``"exact"`` or ``"time_difference"`` (see the module docstring).
        dt: control period (s) for the time difference.
        det_floor: lower bound on det(JJᵀ) (m⁶) used in the gradient.
    """

    def __init__(
        self,
        *,
        eps: float = 0.03,
        k1: float = 100.0,
        k2: float = 20.0,
        slack_weight: float = 1e4,
        curvature: Literal["exact", "time_difference"] = "exact",
        dt: float = 1e-3,
        det_floor: float = 1e-12,
        name: str = "singularity",
    ) -> None:
        super().__init__(name, k1, k2, soft=True, slack_weight=float(slack_weight))
        if curvature not in ("exact", "time_difference"):
            raise ValueError(f"curvature must be 'exact' or 'time_difference', got {curvature!r}")
        self.eps = float(eps)
        self.curvature = curvature
        self.dt = float(dt)
        self.det_floor = float(det_floor)
        self._prev_grad: np.ndarray | None = None

    @classmethod
    def from_config(cls, config: SingularityConfig,
                    ctx: ConstraintContext) -> SingularityBarrier:
        """C4 (needs nothing from the context but the control period ``dt``)."""
        return cls(eps=config.eps, k1=config.k1, k2=config.k2, slack_weight=config.slack_weight,
                   curvature=config.curvature,  # type: ignore[arg-type]
                   dt=ctx.dt, det_floor=config.det_floor)

    @property
    def row_names(self) -> tuple[str, ...]:
        return (self.name,)

    def reset(self) -> None:
        """Forget the previous gradient (time-difference curvature)."""
        self._prev_grad = None

    def evaluate(self, state: RobotState) -> BarrierValue:
        J, dq = state.J, state.dq
        Jw, dJ = state.Jw, state.dJ
        if Jw is None and dJ is None:
            raise InvalidStateError(
                "the singularity barrier needs RobotState.Jw (angular Jacobian) or RobotState.dJ "
                "(∂J/∂q); PinocchioDynamics fills Jw"
            )
        n = J.shape[1]
        A = state.jjt
        Ainv, det = inv_det(A)
        if not det > self.det_floor:  # (near-)singular: regularised inverse, MI ≥ √det_floor
            Ainv = inv_det(A + self.det_floor ** (1.0 / A.shape[0]) * np.eye(A.shape[0]))[0]
            det = self.det_floor
        mi = math.sqrt(det)
        B = Ainv @ J
        if dJ is not None:
            grad = mi * (dJ.reshape(n, -1) @ B.reshape(-1))
        else:
            assert Jw is not None
            grad = mi * kinematic_hessian_contract(J, Jw, B)
        if self.curvature == "exact":
            jdot, jddot = state.Jdot, state.Jddot
            if jddot is None:
                raise InvalidStateError(
                    "exact singularity curvature needs RobotState.Jddot; use "
                    "curvature='time_difference' or PinocchioDynamics(second_order=True)"
                )
            if jdot is None:
                dJ = state.kinematic_hessian()
                assert dJ is not None
                jdot = (dq @ dJ.reshape(n, -1)).reshape(J.shape)
            r = float(np.vdot(B, jdot))
            adot = jdot @ J.T
            adot += adot.T
            bdot = Ainv @ (jdot - adot @ B)
            curv = mi * (r * r + float(np.vdot(bdot, jdot)) + float(np.vdot(B, jddot)))
        else:
            prev = self._prev_grad
            curv = 0.0 if prev is None else float((grad - prev) @ dq) / self.dt
            self._prev_grad = grad
        return BarrierValue(np.array([mi - self.eps]), grad.reshape(1, n), np.array([curv]))
