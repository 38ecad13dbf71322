"""Actuator torque limits τ⁻ ≤ τ ≤ τ⁺ (N·m): box bounds on the QP's τ, never relaxed.

Panda: |τ| ≤ (87, 87, 87, 87, 12, 12, 12) N·m.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["PANDA_TORQUE_LIMITS", "TorqueLimits"]

PANDA_TORQUE_LIMITS = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)


@dataclass
class TorqueLimits:
    """Box τ⁻ ≤ τ ≤ τ⁺ (N·m)."""

    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self) -> None:
        self.lower = np.asarray(self.lower, dtype=np.float64).copy()
        self.upper = np.asarray(self.upper, dtype=np.float64).copy()
        if self.lower.shape != self.upper.shape or self.lower.ndim != 1:
            raise ValueError("torque limits must be two (n,) vectors")
        if not (np.all(np.isfinite(self.lower)) and np.all(np.isfinite(self.upper))):
            raise ValueError("torque limits must be finite")
        if np.any(self.lower > 0) or np.any(self.upper < 0):
            raise ValueError("torque limits must contain 0 (τ⁻ ≤ 0 ≤ τ⁺)")

    @classmethod
    def symmetric(cls, tau_max: Sequence[float] | np.ndarray) -> TorqueLimits:
        t = np.abs(np.asarray(tau_max, dtype=np.float64))
        return cls(-t, t)

    @classmethod
    def panda(cls) -> TorqueLimits:
        return cls.symmetric(PANDA_TORQUE_LIMITS)

    @property
    def n(self) -> int:
        return int(self.lower.shape[0])

    def clip(self, tau: np.ndarray) -> np.ndarray:
        return np.minimum(np.maximum(tau, self.lower), self.upper)
