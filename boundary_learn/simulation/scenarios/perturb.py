"""``perturb``: every constraint under random bounded pushes (≤ 60 N) on the EE; zero
hard-constraint violations, and passive wherever no constraint is active.

Default geometry: :func:`~boundary_learn.simulation.scenarios.core.quarter_turn_geometry`. A
quick run compresses the push schedule in time (``scale_forces_with_duration``)."""

from __future__ import annotations

from typing import Any

from boundary_learn.simulation.claims import (
    CLAIM_TOLERANCES,
    AddClaim,
    cm,
    hard_rows_ok,
    hard_rows_text,
)
from boundary_learn.simulation.scenarios.core import (
    PAPER_CONSTRAINTS,
    ScenarioType,
    quarter_turn_geometry,
    random_pushes,
    register_scenario,
)


def claims(on: dict[str, Any], off: dict[str, Any], add: AddClaim) -> None:
    tol = CLAIM_TOLERANCES
    clr = on.get("true_min_obstacle_clearance_m")
    ok = (on["true_min_self_distance_m"] > 0 and on["joint_limit_violations"] == 0
          and (clr is None or clr >= 0) and hard_rows_ok(on))
    add("zero hard-constraint violations under pushes, no link inside the sphere (exact "
        "geometry and the arm's limits on every step: self distance, sphere, joint "
        "position, velocity, torque, torque rate, floor)",
        f"self {cm(on['true_min_self_distance_m'])}, JL margin "
        f"{on['min_joint_limit_margin_rad']:.3f} rad"
        + (f", sphere {cm(clr)}" if clr is not None else "")
        + f"; {hard_rows_text(on)}", ok)
    bal = on["passivity_min_balance_J"]
    add(f"passive when no constraint is active: balance ≥ −{tol['passivity_J']} J",
        "no passive interval" if bal is None else f"min {bal:.2e} J "
        f"({100 * on['passive_fraction']:.0f} % of steps passive)",
        bal is None or bal >= -tol["passivity_J"])


SCENARIO = register_scenario(ScenarioType(
    "perturb", "All constraints, random bounded pushes (<= 60 N) on the EE", 10.0, 3.0,
    frozenset(PAPER_CONSTRAINTS), forces=random_pushes(10.0, max_force=60.0, seed=0),
    damping=20.0, needs=("x_star", "obstacles"), geometry=quarter_turn_geometry,
    claims=claims, scale_forces_with_duration=True))
