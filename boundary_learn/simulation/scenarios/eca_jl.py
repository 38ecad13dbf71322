"""``eca-jl`` (paper, Fig. 7): a ball on the way to x*; with C3 every link keeps outside it.

Default geometry: :func:`~boundary_learn.simulation.scenarios.core.quarter_turn_geometry`."""

from __future__ import annotations

from boundary_learn.simulation.scenarios._sphere_claims import sphere_claims
from boundary_learn.simulation.scenarios.core import (
    ScenarioType,
    quarter_turn_geometry,
    register_scenario,
)

SCENARIO = register_scenario(ScenarioType(
    "eca-jl", "ECA + JL: ball on the way to x*, keep >= its radius from its centre", 1.5, 1.5,
    frozenset({"joint_limits", "external_collision"}), needs=("x_star", "obstacles"),
    geometry=quarter_turn_geometry, claims=sphere_claims))
