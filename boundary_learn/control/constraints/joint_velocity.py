"""Joint-velocity limits |q̇ⱼ| ≤ v_maxⱼ as a relative-degree-1 CBF (hard).

A real arm stops on a velocity violation (Franka: ``joint_velocity_violation`` above 2.175 rad/s
on joints 1–4, 2.61 rad/s on 5–7). Per joint j, two barriers of the *velocity* (rad/s, or m/s for
prismatic joints), with v̄ⱼ = ``margin``·v_maxⱼ:

    h⁺ⱼ = v̄ⱼ − q̇ⱼ,   ḣ⁺ⱼ = −q̈ⱼ;         h⁻ⱼ = v̄ⱼ + q̇ⱼ,   ḣ⁻ⱼ = +q̈ⱼ.

They have relative degree 1 (τ appears in ḣ), so the CBF condition is first order,

    ḣ ≥ −k·h   ⇔   ∓q̈ⱼ ≥ −k(v̄ⱼ ∓ q̇ⱼ),      q̈ = H⁻¹(τ − nle + τ_ext),

i.e. q̇ⱼ may approach ±v̄ⱼ no faster than e^{−kt}. In discrete time (period Δt, q̇ₖ₊₁ = q̇ₖ + Δt·q̈ₖ)
the row gives v̄ − q̇ₖ₊₁ ≥ (1 − kΔt)(v̄ − q̇ₖ), so with k·Δt ≤ 1 the limit is not overshot by the
controller's own model. The ``margin`` < 1 leaves room for model error (plant ≠ Pinocchio model,
τ_ext estimate) before the real limit.

In the stacked R-CBF-QP form (see :mod:`.base`) the row is an ECBF row with ∇h := a = ∓eⱼ (the
coefficient of q̈ in ḣ), k₁ := k, k₂ := 0 and curvature := 0 (the q̈-free part of ḣ). Rows: the n
upper limits, then the n lower limits. The ``hdot`` a :class:`~.base.Constraint` reports for
these rows is a·q̇ = ∓q̇ⱼ (the first-order rows have no separate ḣ in state).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from boundary_learn.control.constraints.base import Barrier, BarrierValue, symmetric_joint_rows
from boundary_learn.control.constraints.registry import (
    ConstraintConfig,
    ConstraintContext,
    param,
    register_constraint,
)
from boundary_learn.control.state import RobotState

__all__ = ["JointVelocityBarrier", "JointVelocityConfig"]


@dataclass(frozen=True)
class JointVelocityConfig(ConstraintConfig):
    """Joint-velocity CBF (hard, relative degree 1): ḣ ≥ −k·h, h = v̄ ∓ q̇, v̄ = margin·v_max."""

    controller_fields: ClassVar[Mapping[str, str]] = {
        "k": "k_vel", "margin": "velocity_margin", "relax_weight": "velocity_relax_weight"}
    k: float = param(50.0, "s⁻¹", "CBF gain; k·Δt ≤ 1 avoids overshoot in discrete time",
                     "positive")
    margin: float = param(0.9, "1", "fraction of the arm's v_max used as the bound", "fraction")
    relax_weight: float = param(1e6, "1/(rad/s²)²", "fallback-level-1 penalty of these rows' "
                                "slacks (below the position rows', so they give way first)",
                                "positive")


@register_constraint("joint_velocity", JointVelocityConfig)
class JointVelocityBarrier(Barrier):
    """Keep |q̇ⱼ| ≤ margin·v_maxⱼ (hard, relative degree 1).

    Args:
        v_max: (n,) velocity limits (rad/s or m/s); ``inf`` entries are not constrained
            (their rows are kept with a large finite value so the row count stays fixed).
        k: CBF gain (s⁻¹); k·Δt ≤ 1 avoids overshoot in discrete time.
        margin: fraction of v_max used as the bound (0 < margin ≤ 1).
        joint_names: labels for the diagnostics.
        relax_weight: penalty of this barrier's slacks at fallback level 1 (None: the
            controller's ``hard_relax_weight``); lower than the position/self-collision rows'
            so that a velocity row is given up first.
    """

    relative_degree = 1

    def __init__(
        self,
        v_max: np.ndarray | Sequence[float],
        *,
        k: float = 20.0,
        margin: float = 0.9,
        joint_names: Sequence[str] | None = None,
        relax_weight: float | None = None,
        name: str = "joint_velocity",
    ) -> None:
        super().__init__(name, k, 0.0, soft=False, relax_weight=relax_weight)
        self.v_max, self._grad, self._bound, self._rows = symmetric_joint_rows(
            v_max, margin, joint_names, "v_max", "v")
        self.margin = float(margin)
        self.k = float(k)
        self._zeros = np.zeros(self._bound.shape[0])

    @classmethod
    def from_config(cls, config: JointVelocityConfig,
                    ctx: ConstraintContext) -> JointVelocityBarrier:
        """The rows on the context's ``velocity_limits`` (the arm's, rad/s)."""
        return cls(ctx.require("joint_velocity", "velocity_limits", "joint velocity limits"),
                   k=config.k, margin=config.margin, joint_names=ctx.joint_names,
                   relax_weight=config.relax_weight)

    @property
    def row_names(self) -> tuple[str, ...]:
        return self._rows

    def values(self, dq: np.ndarray) -> np.ndarray:
        """(2n,) [v̄ − q̇, v̄ + q̇] (rad/s)."""
        return self._bound + self._grad @ dq

    def evaluate(self, state: RobotState) -> BarrierValue:
        return BarrierValue(self.values(state.dq), self._grad, self._zeros)
