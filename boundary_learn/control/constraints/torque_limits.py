"""Actuator torque limits τ⁻ ≤ τ ≤ τ⁺ (N·m): box bounds on the QP's τ, never relaxed.

Not a registry entry: every controller has exactly one actuator box (it fixes n), built from the
robot's profile (``RobotProfile.arm_limits().torque``, e.g. :meth:`TorqueLimits.from_arm_limits`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["TorqueLimits"]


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
    def from_arm_limits(cls, limits: Any) -> TorqueLimits:
        """|τ| ≤ ``limits.torque`` of an :class:`~boundary_learn.robot.limits.ArmLimits` (the
        robot profile's); a joint without a finite torque limit is an error, since the QP needs
        a bounded box."""
        t = np.asarray(limits.torque, dtype=np.float64)
        bad = [j for j, v in zip(limits.joint_names, t, strict=True) if not np.isfinite(v)]
        if bad:
            from boundary_learn.errors import ConfigError

            raise ConfigError(
                f"no torque limit for joint(s) {', '.join(bad)} (neither the URDF effort nor "
                "the profile's [limits] torque gives one); add torque = [...] (N·m) to the "
                "profile's [limits]")
        return cls.symmetric(t)

    @property
    def n(self) -> int:
        return int(self.lower.shape[0])

    def clip(self, tau: np.ndarray) -> np.ndarray:
        return np.minimum(np.maximum(tau, self.lower), self.upper)
