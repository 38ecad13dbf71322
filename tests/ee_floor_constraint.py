"""A constraint type defined outside the package: the end effector stays above a floor.

This file is the whole of it — a config dataclass, a barrier, and one registry line (the
``@register_constraint`` decorator) — and is the worked example of ``docs/constraints.md``:

    h(q) = x_z(q) − z_min          (m; x the task point, RobotState.x),
    ∇h = J[2]                       (the z row of the position Jacobian),
    q̇ᵀ∇²h q̇ = (J̇ q̇)_z              (ẍ_z = J[2]·q̈ + (J̇q̇)_z),

an exponential CBF of relative degree 2 like C1–C4 (``Barrier`` does the ECBF rows).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from boundary_learn.control import (
    Barrier,
    BarrierValue,
    ConstraintConfig,
    ConstraintContext,
    RobotState,
    param,
    register_constraint,
)


@dataclass(frozen=True)
class EEFloorConfig(ConstraintConfig):
    """Keep the end effector at least ``z_min`` above the base frame's xy plane."""

    z_min: float = param(0.1, "m", "lowest allowed end-effector height")
    k1: float = param(100.0, "s⁻²", "ECBF gain on h", "positive")
    k2: float = param(20.0, "s⁻¹", "ECBF gain on ḣ", "positive")


@register_constraint("ee_floor", EEFloorConfig)
class EEFloorBarrier(Barrier):
    """h = x_z − z_min (hard)."""

    def __init__(self, z_min: float, *, k1: float, k2: float) -> None:
        super().__init__("ee_floor", k1, k2, soft=False)
        self.z_min = float(z_min)
        self.resets = 0  # counts reset() calls (the test checks RCBFQP.reset reaches it)

    @classmethod
    def from_config(cls, config: EEFloorConfig, ctx: ConstraintContext) -> EEFloorBarrier:
        return cls(config.z_min, k1=config.k1, k2=config.k2)

    @property
    def row_names(self) -> tuple[str, ...]:
        return ("ee_floor",)

    def reset(self) -> None:
        self.resets += 1

    def evaluate(self, state: RobotState) -> BarrierValue:
        jdot = state.Jdot if state.Jdot is not None else np.zeros_like(state.J)
        return BarrierValue(np.array([state.x[2] - self.z_min]), state.J[2:3].copy(),
                            np.array([float(jdot[2] @ state.dq)]))
