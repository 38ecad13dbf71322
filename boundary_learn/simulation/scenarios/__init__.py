"""The paper's simulated experiments (section V-A) and a random-perturbation run: one file per
scenario, registered in report order (:func:`~.core.register_scenario`).

A new scenario is one file here (its :class:`~.core.ScenarioType`: constraints, durations,
forces, damping, default geometry and claims, and the ``register_scenario`` line) and its
name in :data:`BUNDLED`; one elsewhere is registered when its module is imported. The types, the
registry and :func:`get_scenario` (placing a type on a robot by its profile) are in
:mod:`.core`.
"""

from __future__ import annotations

import importlib

from boundary_learn.simulation.scenarios.core import (
    DEFAULT_SPHERE_RADIUS_M,
    PAPER_CONSTRAINTS,
    SCENARIO_TYPES,
    ForcePulse,
    ForceSchedule,
    Scenario,
    ScenarioType,
    check_duration,
    default_scenario_geometry,
    get_scenario,
    quarter_turn_geometry,
    random_pushes,
    register_scenario,
    scenarios_for,
    v3,
)

#: The bundled scenario files, in report order (each registers its type when imported).
BUNDLED = ("sca_jl", "eca_jl", "eca_perturbed", "sa_jl", "all_constraints", "perturb")
for _module in BUNDLED:
    importlib.import_module(f"{__name__}.{_module}")

#: The bundled scenarios' names (``--scenario`` values), in report order; ``SCENARIO_TYPES``
#: also holds any registered later.
SCENARIO_NAMES = tuple(SCENARIO_TYPES)

__all__ = [
    "BUNDLED", "DEFAULT_SPHERE_RADIUS_M", "PAPER_CONSTRAINTS", "SCENARIO_NAMES",
    "SCENARIO_TYPES", "ForcePulse", "ForceSchedule", "Scenario", "ScenarioType",
    "check_duration", "default_scenario_geometry", "get_scenario", "quarter_turn_geometry",
    "random_pushes", "register_scenario", "scenarios_for", "v3",
]
