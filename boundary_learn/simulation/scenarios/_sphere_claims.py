"""The claims the two ball scenarios (``eca-jl``, ``eca-perturbed``) share."""

from __future__ import annotations

from typing import Any

from boundary_learn.simulation.claims import CLAIM_TOLERANCES, AddClaim, cm, radius


def sphere_claims(on: dict[str, Any], off: dict[str, Any], add: AddClaim) -> None:
    """With C3 no link enters the ball (exact clearance ≥ 0 on every step; metrics written
    before the clearance was recorded: the centre distance ≥ r − tolerance), and the
    unconstrained run comes closer."""
    tol = CLAIM_TOLERANCES
    c_on, c_off = (on["true_min_obstacle_centre_distance_m"],
                   off["true_min_obstacle_centre_distance_m"])
    r = radius(on)
    clr = on.get("true_min_obstacle_clearance_m")
    if clr is not None:  # exact geometry: no link inside the ball on any step
        add(f"with C3 every link keeps ≥ {100 * r:g} cm from the ball centre (exact "
            "clearance ≥ 0 on every step)", f"min {cm(c_on)} (clearance {cm(clr)})",
            clr >= 0)
    else:  # metrics written before the clearance was recorded
        add(f"with C3 every link keeps ≥ {100 * r:g} cm from the ball centre (tol "
            f"{100 * tol['eca_clearance_m']:.0f} cm)", f"min {cm(c_on)}",
            c_on >= r - tol["eca_clearance_m"])
    add("the unconstrained run comes closer", f"min {cm(c_off)} (vs {cm(c_on)})",
        c_off < c_on)
