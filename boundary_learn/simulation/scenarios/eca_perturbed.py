"""``eca-perturbed`` (paper, Fig. 8): the EE rests at x* beside a ball while a 10 N push drives
it towards the ball for 0.8 s; with C3 no link enters it.

Default geometry: x₀ = x* = p (the EE at home) and a sphere 0.2 m beside it in −y (the push's
direction), raised 5 cm."""

from __future__ import annotations

from typing import Any

import numpy as np

from boundary_learn.simulation.scenarios._sphere_claims import sphere_claims
from boundary_learn.simulation.scenarios.core import (
    DEFAULT_SPHERE_RADIUS_M,
    ForcePulse,
    ForceSchedule,
    ScenarioType,
    register_scenario,
    v3,
)


def geometry(robot: Any, home: np.ndarray, p: np.ndarray) -> dict[str, Any]:
    return {"x_star": v3(p), "x0": v3(p),
            "obstacles": ((v3(p + np.array([0.0, -0.2, 0.05])), DEFAULT_SPHERE_RADIUS_M),)}


SCENARIO = register_scenario(ScenarioType(
    "eca-perturbed", "ECA + JL under F_ext = [0, -10, 0] N for the first 0.8 s", 2.0, 1.2,
    frozenset({"joint_limits", "external_collision"}),
    forces=ForceSchedule((ForcePulse(0.0, 0.8, (0.0, -10.0, 0.0)),)), damping=10.0,
    needs=("x_star", "obstacles"), geometry=geometry, claims=sphere_claims))
