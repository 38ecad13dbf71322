"""C1 — joint-limit avoidance (hard; paper eqs. 14–15).

Per joint j, two barriers (rad, or m for prismatic joints):

    h⁺_j = q⁺_j − q_j − ε,   ∇h⁺_j = −e_j;        h⁻_j = q_j − q⁻_j − ε,   ∇h⁻_j = +e_j;

both linear, so q̇ᵀ∇²h q̇ = 0 and the ECBF rows are −q̈_j ≥ −k₁h⁺_j + k₂q̇_j and
q̈_j ≥ −k₁h⁻_j − k₂q̇_j. Rows: the n upper limits, then the n lower limits.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from boundary_learn.control.constraints.base import Barrier, BarrierValue
from boundary_learn.control.state import RobotState

__all__ = ["JointLimitBarrier"]


class JointLimitBarrier(Barrier):
    """Keep q⁻ + ε ≤ q ≤ q⁺ − ε (hard).

    Args:
        lower, upper: (n,) limits (rad or m).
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
        if np.any(self.upper - self.lower <= 2 * eps):
            raise ValueError("every joint range must be wider than 2·eps")
        self.eps = float(eps)
        n = self.lower.shape[0]
        names = list(joint_names) if joint_names is not None else [f"q{j}" for j in range(n)]
        self._rows = tuple(f"{j}:upper" for j in names) + tuple(f"{j}:lower" for j in names)
        self._grad = np.vstack((-np.eye(n), np.eye(n)))
        self._zeros = np.zeros(2 * n)
        self._off = np.concatenate((self.upper, -self.lower)) - self.eps  # h = ∇h·q + off

    @property
    def row_names(self) -> tuple[str, ...]:
        return self._rows

    def values(self, q: np.ndarray) -> np.ndarray:
        """(2n,) [h⁺, h⁻] at q."""
        return self._grad @ q + self._off

    def evaluate(self, state: RobotState) -> BarrierValue:
        return BarrierValue(self.values(state.q), self._grad, self._zeros)
