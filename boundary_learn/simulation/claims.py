"""Claims of a run: what "zero violations" counts, and the helpers a scenario's claims use.

Pure functions of a run's metrics (``metrics.json``): the hard row families and their
per-step violation counts (:func:`hard_violation_steps`), their text (:func:`hard_rows_text`),
the report's :class:`Claim` rows and tolerances. Nothing here depends on the rest of the
simulation, so a scenario file (:mod:`boundary_learn.simulation.scenarios`) can state its own
claims with them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = ["CLAIM_TOLERANCES", "HARD_ROWS", "LIMIT_RTOL", "AddClaim", "Claim", "cm",
           "hard_rows_ok", "hard_rows_text", "hard_violation_steps", "radius"]

#: Relative tolerance of the per-step limit checks (round-off).
LIMIT_RTOL = 1e-9

#: ``add(claim, ours, passed)``: how a scenario's claims function records one claim.
AddClaim = Callable[[str, str, bool], None]


#: The hard rows of the controller, as :func:`hard_violation_steps` counts them against the
#: truth (exact geometry, the arm's limits): every claim of "zero violations" counts all.
HARD_ROWS = ("self_collision", "sphere_penetration", "joint_position", "velocity", "torque",
             "torque_rate", "floor")


def hard_violation_steps(m: dict[str, Any]) -> dict[str, int | None]:
    """Per hard row family (:data:`HARD_ROWS`, plus ``table`` when the run had a table box):
    the steps on which the truth exceeded it — self distance < 0, a sphere entered, a joint
    outside its limits, |q̇ᵢ| > v_maxᵢ, |τᵢ| > τ_maxᵢ, |τ̇ᵢ| > τ̇_maxᵢ, a link below the floor
    (or in the table) — from a run's metrics; None where the metrics do not measure it (written
    before the check existed). A family whose peak ratio (``max_joint_speed_ratio``, …) is above
    its limit counts at least one step even if its step count is missing."""
    rk = m.get("reflex_steps_by_kind") or {}
    one = 1.0 + LIMIT_RTOL

    def count(steps: Any, bad: bool | None) -> int | None:
        if steps is None and bad is None:
            return None
        n = int(steps or 0)
        return max(n, 1) if bad else n

    def below(key: str, limit: float = 0.0) -> bool | None:
        v = m.get(key)
        return None if v is None else bool(float(v) < limit)

    def above(key: str) -> bool | None:
        v = m.get(key)
        return None if v is None else bool(float(v) > one)

    pos = [v for v in (rk.get("position"), m.get("joint_limit_violations")) if v is not None]
    out: dict[str, int | None] = {
        "self_collision": count(m.get("true_self_collision_steps"),
                                below("true_min_self_distance_m")),
        "sphere_penetration": count(m.get("true_sphere_penetration_steps"),
                                    below("true_min_obstacle_clearance_m")),
        "joint_position": count(max(pos) if pos else None, below("min_joint_limit_margin_rad")),
        "velocity": count(rk.get("velocity"), above("max_joint_speed_ratio")),
        "torque": count(rk.get("torque"), above("max_torque_ratio")),
        "torque_rate": count(rk.get("torque_rate"), above("max_torque_rate_ratio")),
        "floor": count(m.get("true_floor_penetration_steps"),
                       below("true_min_floor_clearance_m")),
    }
    if m.get("table_box_m") is not None:
        out["table"] = count(m.get("true_table_penetration_steps"),
                             below("true_min_table_clearance_m"))
    return out



#: Tolerances used by the claims (units in the names).
CLAIM_TOLERANCES = {
    "eca_clearance_m": 0.01,  # "≥ 10 cm minus a small tolerance" (metrics without clearance)
    "mi_floor_m3": 0.005,
    "convergence_m": 0.02,
    "passivity_J": 1e-3,
}


@dataclass
class Claim:
    """One row of the report: what the paper claims, what we measured, pass/fail."""

    scenario: str
    claim: str
    ours: str
    passed: bool

    def row(self) -> str:
        return (f"| `{self.scenario}` | {self.claim} | {self.ours} | "
                f"{'✅ pass' if self.passed else '❌ fail'} |")


def cm(v: float | None) -> str:
    return "n/a" if v is None else f"{100 * v:.2f} cm"


def radius(m: dict[str, Any]) -> float:
    """Smallest sphere radius (m) of a run (its metrics' ``obstacles``; 0.1 m, the paper's
    ball, for metrics written before they listed them)."""
    radii = [float(o["radius_m"]) for o in m.get("obstacles") or []]
    return min(radii) if radii else 0.10


#: How :func:`hard_rows_text` names each hard row family.
_ROW_LABELS = {"self_collision": "self", "sphere_penetration": "sphere", "joint_position":
               "joint position", "velocity": "velocity", "torque": "torque", "torque_rate":
               "torque rate", "floor": "floor", "table": "table"}


def hard_rows_ok(m: dict[str, Any]) -> bool:
    """No hard row family (:data:`~boundary_learn.simulation.runner.HARD_ROWS`) was exceeded on
    any step (families the metrics do not measure are not counted; :func:`hard_rows_text` names
    them)."""
    return all(not v for v in hard_violation_steps(m).values())


def hard_rows_text(m: dict[str, Any]) -> str:
    """What a "zero violations" claim counted: the steps per exceeded family, the worst peaks,
    and the families the metrics did not measure."""
    hv = hard_violation_steps(m)
    bad = [f"{_ROW_LABELS[k]} {v} steps" for k, v in hv.items() if v]
    parts = ["violations: " + ", ".join(bad)] if bad else ["0 steps over any hard row"]
    peaks = [(k, f) for k, f in (("max_joint_speed_ratio", "max |q̇|/v_max {:.3f}"),
                                 ("max_torque_ratio", "max |τ|/τ_max {:.3f}"),
                                 ("max_torque_rate_ratio", "max |τ̇|/τ̇_max {:.3f}"))
             if m.get(k) is not None]
    parts += [f.format(float(m[k])) for k, f in peaks]
    if m.get("true_min_floor_clearance_m") is not None:
        parts.append(f"floor {cm(m['true_min_floor_clearance_m'])}")
    missing = [_ROW_LABELS[k] for k, v in hv.items() if v is None]
    if missing:
        parts.append("not measured: " + ", ".join(missing))
    return "; ".join(parts)


