"""Per-episode violation flags and summaries, and the campaign's aggregate (``campaign.json``'s
``aggregate``, the ``--json`` output)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    pass

__all__ = ['aggregate']


def _flags(m: dict[str, Any]) -> dict[str, bool | None]:
    """Per-episode violation flags from the metrics (one source: simulate()'s keys);
    ``hard_violation``: any hard row family exceeded
    (:func:`~boundary_learn.simulation.runner.hard_violation_steps`); ``target_feasible`` is
    None when not checked."""
    from boundary_learn.simulation.runner import hard_violation_steps

    rk = m.get("reflex_steps_by_kind") or {}
    clr = m.get("true_min_obstacle_clearance_m")
    return {
        "true_self_collision": int(m["true_self_collision_steps"]) > 0,
        "sphere_penetration": int(m.get("true_sphere_penetration_steps") or 0) > 0
        or (clr is not None and clr < 0),
        "joint_limit_violation": int(rk.get("position", 0)) > 0
        or int(m.get("joint_limit_violations") or 0) > 0,
        "velocity_limit_violation": float(m["max_joint_speed_ratio"]) > 1.0,
        "acceleration_limit_violation": float(m["max_joint_acceleration_ratio"]) > 1.0,
        "torque_limit_violation": float(m["max_torque_ratio"]) > 1.0 + 1e-9,
        "torque_rate_violation": float(m["max_torque_rate_ratio"]) > 1.0 + 1e-9,
        "reflex": int(m["reflex_steps"]) > 0,
        "settled": bool(m["settled"]),
        "fallback": int(m["qp_fallback_steps"]) > 0,
        # added with the floor constraint and the honest claims (issue 20)
        "floor_penetration": int(m.get("true_floor_penetration_steps") or 0) > 0
        or (m.get("true_min_floor_clearance_m") is not None
            and float(m["true_min_floor_clearance_m"]) < 0),
        "hard_violation": any(bool(v) for v in hard_violation_steps(m).values()),
        "reached_target": bool(m.get("reached_target")),
        "constrained_equilibrium": bool(m.get("constrained_equilibrium")),
        "target_feasible": (m.get("target") or {}).get("feasible"),
    }


#: Per-episode numbers copied into campaign.json's episode list (and used by the report).
SUMMARY_KEYS = (
    "steps", "true_min_self_distance_m", "true_self_collision_steps",
    "true_min_obstacle_clearance_m", "true_sphere_penetration_steps",
    "min_joint_limit_margin_rad", "max_joint_speed_ratio", "max_joint_acceleration_ratio",
    "max_torque_ratio", "max_torque_rate_Nm_s", "max_torque_rate_ratio", "reflex_steps",
    "reflex_steps_by_kind", "settled", "qp_fallback_steps", "fallback_steps_by_level",
    "final_position_error_m", "min_manipulability",
    "true_min_floor_clearance_m", "true_floor_penetration_steps", "hard_violation_steps",
    "reached_target", "constrained_equilibrium", "settle_time_s", "reach_time_s",
    "control_steps", "qp_positive_work_J", "fallback_positive_work_J", "fallback_net_work_J",
    "non_dissipative_fallback_commands",
)


def _summary(m: dict[str, Any]) -> dict[str, Any]:
    ep = m["episode"]
    s: dict[str, Any] = {"index": ep["index"], "kind": ep["kind"],
                         "spheres": len(ep["spheres"]),
                         "max_push_N": max((float(np.linalg.norm(p["force_N"]))
                                            for p in ep["pushes"]), default=0.0)}
    s.update({k: m.get(k) for k in SUMMARY_KEYS})
    s["flags"] = m["flags"]
    s["wall_s"] = m.get("wall_s")
    return s


def aggregate(summaries: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Campaign totals from per-episode summaries (see :data:`AGGREGATE_KEYS`)."""
    def count(flag: str) -> int:
        return sum(bool(s["flags"].get(flag)) for s in summaries)

    def both(flag: str, feasible: bool) -> tuple[int, int]:
        """(episodes with ``flag`` among those whose target_feasible is ``feasible``, those)."""
        group = [s for s in summaries if s["flags"].get("target_feasible") is feasible]
        return sum(bool(s["flags"].get(flag)) for s in group), len(group)

    steps = sum(int(s["steps"]) for s in summaries)
    # fallbacks are commands: their share of the commands (= plant ticks at a 1-ms period)
    commands = sum(int(s.get("control_steps") or s["steps"]) for s in summaries)
    fb = sum(int(s["qp_fallback_steps"]) for s in summaries)

    def total(key: str) -> float | None:
        vals = [float(s[key]) for s in summaries if s.get(key) is not None]
        return sum(vals) if vals else None
    n = len(summaries)

    def worst(key: str, lowest: bool) -> dict[str, Any] | None:
        vals = [(s[key], s["index"]) for s in summaries if s.get(key) is not None]
        if not vals:
            return None
        v, i = (min if lowest else max)(vals)
        return {"value": v, "episode": i}

    by_kind: dict[str, int] = {}
    for s in summaries:
        for k, v in (s.get("reflex_steps_by_kind") or {}).items():
            by_kind[k] = by_kind.get(k, 0) + (int(v) > 0)
    reached_f, n_f = both("reached_target", True)
    eq_i, n_i = both("constrained_equilibrium", False)
    return {
        "episodes": n,
        "true_self_collision_episodes": count("true_self_collision"),
        "sphere_penetration_episodes": count("sphere_penetration"),
        "joint_limit_violation_episodes": count("joint_limit_violation"),
        "velocity_limit_violation_episodes": count("velocity_limit_violation"),
        "acceleration_limit_violation_episodes": count("acceleration_limit_violation"),
        "torque_limit_violation_episodes": count("torque_limit_violation"),
        "torque_rate_violation_episodes": count("torque_rate_violation"),
        "reflex_episodes": count("reflex"),
        "reflex_episodes_by_kind": by_kind,
        "settled_episodes": count("settled"),
        "settled_fraction": count("settled") / n if n else None,
        "fallback_episodes": count("fallback"),
        "fallback_steps": fb,
        "steps": steps,
        "fallback_step_fraction": fb / commands if commands else None,
        "control_steps": commands,
        "qp_positive_work_J": total("qp_positive_work_J"),
        "fallback_positive_work_J": total("fallback_positive_work_J"),
        "non_dissipative_fallback_commands": total("non_dissipative_fallback_commands"),
        "floor_penetration_episodes": count("floor_penetration"),
        "hard_violation_episodes": count("hard_violation"),
        "reached_target_episodes": count("reached_target"),
        "constrained_equilibrium_episodes": count("constrained_equilibrium"),
        "feasible_target_episodes": n_f,
        "infeasible_target_episodes": n_i,
        "reached_feasible_target_episodes": reached_f,
        "reached_feasible_target_fraction": reached_f / n_f if n_f else None,
        "equilibrium_infeasible_target_episodes": eq_i,
        "equilibrium_infeasible_target_fraction": eq_i / n_i if n_i else None,
        "worst": {
            "min_self_distance_m": worst("true_min_self_distance_m", True),
            "min_sphere_clearance_m": worst("true_min_obstacle_clearance_m", True),
            "min_joint_limit_margin_rad": worst("min_joint_limit_margin_rad", True),
            "max_joint_speed_ratio": worst("max_joint_speed_ratio", False),
            "max_joint_acceleration_ratio": worst("max_joint_acceleration_ratio", False),
            "max_torque_ratio": worst("max_torque_ratio", False),
            "max_torque_rate_Nm_s": worst("max_torque_rate_Nm_s", False),
            "max_final_position_error_m": worst("final_position_error_m", False),
            "max_fallback_positive_work_J": worst("fallback_positive_work_J", False),
            "min_floor_clearance_m": worst("true_min_floor_clearance_m", True),
        },
    }
