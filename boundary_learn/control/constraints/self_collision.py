"""C2 — self-collision avoidance (hard; paper eq. 17).

    h(q) = Γ_SCA(q) − ε,   ∇h = ∇Γ,   q̇ᵀ∇²h q̇ = q̇ᵀ∇²Γ q̇,

with value, gradient and Hessian from an :class:`~boundary_learn.control.interfaces.SCAEvaluator`
(the exported, torch-free SCA model, positive = collision-free). One row. When the evaluator also
has ``evaluate_directional(q, dq) -> (Γ, ∇Γ, q̇ᵀ∇²Γq̇)`` (the exported models do), the curvature is
taken from it: the same number without forming the n×n Hessian.

Optional squashing (``squash`` = s > 0, in Γ's units): the barrier becomes h̃ = s·tanh(h/s), with
∇h̃ = σ∇h and q̇ᵀ∇²h̃q̇ = σ·q̇ᵀ∇²hq̇ − (2 tanh(h/s) σ / s)(∇h·q̇)², σ = 1 − tanh²(h/s). h̃ has the same
zero set and sign as h (same safe set) and equals h to O(h³/s²) near the boundary, but it is flat
where Γ is far above its margin: a classifier logit can change by tens of units per radian far
from the boundary (true self distance > 10 cm) and, unsquashed, its ECBF row then demands large
braking accelerations for a collision that is not near — which under pushes conflicts with the
velocity rows inside the torque-rate box.
"""

from __future__ import annotations

import math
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
        squash: float = 0.0,
    ) -> None:
        super().__init__(name, k1, k2, soft=False)
        if not squash >= 0.0:
            raise ValueError(f"squash must be >= 0, got {squash}")
        self.squash = float(squash)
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
            c = float(c)
        else:
            v, g, H = self.sca.evaluate(state.q)
            c = float(dq @ (H @ dq))
        h = float(v) - self.eps
        grad = np.asarray(g, dtype=np.float64).reshape(1, -1)
        s = self.squash
        if s > 0.0:
            # h̃ = s·tanh(h/s): same safe set, ≈ h near the boundary, flat far from it
            t = math.tanh(h / s)
            sig = 1.0 - t * t
            gd = float(grad[0] @ dq)
            c = sig * c - 2.0 * t * sig / s * gd * gd
            h = s * t
            grad = grad * sig
        return BarrierValue(np.array((h,)), grad, np.array((c,)))
