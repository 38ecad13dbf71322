"""The arms the controller tests run on (robot profiles), built once per test session.

Everything robot-specific comes from the bundled profiles (``boundary_learn/robot/profiles``):
home pose, joint and arm limits, sphere-JSDF bodies. UR5 has no trained models in these tests:
the controller tests use analytic evaluators (random Tanh MLP SCA, SphereJSDF).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Robots every robot-dependent controller test is parametrised over.
ROBOTS = ("panda", "ur5")


@dataclass(frozen=True)
class Arm:
    """One bundled robot: its profile, model, Pinocchio dynamics, home pose and limits."""

    name: str
    profile: Any
    robot: Any
    dyn: Any
    home: np.ndarray
    limits: Any

    @property
    def n(self) -> int:
        return int(self.dyn.n)

    def torque_limits(self) -> Any:
        from boundary_learn.control import TorqueLimits

        return TorqueLimits.from_arm_limits(self.limits)

    def jsdf(self, radii: float = 0.06, offsets: np.ndarray | None = None) -> Any:
        from boundary_learn.control import SphereJSDF

        return SphereJSDF.for_profile(self.profile, self.dyn.model, robot=self.robot,
                                      radii=radii, offsets=offsets)

    def x_home(self) -> np.ndarray:
        return np.asarray(self.dyn.compute(self.home, np.zeros(self.n)).x)


@functools.cache
def arm(name: str) -> Arm:
    from boundary_learn.control import PinocchioDynamics
    from boundary_learn.robot.profile import RobotProfile

    prof = RobotProfile.bundled(name)
    robot = prof.robot()
    dyn = PinocchioDynamics.from_robot(robot)
    return Arm(name, prof, robot, dyn, prof.home_q(robot), prof.arm_limits(robot))


def arm_of(dyn: Any) -> Arm:
    """The :class:`Arm` whose ``dyn`` this is."""
    for name in ROBOTS:
        if arm(name).dyn is dyn:
            return arm(name)
    raise LookupError("not one of the test arms' PinocchioDynamics")
