"""Robot description: URDF/SRDF reading, collision geometry, kinematics, allowed pairs."""

from boundary_learn.robot.assets import PRESETS, example_robot_data_root
from boundary_learn.robot.kinematics import KinematicTree
from boundary_learn.robot.limits import KNOWN_ARM_LIMITS, ArmLimits
from boundary_learn.robot.model import LinkGeometry, RobotModel, RobotSpec, load_robot
from boundary_learn.robot.srdf import DisabledPair, read_srdf, write_srdf

__all__ = [
    "KNOWN_ARM_LIMITS",
    "PRESETS",
    "ArmLimits",
    "DisabledPair",
    "KinematicTree",
    "LinkGeometry",
    "RobotModel",
    "RobotSpec",
    "example_robot_data_root",
    "load_robot",
    "read_srdf",
    "write_srdf",
]
