"""Simulation of the paper's experiments (section V-A): MuJoCo plant generated from the URDF,
the R-CBF-QP at 1 kHz, force schedules, exact-geometry ground truth, metrics, plots, report.

Modules, in pipeline order: ``mjcf`` (URDF → MJCF), ``plant`` (MuJoCo / Pinocchio-ABA plants),
``scenarios`` (the experiment types, placed on a robot by its profile), ``ds`` (speed-capped
linear DS), ``models`` (finding the learned models by the profile's file names),
``ground_truth`` (exact distances), ``runner`` (one run → metrics and log), ``output``
(metrics.json, log.npz), ``plots`` (PNG figures), ``report`` (all runs → report.md).
"""

from boundary_learn.simulation.models import DEFAULT_MODEL_DIR, ModelNotFoundError, load_models
from boundary_learn.simulation.runner import SimulationResult, simulate
from boundary_learn.simulation.scenarios import (
    SCENARIO_NAMES,
    SCENARIO_TYPES,
    Scenario,
    get_scenario,
    scenarios_for,
)

__all__ = [
    "DEFAULT_MODEL_DIR",
    "SCENARIO_NAMES",
    "SCENARIO_TYPES",
    "ModelNotFoundError",
    "Scenario",
    "SimulationResult",
    "get_scenario",
    "load_models",
    "scenarios_for",
    "simulate",
]
