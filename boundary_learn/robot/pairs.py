"""Compute the link pairs to exclude from self-collision checking (MoveIt Setup Assistant style).

For a URDF without an SRDF. A pair of collision links is disabled when it is

1. ``Adjacent`` — connected by a joint (links without geometry are skipped: a link is adjacent
   to its nearest ancestor that has geometry);
2. ``Default`` — in contact in the default configuration (0, or the middle of the range when 0
   is outside the limits);
3. ``Always`` — in contact in more than ``always_fraction`` of ``n_samples`` random
   configurations;
4. ``Never`` — never in contact in ``n_samples`` random configurations.

The result can be written as an SRDF (:func:`boundary_learn.robot.write_srdf`) to inspect and reuse.
"""

from __future__ import annotations

import numpy as np

from boundary_learn.robot.model import RobotModel


def default_configuration(robot: RobotModel) -> np.ndarray:
    """0 per joint, or the middle of the range when 0 is outside the limits."""
    zero = np.zeros(robot.n_joints)
    mid = 0.5 * (robot.lower + robot.upper)
    inside = (robot.lower <= 0.0) & (robot.upper >= 0.0)
    return np.where(inside, zero, mid)


