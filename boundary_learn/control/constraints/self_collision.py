"""C2 — self-collision avoidance (hard; paper eq. 17).

    h(q) = Γ_SCA(q) − ε,   ∇h = ∇Γ,   q̇ᵀ∇²h q̇ = q̇ᵀ∇²Γ q̇,

with value, gradient and Hessian from an :class:`~boundary_learn.control.interfaces.SCAEvaluator`
(the exported, torch-free SCA model, positive = collision-free). One row. When the evaluator also
has ``evaluate_directional(q, dq) -> (Γ, ∇Γ, q̇ᵀ∇²Γq̇)`` (the exported models do), the curvature is
taken from it: the same number without forming the n×n Hessian.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from boundary_learn.control.constraints.base import Barrier, BarrierValue, takes_checked
from boundary_learn.control.interfaces import SCAEvaluator
from boundary_learn.control.state import RobotState

__all__ = ["SelfCollisionBarrier"]


class SelfCollisionBarrier(Barrier):
    """Keep Γ_SCA(q) ≥ ε (hard).

    Args:
        sca: the SCA evaluator (``evaluate(q) -> (v, g, H)``).
        eps: margin ε in Γ's units.
        k1, k2: ECBF gains.
        joint_names: if given, must equal ``sca.joint_names`` (guards against a model made for
            another joint order).
    """

    def __init__(
        self,
        sca: SCAEvaluator,
        *,
        eps: float = 0.0,
        k1: float = 100.0,
        k2: float = 20.0,
        joint_names: Sequence[str] | None = None,
        name: str = "self_collision",
    ) -> None:
        super().__init__(name, k1, k2, soft=False)
        if joint_names is not None and tuple(sca.joint_names) != tuple(joint_names):
            raise ValueError(
                f"SCA model joint order {tuple(sca.joint_names)} != controller joint order "
                f"{tuple(joint_names)}"
            )
        self.sca = sca
        self.eps = float(eps)
        self._directional = getattr(sca, "evaluate_directional", None)
        self._unchecked = takes_checked(self._directional)

    @property
    def row_names(self) -> tuple[str, ...]:
        return (self.name,)

    def evaluate(self, state: RobotState) -> BarrierValue:
        dq = state.dq
        if self._directional is not None:
            # a trusted state (PinocchioDynamics) holds validated float64 q, q̇: no re-check
            v, g, c = (self._directional(state.q, dq, checked=False) if self._unchecked
                       and state.trusted else self._directional(state.q, dq))
            return BarrierValue(
                np.array((float(v) - self.eps,)),
                np.asarray(g, dtype=np.float64).reshape(1, -1),
                np.array((float(c),)),
            )
        v, g, H = self.sca.evaluate(state.q)
        return BarrierValue(
            np.array([float(v) - self.eps]),
            np.asarray(g, dtype=np.float64).reshape(1, -1),
            np.array([float(dq @ (H @ dq))]),
        )
