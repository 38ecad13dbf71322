"""``sca-jl`` (paper, Fig. 6): the attractor lies inside the robot's body; with C2 the arm stops
at its self-collision boundary, without it the links collide.

Default geometry (a profile without ``[scenarios.sca-jl]``): x* = (0, 0, p_z/2), on the base
axis, with p the EE position at home (m)."""

from __future__ import annotations

from typing import Any

import numpy as np

from boundary_learn.simulation.claims import AddClaim, cm
from boundary_learn.simulation.scenarios.core import ScenarioType, register_scenario


def geometry(robot: Any, home: np.ndarray, p: np.ndarray) -> dict[str, Any]:
    return {"x_star": (0.0, 0.0, float(p[2]) / 2.0)}


def claims(on: dict[str, Any], off: dict[str, Any], add: AddClaim) -> None:
    add("without C2 the true self distance reaches 0 (links collide)",
        f"min {cm(off['true_min_self_distance_m'])}", off["true_min_self_distance_m"] <= 0)
    add("with C2 the true self distance stays > 0",
        f"min {cm(on['true_min_self_distance_m'])}", on["true_min_self_distance_m"] > 0)


SCENARIO = register_scenario(ScenarioType(
    "sca-jl", "SCA + JL: attractor inside the robot; without C2 the links collide", 10.0, 2.0,
    frozenset({"joint_limits", "self_collision"}), geometry=geometry, claims=claims))
