"""C1 — joint-limit avoidance (hard; paper eqs. 14–15).

Per joint j, two barriers (rad, or m for prismatic joints):

    h⁺_j = q⁺_j − q_j − ε,   ∇h⁺_j = −e_j;        h⁻_j = q_j − q⁻_j − ε,   ∇h⁻_j = +e_j;

both linear, so q̇ᵀ∇²h q̇ = 0 and the ECBF rows are −q̈_j ≥ −k₁h⁺_j + k₂q̇_j and
q̈_j ≥ −k₁h⁻_j − k₂q̇_j. Rows: the upper limits, then the lower limits, of the joints whose
limit is finite (a continuous joint, q± = ±inf, has no row).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from boundary_learn.control.constraints.base import Barrier, BarrierValue
from boundary_learn.control.constraints.registry import (
    ConstraintConfig,
    ConstraintContext,
    param,
    register_constraint,
)
from boundary_learn.control.state import RobotState

__all__ = ["JointLimitBarrier", "JointLimitsConfig"]


@dataclass(frozen=True)
class JointLimitsConfig(ConstraintConfig):
    """C1 joint limits (hard): h± = ±(q± − q) − ε, ECBF ḧ ≥ −k₁h − k₂ḣ."""

    controller_fields: ClassVar[Mapping[str, str]] = {"k1": "k1_jl", "k2": "k2_jl",
                                                       "eps": "eps_jl"}
    k1: float = param(100.0, "s⁻²", "ECBF gain on h (k₁ = p₁p₂)", "positive")
    k2: float = param(20.0, "s⁻¹", "ECBF gain on ḣ (k₂ = p₁ + p₂)", "positive")
    eps: float = param(0.05, "rad", "margin ε kept inside each limit (m for prismatic joints)",
                       "nonnegative")


@register_constraint("joint_limits", JointLimitsConfig)
class JointLimitBarrier(Barrier):
    """Keep q⁻ + ε ≤ q ≤ q⁺ − ε (hard); a joint whose range is under 4ε keeps a quarter of
    its range on each side instead (ε_j = min(ε, range_j / 4)).

    Args:
        lower, upper: (n,) limits (rad or m); ``±inf`` (a continuous joint) = no row.
        eps: margin ε (rad or m).
        k1, k2: ECBF gains.
        joint_names: labels for the diagnostics.
    """

    def __init__(
        self,
        lower: np.ndarray | Sequence[float],
        upper: np.ndarray | Sequence[float],
        *,
        eps: float = 0.05,
        k1: float = 100.0,
        k2: float = 20.0,
        joint_names: Sequence[str] | None = None,
        name: str = "joint_limits",
    ) -> None:
        super().__init__(name, k1, k2, soft=False)
        self.lower = np.asarray(lower, dtype=np.float64).copy()
        self.upper = np.asarray(upper, dtype=np.float64).copy()
        if self.lower.shape != self.upper.shape or self.lower.ndim != 1:
            raise ValueError("lower and upper must be (n,) vectors of the same length")
        if np.isnan(self.lower).any() or np.isnan(self.upper).any():
            raise ValueError("joint limits must not be NaN (use ±inf for a continuous joint)")
        span = self.upper - self.lower
        if np.any(span <= 0):
            raise ValueError("every joint range must be non-empty (upper > lower)")
        self.eps = float(eps)
        # a joint narrower than 4ε (Baxter's 2-cm finger slides against ε = 5 cm) keeps a
        # quarter of its range on each side instead: ε_j = min(ε, range_j / 4)
        self.eps_per_joint = np.minimum(self.eps, np.where(np.isfinite(span), span / 4, np.inf))
        n = self.lower.shape[0]
        names = list(joint_names) if joint_names is not None else [f"q{j}" for j in range(n)]
        up = np.flatnonzero(np.isfinite(self.upper))
        lo = np.flatnonzero(np.isfinite(self.lower))
        self._rows = (tuple(f"{names[j]}:upper" for j in up)
                      + tuple(f"{names[j]}:lower" for j in lo))
        eye = np.eye(n)
        self._grad = np.vstack((-eye[up], eye[lo]))
        self._zeros = np.zeros(self._grad.shape[0])
        # h = ∇h·q + off
        self._off = (np.concatenate((self.upper[up], -self.lower[lo]))
                     - np.concatenate((self.eps_per_joint[up], self.eps_per_joint[lo])))

    @classmethod
    def from_config(cls, config: JointLimitsConfig, ctx: ConstraintContext) -> JointLimitBarrier:
        """The barrier on the context's joint limits (``lower``, ``upper``)."""
        return cls(ctx.require("joint_limits", "lower", "joint position limits"),
                   ctx.require("joint_limits", "upper", "joint position limits"),
                   eps=config.eps, k1=config.k1, k2=config.k2, joint_names=ctx.joint_names)

    @property
    def row_names(self) -> tuple[str, ...]:
        return self._rows

    def values(self, q: np.ndarray) -> np.ndarray:
        """[h⁺, h⁻] at q (2n values when every limit is finite)."""
        return self._grad @ q + self._off

    def evaluate(self, state: RobotState) -> BarrierValue:
        return BarrierValue(self.values(state.q), self._grad, self._zeros)
