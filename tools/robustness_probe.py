"""Issue 20's probe table: the ``perturb`` scenario (6 s, 1-ms plant ticks) on plant variants
that differ from the controller's model, measured with exact geometry and the arm's limits.

    python tools/robustness_probe.py [--duration 6] [--mode before|after|both] [--rows a,b]

``before``: the controller as it was (τ_ext = JᵀF of the known push, fallback not projected
onto dissipative torques); ``after``: the known push plus a momentum observer (K_O =
``--gain``, 50 s⁻¹) of the rest, and the dissipative fallback; ``observer``: the observer alone
(the push unknown, as on an arm without a wrist force sensor) and the dissipative fallback.
Prints one markdown table per mode; ``--json FILE`` saves the
metrics.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

from boundary_learn.control import ControllerConfig
from boundary_learn.simulation.runner import simulate
from boundary_learn.simulation.scenarios import ForcePulse, ForceSchedule, get_scenario
from boundary_learn.simulation.variants import PlantVariant


def scaled_pushes(forces: ForceSchedule, peak_N: float) -> ForceSchedule:
    peak = max(float(np.linalg.norm(p.force)) for p in forces.pulses)
    s = peak_N / peak
    return ForceSchedule(tuple(ForcePulse(p.start, p.end, tuple(s * np.asarray(p.force)))
                               for p in forces.pulses))


ROWS: dict[str, tuple[str, PlantVariant, float | None]] = {
    # name: (description, variant, push peak N (None: the scenario's; 0: no pushes))
    "nominal": ("nominal", PlantVariant(), None),
    "payload": ("+1 kg payload, not in the model", PlantVariant(payload_kg=1.0), None),
    "payload_still": ("+1 kg payload, no pushes", PlantVariant(payload_kg=1.0), 0.0),
    "mass": ("link masses and inertias +10 %", PlantVariant(mass_scale=1.1), None),
    "noise": ("q̇ noise σ 0.02 rad/s", PlantVariant(qd_noise_rad_s=0.02), None),
    "period": ("2-ms control period, 1-ms plant", PlantVariant(control_period_s=0.002), None),
    "push60": ("pushes up to 60 N", PlantVariant(), 60.0),
    "push79": ("pushes up to 79 N", PlantVariant(), 79.0),
}

KEYS = ("qp_fallback_steps", "control_steps", "true_min_obstacle_clearance_m",
        "max_joint_speed_ratio", "min_joint_limit_margin_rad", "max_torque_rate_Nm_s",
        "max_joint_acceleration_ratio", "final_position_error_m", "true_min_self_distance_m",
        "fallback_positive_work_J", "fallback_net_work_J", "fallback_peak_power_W",
        "qp_positive_work_J", "hard_violation_free", "hard_violation_steps",
        "reflex_steps_by_kind", "non_dissipative_fallback_commands")


def run_row(name: str, mode: str, duration: float, gain: float = 50.0) -> dict:
    desc, variant, peak = ROWS[name]
    sc = get_scenario("perturb").with_duration(duration)
    # with the floor constraint, as the campaign runs (every link above the mounting plane)
    sc = dataclasses.replace(sc, constraints=frozenset(sc.constraints | {"floor"}))
    if peak == 0.0:
        sc = dataclasses.replace(sc, forces=ForceSchedule())
    elif peak is not None:
        sc = dataclasses.replace(sc, forces=scaled_pushes(sc.forces, peak))
    after = mode in ("after", "observer")
    cfg = None if after else ControllerConfig(fallback_dissipative=False)
    kw: dict = {"variant": variant, "observer_gain": gain if after else None,
                "external_torque_estimate": mode != "observer"}
    if cfg is not None:  # the scenario's damping, as simulate() sets it without a config
        cfg = dataclasses.replace(cfg, damping=(sc.damping,) * 3)
        m0 = simulate(sc.with_duration(0.002), **kw).metrics  # the default ε_SCA, C3's ε
        cfg = dataclasses.replace(cfg, eps_sca=m0["eps"]["self_collision"],
                                  eps_eca=m0["eps"]["external_collision"])
    t0 = time.time()
    m = simulate(sc, config=cfg, **kw).metrics
    out = {k: m.get(k) for k in KEYS}
    out["wall_s"] = time.time() - t0
    out["row"] = desc
    steps = max(int(m.get("control_steps") or 1), 1)
    out["fallback_fraction"] = (m.get("qp_fallback_steps") or 0) / steps
    return out


def table(rows: list[dict]) -> str:
    head = ("| probe | fallback commands | worst sphere clearance | max q̇/v_max | min joint "
            "margin | max τ̇ (N·m/s per tick) | fallback +work / peak | QP +work | hard rows "
            "|\n|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        bad = {k: v for k, v in (r["hard_violation_steps"] or {}).items() if v}
        lines.append(
            f"| {r['row']} | {r['qp_fallback_steps']} ({100 * r['fallback_fraction']:.2f} %) | "
            f"{100 * r['true_min_obstacle_clearance_m']:.2f} cm | "
            f"{r['max_joint_speed_ratio']:.3f} | {r['min_joint_limit_margin_rad']:.3f} rad | "
            f"{r['max_torque_rate_Nm_s']:.0f} | {r['fallback_positive_work_J']:.2f} J / "
            f"{r['fallback_peak_power_W']:.0f} W | {r['qp_positive_work_J']:.2f} J | "
            f"{'ok' if not bad else bad} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--mode", choices=("before", "after", "observer", "both"), default="both")
    ap.add_argument("--rows", default=",".join(ROWS))
    ap.add_argument("--json", default=None)
    ap.add_argument("--gain", type=float, default=50.0, help="observer K_O (s⁻¹) of 'after'")
    a = ap.parse_args()
    modes = ("before", "after") if a.mode == "both" else (a.mode,)
    res: dict[str, list[dict]] = {}
    for mode in modes:
        res[mode] = []
        for name in a.rows.split(","):
            r = run_row(name, mode, a.duration, a.gain)
            res[mode].append(r)
            print(mode, name, json.dumps({k: r[k] for k in ("qp_fallback_steps",
                  "max_joint_speed_ratio", "true_min_obstacle_clearance_m",
                  "min_joint_limit_margin_rad", "fallback_positive_work_J", "wall_s")}),
                  flush=True)
        print(f"\n### {mode}\n\n{table(res[mode])}\n", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1, default=str)


if __name__ == "__main__":
    main()
