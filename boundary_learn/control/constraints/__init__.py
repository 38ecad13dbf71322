"""The controller's constraints C1–C4 (exponential CBFs), the joint-velocity CBF, the torque and
torque-rate limits, one per module."""

from boundary_learn.control.constraints.base import Barrier, BarrierValue, Constraint, ecbf_rows
from boundary_learn.control.constraints.external_collision import (
    ExternalCollisionBarrier,
    SphereObstacle,
)
from boundary_learn.control.constraints.joint_acceleration import JointAccelerationLimit
from boundary_learn.control.constraints.joint_limits import JointLimitBarrier
from boundary_learn.control.constraints.joint_velocity import JointVelocityBarrier
from boundary_learn.control.constraints.self_collision import SelfCollisionBarrier
from boundary_learn.control.constraints.singularity import SingularityBarrier, manipulability
from boundary_learn.control.constraints.torque_limits import PANDA_TORQUE_LIMITS, TorqueLimits
from boundary_learn.control.constraints.torque_rate import TorqueRateLimit

__all__ = [
    "PANDA_TORQUE_LIMITS",
    "Barrier",
    "BarrierValue",
    "Constraint",
    "ExternalCollisionBarrier",
    "JointAccelerationLimit",
    "JointLimitBarrier",
    "JointVelocityBarrier",
    "SelfCollisionBarrier",
    "SingularityBarrier",
    "SphereObstacle",
    "TorqueLimits",
    "TorqueRateLimit",
    "ecbf_rows",
    "manipulability",
]
