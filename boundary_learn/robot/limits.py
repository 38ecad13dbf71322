"""Physical limits of a real arm: what its controller interface accepts before a reflex stop.

An :class:`ArmLimits` holds, per actuated joint (in q order):

========================  =====================  ============================================
field                     unit (revolute)         source
========================  =====================  ============================================
``velocity``              rad/s                   URDF ``<limit velocity>`` / datasheet
``acceleration``          rad/s²                  datasheet (URDF has none)
``jerk``                  rad/s³                  datasheet
``torque``                N·m                     URDF ``<limit effort>`` / datasheet
``torque_rate``           N·m/s                   datasheet / vendor interface (libfranka)
========================  =====================  ============================================

Prismatic joints use m, m/s, N. A limit that is not known is ``inf`` (never checked). The
bundled robot profiles hold the vendors' published numbers;
:meth:`boundary_learn.robot.profile.RobotProfile.arm_limits` takes the profile's ``[limits]``
(e.g. ``boundary_learn/robot/profiles/panda.toml``) over the URDF's ``velocity`` and ``effort``
attributes (:meth:`ArmLimits.from_urdf`; acceleration, jerk and torque rate unknown → ``inf``).

Franka Emika Panda (manufacturer's datasheet, libfranka ``kMaxTorqueRate``):
velocity 2.175 (j1–4) / 2.61 (j5–7) rad/s, acceleration 15, 7.5, 10, 12.5, 15, 20, 20 rad/s²,
jerk 7500, 3750, 5000, 6250, 7500, 10000, 10000 rad/s³, torque 87 (j1–4) / 12 (j5–7) N·m,
torque rate 1000 N·m/s per joint.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from boundary_learn.robot.model import RobotModel

__all__ = ["ArmLimits"]


@dataclass(frozen=True)
class ArmLimits:
    """Per-joint physical limits of an arm (see the module docstring for units and sources).

    Attributes:
        joint_names: actuated joints, in q order.
        velocity: (n,) |q̇ᵢ| ≤ velocityᵢ (rad/s).
        acceleration: (n,) |q̈ᵢ| ≤ accelerationᵢ (rad/s²).
        jerk: (n,) |q⃛ᵢ| ≤ jerkᵢ (rad/s³).
        torque: (n,) |τᵢ| ≤ torqueᵢ (N·m).
        torque_rate: (n,) |τ̇ᵢ| ≤ torque_rateᵢ (N·m/s), on the commanded torque.
        source: where the numbers come from (free text, shown in reports).
    """

    joint_names: tuple[str, ...]
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    torque: np.ndarray
    torque_rate: np.ndarray
    source: str = ""

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        for name in ("velocity", "acceleration", "jerk", "torque", "torque_rate"):
            v = np.asarray(getattr(self, name), dtype=np.float64).copy()
            if v.shape != (n,):
                raise ValueError(f"ArmLimits.{name} must have shape ({n},), got {v.shape}")
            if np.any(np.isnan(v)) or np.any(v <= 0):
                raise ValueError(f"ArmLimits.{name} must be > 0 (inf = unknown), got {v}")
            v.setflags(write=False)
            object.__setattr__(self, name, v)

    @property
    def n(self) -> int:
        return len(self.joint_names)

    @classmethod
    def from_urdf(cls, robot: RobotModel) -> ArmLimits:
        """The URDF's ``velocity``/``effort`` (acceleration, jerk and torque rate unknown)."""
        names = tuple(robot.joint_names)
        n = len(names)
        inf = np.full(n, np.inf)
        vel = np.where(np.asarray(robot.velocity) > 0, robot.velocity, np.inf)
        eff = np.where(np.asarray(robot.effort) > 0, robot.effort, np.inf)
        return cls(names, vel, inf, inf, eff, inf, source=f"URDF {robot.urdf_path.name}")

    def to_dict(self) -> dict[str, Any]:
        def enc(a: np.ndarray) -> list[float | None]:
            return [None if not np.isfinite(x) else float(x) for x in a]

        return {
            "joint_names": list(self.joint_names),
            "velocity_rad_s": enc(self.velocity),
            "acceleration_rad_s2": enc(self.acceleration),
            "jerk_rad_s3": enc(self.jerk),
            "torque_Nm": enc(self.torque),
            "torque_rate_Nm_s": enc(self.torque_rate),
            "source": self.source,
        }
