"""The controller's constraints, one per module, each registered by name
(:mod:`~boundary_learn.control.constraints.registry`): C1–C4 (exponential CBFs), the
joint-velocity CBF, the joint-acceleration rows, the workspace floor / table under every link
and the torque-rate box; plus the actuator torque box every controller has.

Every module of this package is imported here (the explicit imports below, then any other file
found in the folder), so a new constraint file in this folder is registered by its own
``@register_constraint`` line without editing anything else.
"""

import importlib
import pkgutil

from boundary_learn.control.constraints.base import Barrier, BarrierValue, Constraint, ecbf_rows
from boundary_learn.control.constraints.external_collision import (
    ExternalCollisionBarrier,
    ExternalCollisionConfig,
    SphereObstacle,
)
from boundary_learn.control.constraints.floor import FloorBarrier, FloorConfig
from boundary_learn.control.constraints.joint_acceleration import (
    JointAccelerationConfig,
    JointAccelerationLimit,
)
from boundary_learn.control.constraints.joint_limits import JointLimitBarrier, JointLimitsConfig
from boundary_learn.control.constraints.joint_velocity import (
    JointVelocityBarrier,
    JointVelocityConfig,
)
from boundary_learn.control.constraints.registry import (
    CONSTRAINTS,
    ConstraintConfig,
    ConstraintConfigError,
    ConstraintContext,
    ConstraintEntry,
    config_from_controller,
    param,
    register_constraint,
)
from boundary_learn.control.constraints.self_collision import (
    SelfCollisionBarrier,
    SelfCollisionConfig,
)
from boundary_learn.control.constraints.singularity import (
    SingularityBarrier,
    SingularityConfig,
    manipulability,
)
from boundary_learn.control.constraints.torque_limits import TorqueLimits
from boundary_learn.control.constraints.torque_rate import TorqueRateConfig, TorqueRateLimit

for _m in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_m.name}")

__all__ = [
    "CONSTRAINTS",
    "Barrier",
    "BarrierValue",
    "Constraint",
    "ConstraintConfig",
    "ConstraintConfigError",
    "ConstraintContext",
    "ConstraintEntry",
    "ExternalCollisionBarrier",
    "ExternalCollisionConfig",
    "FloorBarrier",
    "FloorConfig",
    "JointAccelerationConfig",
    "JointAccelerationLimit",
    "JointLimitBarrier",
    "JointLimitsConfig",
    "JointVelocityBarrier",
    "JointVelocityConfig",
    "SelfCollisionBarrier",
    "SelfCollisionConfig",
    "SingularityBarrier",
    "SingularityConfig",
    "SphereObstacle",
    "TorqueLimits",
    "TorqueRateConfig",
    "TorqueRateLimit",
    "config_from_controller",
    "ecbf_rows",
    "manipulability",
    "param",
    "register_constraint",
]
