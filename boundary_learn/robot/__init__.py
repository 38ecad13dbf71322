"""Robot description: URDF/SRDF reading, collision geometry, kinematics, allowed pairs."""

from boundary_learn.robot.assets import example_robot_data_root
from boundary_learn.robot.kinematics import KinematicTree
from boundary_learn.robot.limits import ArmLimits
from boundary_learn.robot.model import LinkGeometry, RobotModel, RobotSpec
from boundary_learn.robot.profile import RobotProfile, bundled_profiles, resolve_profile
from boundary_learn.robot.srdf import DisabledPair, read_srdf, write_srdf

__all__ = [
    "ArmLimits",
    "DisabledPair",
    "KinematicTree",
    "LinkGeometry",
    "RobotModel",
    "RobotProfile",
    "RobotSpec",
    "bundled_profiles",
    "example_robot_data_root",
    "read_srdf",
    "resolve_profile",
    "write_srdf",
]
