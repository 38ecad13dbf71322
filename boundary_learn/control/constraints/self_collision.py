"""C2 — self-collision avoidance (hard; paper eq. 17).

    h(q) = Γ_SCA(q) − ε,   ∇h = ∇Γ,   q̇ᵀ∇²h q̇ = q̇ᵀ∇²Γ q̇,

with value, gradient and curvature from an :class:`~boundary_learn.control.interfaces.SCAEvaluator`
(the exported, torch-free SCA model, positive = collision-free): its
``evaluate_directional(q, dq) -> (Γ, ∇Γ, q̇ᵀ∇²Γq̇)``, or — for a back-end with only
``evaluate`` — the same number from its Hessian
(:func:`~boundary_learn.control.interfaces.as_directional`). One row.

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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from boundary_learn.control.constraints.base import Barrier, BarrierValue, takes_checked
from boundary_learn.control.constraints.registry import (
    ConstraintConfig,
    ConstraintContext,
    param,
    register_constraint,
)
from boundary_learn.control.interfaces import SCAEvaluator, SCAHessianEvaluator, as_directional
from boundary_learn.control.state import RobotState

__all__ = ["SelfCollisionBarrier", "SelfCollisionConfig"]


@dataclass(frozen=True)
class SelfCollisionConfig(ConstraintConfig):
    """C2 self-collision (hard): h = s·tanh((Γ_SCA − ε)/s) (s = 0: h = Γ_SCA − ε)."""

    controller_fields: ClassVar[Mapping[str, str]] = {
        "k1": "k1_sca", "k2": "k2_sca", "eps": "eps_sca", "squash": "sca_squash"}
    k1: float = param(100.0, "s⁻²", "ECBF gain on h", "positive")
    k2: float = param(20.0, "s⁻¹", "ECBF gain on ḣ", "positive")
    eps: float = param(0.0, "Γ's units", "margin ε on Γ_SCA (logit, or m for the distance form)")
    squash: float = param(10.0, "Γ's units", "s of the squashed barrier; 0 = off", "nonnegative")


@register_constraint("self_collision", SelfCollisionConfig)
class SelfCollisionBarrier(Barrier):
    """Keep Γ_SCA(q) ≥ ε (hard).

    Args:
        sca: the SCA evaluator (with ``evaluate_directional``, or only ``evaluate(q) -> (v, g,
            H)``: then adapted by :func:`~boundary_learn.control.interfaces.as_directional`).
        eps: margin ε in Γ's units.
        k1, k2: ECBF gains.
        joint_names: if given, must equal ``sca.joint_names`` (guards against a model made for
            another joint order).
    """

    def __init__(
        self,
        sca: SCAEvaluator | SCAHessianEvaluator,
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
        self._directional = as_directional(sca).evaluate_directional
        self._unchecked = takes_checked(self._directional)

    @classmethod
    def from_config(cls, config: SelfCollisionConfig,
                    ctx: ConstraintContext) -> SelfCollisionBarrier:
        """C2 on the context's SCA evaluator (joint order checked against ``joint_names``)."""
        return cls(ctx.require("self_collision", "sca", "an SCA evaluator"), eps=config.eps,
                   k1=config.k1, k2=config.k2, joint_names=ctx.joint_names,
                   squash=config.squash)

    @property
    def row_names(self) -> tuple[str, ...]:
        return (self.name,)

    def evaluate(self, state: RobotState) -> BarrierValue:
        dq = state.dq
        # a trusted state (PinocchioDynamics) holds validated float64 q, q̇: no re-check
        v, g, c = (self._directional(state.q, dq, checked=False) if self._unchecked
                   and state.trusted else self._directional(state.q, dq))
        c = float(c)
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
