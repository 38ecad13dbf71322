"""Joint-acceleration limits |q̈ⱼ| ≤ a_maxⱼ (rad/s²) as linear rows in τ (soft).

The Franka's datasheet gives joint accelerations of 7.5–20 rad/s². In torque control the arm does
not stop on them (they bind its motion generators), so here they are *soft* rows with a large slack
weight: the QP keeps the commanded accelerations inside them whenever the hard rows allow. Doing
so also keeps the light distal joints from building up accelerations that the torque-rate box
(1 N·m per ms) could not unwind quickly when a push or a constraint suddenly demands a change.

With q̈ = H⁻¹(τ − nle + τ_ext) each row is affine in τ:

    −q̈ⱼ ≥ −ā ⱼ  and  +q̈ⱼ ≥ −āⱼ,     āⱼ = margin·a_maxⱼ,

written in the stacked R-CBF-QP form of :mod:`.base` as a first-order row with ∇h := ∓eⱼ,
h := āⱼ (constant), k₁ := 1, k₂ := 0, curvature := 0 (so "ḣ ≥ −k₁h" reads ∓q̈ⱼ ≥ −āⱼ). The
``barrier`` values it reports are āⱼ (constant), not a distance to the limit.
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

__all__ = ["JointAccelerationConfig", "JointAccelerationLimit"]


@dataclass(frozen=True)
class JointAccelerationConfig(ConstraintConfig):
    """Soft joint-acceleration rows |q̈ⱼ| ≤ margin·a_maxⱼ, one slack per joint."""

    controller_fields: ClassVar[Mapping[str, str]] = {
        "margin": "acceleration_margin", "slack_weight": "acceleration_weight"}
    margin: float = param(0.9, "1", "fraction of the arm's a_max used as the bound", "fraction")
    slack_weight: float = param(1e3, "1/(rad/s²)²", "penalty of a joint's slack", "positive")


@register_constraint("joint_acceleration", JointAccelerationConfig)
class JointAccelerationLimit(Barrier):
    """Keep |q̈ⱼ| ≤ margin·a_maxⱼ (soft; one slack per joint, shared by its two rows).

    Args:
        a_max: (n,) acceleration limits (rad/s²); ``inf`` entries get a large finite bound.
        margin: fraction of a_max used (0 < margin ≤ 1).
        slack_weight: penalty per (rad/s²)² of violation.
        joint_names: labels for the diagnostics.
    """

    relative_degree = 1

    def __init__(
        self,
        a_max: np.ndarray | Sequence[float],
        *,
        margin: float = 0.9,
        slack_weight: float = 1e4,
        joint_names: Sequence[str] | None = None,
        name: str = "joint_acceleration",
    ) -> None:
        super().__init__(name, 1.0, 0.0, soft=True, slack_weight=slack_weight)
        self.a_max, self._grad, self._h, self._rows = symmetric_joint_rows(
            a_max, margin, joint_names, "a_max", "a")
        self._zeros = np.zeros(self._h.shape[0])

    @classmethod
    def from_config(cls, config: JointAccelerationConfig,
                    ctx: ConstraintContext) -> JointAccelerationLimit:
        """The rows on the context's ``acceleration_limits`` (the arm's, rad/s²)."""
        return cls(ctx.require("joint_acceleration", "acceleration_limits",
                               "joint acceleration limits"),
                   margin=config.margin, slack_weight=config.slack_weight,
                   joint_names=ctx.joint_names)

    @property
    def row_names(self) -> tuple[str, ...]:
        return self._rows

    def slack_groups(self, n_rows: int) -> np.ndarray:
        """Joint j's upper and lower rows share slack j (they cannot both be violated: n QP
        variables instead of 2n, same solution)."""
        n = n_rows // 2
        return np.concatenate((np.arange(n), np.arange(n)))

    def evaluate(self, state: RobotState) -> BarrierValue:
        return BarrierValue(self._h, self._grad, self._zeros)
