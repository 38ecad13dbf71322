"""``sa-jl`` (paper, Fig. 9): x* drives the arm through its base axis, towards a singularity;
with C4 the manipulability stays at or above the floor ε_SA.

Default geometry: x₀ = p and x* = (−pₓ, −p_y, p_z) (the arm must fold over its base, where the
position Jacobian loses rank); ε_SA from :func:`default_scenario_geometry`."""

from __future__ import annotations

from typing import Any

import numpy as np

from boundary_learn.simulation.claims import CLAIM_TOLERANCES, AddClaim
from boundary_learn.simulation.scenarios.core import ScenarioType, register_scenario, v3


def geometry(robot: Any, home: np.ndarray, p: np.ndarray) -> dict[str, Any]:
    return {"x0": v3(p), "x_star": (-float(p[0]), -float(p[1]), float(p[2]))}


def claims(on: dict[str, Any], off: dict[str, Any], add: AddClaim) -> None:
    tol = CLAIM_TOLERANCES
    floor = float(on["eps"]["singularity"])
    add(f"with C4 MI stays ≥ ε_SA = {floor:g} (paper, Panda: 0.1, ≈ 0.11 reached; tol "
        f"{tol['mi_floor_m3']})", f"min {on['min_manipulability']:.4f}",
        on["min_manipulability"] >= floor - tol["mi_floor_m3"])
    add(f"without C4 MI falls below {floor:g}", f"min {off['min_manipulability']:.4f}",
        off["min_manipulability"] < floor)


SCENARIO = register_scenario(ScenarioType(
    "sa-jl", "SA + JL: x* drives the arm towards a singularity; MI kept >= the C4 floor", 5.0,
    2.0, frozenset({"joint_limits", "singularity"}), geometry=geometry, claims=claims))
