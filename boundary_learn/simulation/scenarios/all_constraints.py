"""``all`` (paper, Fig. 10): every constraint of the R-CBF-QP at once, a self-collision zone
next to a sphere; the arm converges near x* with every constraint satisfied.

Default geometry: :func:`~boundary_learn.simulation.scenarios.core.quarter_turn_geometry`."""

from __future__ import annotations

from typing import Any

from boundary_learn.simulation import claims as c
from boundary_learn.simulation.scenarios import core


def claims(on: dict[str, Any], off: dict[str, Any], add: c.AddClaim) -> None:
    tol = c.CLAIM_TOLERANCES
    add(f"converges near x* (≤ {100 * tol['convergence_m']:.0f} cm)",
        c.cm(on["final_position_error_m"]), on["final_position_error_m"] <= tol["convergence_m"])
    clr = on["true_min_obstacle_clearance_m"]
    ok = (on["true_min_self_distance_m"] > 0 and clr is not None and clr >= 0
          and on["min_manipulability"] >= on["eps"]["singularity"] - tol["mi_floor_m3"]
          and c.hard_rows_ok(on))
    add("all constraints satisfied (exact self distance > 0, sphere clearance ≥ 0, "
        "MI ≥ floor; no hard row exceeded on any step: joint position, velocity, torque, "
        "torque rate, floor)",
        f"self {c.cm(on['true_min_self_distance_m'])}, sphere {c.cm(clr)}, "
        f"MI {on['min_manipulability']:.4f}; {c.hard_rows_text(on)}", ok)


SCENARIO = core.register_scenario(core.ScenarioType(
    "all", "All constraints (R-CBF-QP): self-collision zone next to a sphere", 5.0, 2.0,
    frozenset(core.PAPER_CONSTRAINTS), needs=("x_star", "obstacles"),
    geometry=core.quarter_turn_geometry, claims=claims))
