"""``report``: every scenario with and without its constraints on one robot (its profile places
the scenarios), one Markdown page with the paper's claims, our numbers and pass/fail, and the
figures (relative PNG links)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from boundary_learn.robot.srdf import atomic_write_text
from boundary_learn.simulation.claims import (
    CLAIM_TOLERANCES,
    Claim,
    hard_rows_ok,
    hard_rows_text,
)
from boundary_learn.simulation.models import DEFAULT_MODEL_DIR
from boundary_learn.simulation.output import _jsonable, fmt_value, write_run
from boundary_learn.simulation.runner import SimulationResult, simulate
from boundary_learn.simulation.scenarios import SCENARIO_TYPES, scenarios_for
from boundary_learn.simulation.spec import ConstraintSpec, RunSpec, check_constraints, load_plugins

__all__ = ["CLAIM_TOLERANCES", "Claim", "evaluate_claims", "hard_rows_ok", "hard_rows_text",
           "write_report"]

def evaluate_claims(name: str, on: dict[str, Any], off: dict[str, Any]) -> list[Claim]:
    """The paper's claims for scenario ``name`` against the with (``on``) / without (``off``)
    constraint metrics: the scenario type's own (``ScenarioType.claims``, in its file under
    :mod:`boundary_learn.simulation.scenarios`) and the joint-limit claim every scenario
    shares. Robot-independent: the sphere radius r and C4's floor ε_SA come from the metrics
    (the profile's geometry); on the Panda r = 0.1 m and ε_SA = 0.1 m³ as in the paper."""
    out: list[Claim] = []

    def add(claim: str, ours: str, ok: bool) -> None:
        out.append(Claim(name, claim, ours, bool(ok)))

    typ = SCENARIO_TYPES.get(name)
    if typ is not None and typ.claims is not None:
        typ.claims(on, off, add)
    add("joint limits never violated (with constraints)",
        f"min margin {on['min_joint_limit_margin_rad']:.3f} rad",
        on["joint_limit_violations"] == 0)
    return out


_METRIC_ROWS = (
    ("final_position_error_m", "final ‖x − x*‖ (m)"),
    ("true_min_self_distance_m", "min true self distance (m)"),
    ("true_min_obstacle_clearance_m", "min true sphere clearance (m)"),
    ("true_min_obstacle_centre_distance_m", "min distance to sphere centre (m)"),
    ("min_joint_limit_margin_rad", "min joint-limit margin (rad)"),
    ("min_manipulability", "min MI (m³)"),
    ("qp_fallback_steps", "QP fallback steps"),
    ("max_joint_speed_ratio", "max |q̇ᵢ| / v_maxᵢ (every step)"),
    ("max_joint_acceleration_ratio", "max |q̈ᵢ| / a_maxᵢ (every step)"),
    ("max_torque_rate_Nm_s", "max |τ̇ᵢ| (N·m/s, every step)"),
    ("reflex_steps", "steps the real arm would refuse"),
    ("settled", "settled (‖q̇‖ < 0.05 rad/s over the last second)"),
    ("reached_target", "settled at the target (‖x − x*‖ ≤ 2 cm)"),
    ("constrained_equilibrium", "settled short of the target (held by a constraint)"),
    ("true_min_floor_clearance_m", "min exact floor clearance of the moving links (m)"),
    ("hard_violation_steps", "steps over each hard row (exact geometry, the arm's limits)"),
    ("passive_fraction", "fraction of passive steps"),
    ("passivity_min_balance_J", "min passivity balance (J)"),
    ("control_step_median_us", "median control step (µs)"),
)


def _model_source(runs: dict[str, dict[str, Any]], model_dir: str | Path | None) -> str:
    """Where the runs' model files came from, in words: the folders holding them (the bundled
    models named as such)."""
    from boundary_learn.models import bundled_dir

    bundled = bundled_dir()
    dirs = sorted({str(Path(f).parent) for r in runs.values() for m in r.values()
                   for f in m["model_files"].values()})
    if not dirs:
        return f"`{model_dir}`" if model_dir is not None else "the bundled models"
    named = [("the bundled models" if bundled is not None
              and Path(d).resolve() == bundled.resolve() else f"`{d}`") for d in dirs]
    return ", ".join(named)


def write_report(out: str | Path, model_dir: str | Path | None = DEFAULT_MODEL_DIR,
                 quick: bool = False, *, plant: str = "mujoco",
                 progress: Callable[[str], None] | None = None,
                 campaign_episodes: int = 0, profile: Any = None, robot: Any = None,
                 sca_model: str | Path | None = None,
                 jsdf_model: str | Path | None = None,
                 evaluator: str = "numpy",
                 warn: Callable[[str], None] | None = None,
                 constraints: tuple[ConstraintSpec, ...] = (),
                 plugins: tuple[str, ...] = ()) -> dict[str, Any]:
    """Run every scenario with and without constraints, write ``out/report.md`` (+ per-run
    ``metrics.json``/``log.npz`` and figures under ``out/<scenario>/``).

    With a campaign, its folder ``out/campaign`` is checked before anything is written (models,
    configuration, damaged episodes: :func:`~.campaign.prepare_campaign`); ``report.md`` and
    ``summary.json`` are written last, atomically.

    Args:
        out: output folder. model_dir: folder searched first for the profile's model files
            (None: the bundled models only).
        quick: use each scenario's ``quick_duration_s`` (the whole report in about a minute).
        plant: ``"mujoco"`` or ``"pinocchio"``.
        progress: called with one line per finished run.
        campaign_episodes: > 0 adds a randomized safety campaign of that many episodes
            (``out/campaign/``, see :mod:`.campaign_report`) as the report's last section.
        profile: the robot's :class:`~boundary_learn.robot.profile.RobotProfile` or a bundled
            name (default: the CLI's default robot); it places the scenarios.
        robot: its RobotModel (built from the profile when not given).
        sca_model, jsdf_model: model files instead of ``model_dir``'s.
        evaluator: the learned models' back-end, ``"numpy"`` or ``"c"`` (generated C).
        warn: one line per warning of the campaign (damaged episodes re-run).
        constraints: registered constraints added to every "with constraints" run and to the
            campaign's episodes (:class:`~boundary_learn.simulation.spec.ConstraintSpec`;
            ``--constraint``); the comparison runs keep joint limits only.
        plugins: files or modules that register constraints of one's own, imported here and
            in the campaign's workers (``--plugin``).

    Returns:
        {"report": path, "robot": name, "claims": [...], "passed": n, "failed": n,
        "runtime_s": s, "runs": {scenario: {"with": metrics, "without": metrics}}}.
    """
    from boundary_learn.simulation.ground_truth import GroundTruth
    from boundary_learn.simulation.plots import plot_runs
    from boundary_learn.simulation.runner import profile_for

    t0 = time.perf_counter()
    outp = Path(out)
    load_plugins(plugins)
    check_constraints(constraints)
    robot, prof = profile_for(robot, profile)
    scenarios = scenarios_for(prof, robot=robot)
    if campaign_episodes > 0:  # every check of the campaign before the first file is written
        from boundary_learn.simulation.campaign import prepare_campaign
        from boundary_learn.simulation.campaign_report import campaign_config

        prepare_campaign(campaign_config(campaign_episodes, model_dir=model_dir, plant=plant,
                                         quick=quick, profile=prof, sca_model=sca_model,
                                         jsdf_model=jsdf_model, constraints=constraints,
                                         plugins=plugins), outp / "campaign", force=True)
    outp.mkdir(parents=True, exist_ok=True)
    gt = GroundTruth(robot)
    claims: list[Claim] = []
    runs: dict[str, dict[str, Any]] = {}
    sections: list[str] = []
    for name, base in scenarios.items():
        sc = base.with_duration(base.quick_duration_s) if quick else base
        res: dict[str, SimulationResult] = {}
        for key, s, added in (("with", sc, constraints),
                              ("without", sc.without_constraints(), ())):
            r = simulate(RunSpec(s, profile=prof, robot=robot, model_dir=model_dir,
                                 sca_model=sca_model, jsdf_model=jsdf_model, plant=plant,
                                 constraints=added, evaluator=evaluator, ground_truth=gt))
            r.metrics = write_run(r, outp / name / key, plots=False)
            res[key] = r
            if progress:
                progress(f"{s.label()}: {s.duration_s:g} s simulated")
        figs = plot_runs([res["with"], res["without"]], outp / name)
        on, off = res["with"].metrics, res["without"].metrics
        runs[name] = {"with": on, "without": off}
        claims += evaluate_claims(name, on, off)
        sections.append(_scenario_section(name, sc, on, off, figs))
    if campaign_episodes > 0:
        from boundary_learn.simulation.campaign_report import campaign_section

        sections.append(campaign_section(outp / "campaign", campaign_episodes,
                                         model_dir=model_dir, plant=plant, quick=quick,
                                         progress=progress, force=True, profile=prof,
                                         sca_model=sca_model, jsdf_model=jsdf_model,
                                         warn=warn, constraints=constraints,
                                         plugins=plugins))
    runtime = time.perf_counter() - t0
    n_pass = sum(c.passed for c in claims)
    limits = prof.arm_limits(robot)
    head = _report_head(prof, robot, plant, runs, model_dir, quick, claims, runtime,
                        next(iter(scenarios.values())).max_speed)
    text = "\n".join(head + sections + _notes(prof, robot, limits))
    atomic_write_text(outp / "report.md", text)
    summary = {
        "report": str(outp / "report.md"),
        "robot": prof.name,
        "claims": [c.__dict__ for c in claims],
        "passed": n_pass,
        "failed": len(claims) - n_pass,
        "runtime_s": runtime,
        "quick": quick,
        "runs": runs,
    }
    atomic_write_text(outp / "summary.json", json.dumps(_jsonable(summary), indent=2) + "\n")
    return summary


def _report_head(prof: Any, robot: Any, plant: str, runs: dict[str, dict[str, Any]],
                 model_dir: str | Path | None, quick: bool, claims: list[Claim], runtime: float,
                 max_speed: float) -> list[str]:
    """The report's title, setup line and claim table."""
    models = ", ".join(f"`{Path(p).name}`" for p in sorted({
        f for r in runs.values() for m in r.values() for f in m["model_files"].values()}))
    return [
        f"# Constrained passive interaction control — simulated experiments on {prof.name}",
        "",
        f"Robot: {prof.name} ({prof.description or robot.n_joints}), {robot.n_joints} joints; "
        f"scenario geometry from its profile's `[scenarios.*]` tables. "
        f"Plant: {plant}; controller: R-CBF-QP at 1 kHz on the Pinocchio model; models "
        f"{models or 'none'} from {_model_source(runs, model_dir)}; "
        f"{'quick' if quick else 'full'} durations; "
        f"{sum(c.passed for c in claims)}/{len(claims)} claims pass; wall time {runtime:.0f} s.",
        "",
        "Ground truth is exact geometry (convex collision meshes, mesh SDFs), never the learned "
        "models. The DS is the paper's f = −50(x − x*) capped at "
        f"{max_speed} m/s (see `boundary_learn/simulation/ds.py`); "
        "the controller gets the external torque estimate JᵀF_ext.",
        "",
        "| scenario | paper's claim | ours | result |",
        "|---|---|---|---|",
        *[c.row() for c in claims],
        "",
    ]


def _notes(prof: Any, robot: Any, limits: Any) -> list[str]:
    """The report's closing notes: where the setup differs from the paper's."""
    return [
        "## Notes: where this differs from the paper's setup",
        "",
        "- **DS speed cap.** The paper's f = −50(x − x*) asks for 20 m/s at 0.4 m from x*; with "
        "an arm's torque limits every step then saturates and hard ECBF rows become "
        "infeasible (joint limits were violated in that setting on the Panda). The cap keeps f "
        "conservative (Huber potential), so the passivity argument holds. `--max-speed inf` "
        "runs the paper's DS.",
        "- **Damping.** λ = 80 N·s/m (D = λI) except `eca-perturbed` (10) and `perturb` (20): "
        "with λK = 4000 N/m a 10 N push moves the EE by 2.5 mm, so the paper's perturbation "
        "would not reach the ball.",
        "- **Obstacles** are spheres (radii in each section); C3 constrains every JSDF link (the "
        "paper: link7 only in `all`). \"≥ r\" is measured from the ball centre to the exact "
        "link meshes.",
        f"- **Initial poses** are not given in the paper: the profile's home pose "
        f"{[round(float(v), 4) for v in prof.home_q(robot)]} rad (MI "
        f"{_home_mi(robot, prof):.3f} m³), or IK from it to the x₀ of a section. C4's floor "
        "ε_SA is the profile's (paper, Panda: 0.1 in `sa-jl`; `all`/`perturb` there start at "
        "the ready pose, MI ≈ 0.080, and use 0.05).",
        "- **SCA margin.** C2 uses h = Γ − m with m the model's zero-false-negative margin.",
        "- **External torque.** The controller's ECBF rows use τ_ext = JᵀF_ext (an arm's "
        "external-torque estimate); the passive law does not.",
        f"- **Limits of the real arm** ({limits.source}). The controller has the arm's "
        "joint-velocity limits (first-order CBF rows at 0.9·v_max, hard), its torque rate (a "
        "box |τₖ − τₖ₋₁| ≤ 0.98·τ̇_max·Δt around the last command, never relaxed) and its joint "
        "accelerations where known (soft rows at 0.9·a_max); the plant checks position, "
        "velocity, acceleration, torque and torque rate on every 1-ms step (`reflex_steps`; "
        "unknown limits are not checked). The QP "
        "objective is Gauss's ‖τ − τ_ref‖²_{H⁻¹} instead of the paper's task-force metric, so "
        "constraint reactions are along ∇h and do no work along a constraint surface (see "
        "`boundary_learn/control/qp.py`).",
        "- **MuJoCo contacts are off**: links may interpenetrate; penetration is measured from "
        "exact geometry.",
        "",
    ]


def _scenario_section(name: str, sc: Any, on: dict[str, Any], off: dict[str, Any],
                      figs: dict[str, str]) -> str:
    """The report's section of one scenario: its setup, the metric table with and without its
    constraints, C3's ε, and the figures."""
    lines = [f"## `{name}` — {sc.description}", "",
             f"Duration {sc.duration_s:g} s, x* = {list(sc.x_star)} m, "
             + (f"x₀ = {list(sc.x0)} m (IK from home), " if sc.x0 is not None else "")
             + (f"ε_SA = {sc.sa_floor:g} m³, " if "singularity" in sc.constraints else "")
             + f"damping λ = {sc.damping:g} N·s/m, "
             f"constraints: {', '.join(sorted(sc.constraints))}; without: joint limits "
             f"only. Obstacles: {[(list(c), r) for c, r in sc.obstacles] or 'none'}.", "",
             "| metric | with constraints | without |", "|---|---|---|"]
    for k, label in _METRIC_ROWS:
        lines.append(f"| {label} | {fmt_value(on.get(k))} | {fmt_value(off.get(k))} |")
    lines.append(f"| min h per constraint (controller's view) | "
                 f"{', '.join(f'{k} {fmt_value(v)}' for k, v in on['min_h'].items())} | "
                 f"{', '.join(f'{k} {fmt_value(v)}' for k, v in off['min_h'].items())} |")
    eca = on.get("eps_external_collision")
    if eca:
        cm = eca.get("certified_model_margin_m")
        lines.append(f"| C3's ε (m) | {fmt_value(eca.get('eps_m'))} = clearance "
                     f"{fmt_value(eca.get('clearance_m'))} + "
                     + (f"certified JSDF margin {fmt_value(cm)}"
                        if eca.get("certified_margin_added")
                        else "no certified JSDF margin") + " | – |")
    lines.append("")
    for kind in ("h", "distances", "manipulability", "energy", "force"):
        if kind in figs:
            lines.append(f"![{name} {kind}]({name}/{figs[kind]})")
    lines.append("")
    return "\n".join(lines)


def _home_mi(robot: Any, profile: Any) -> float:
    """Manipulability √det(J Jᵀ) (m³, position Jacobian) at the profile's home pose."""
    from boundary_learn.control import PinocchioDynamics, manipulability

    dyn = PinocchioDynamics.from_robot(robot, second_order=False)
    return float(manipulability(dyn.frame_jacobian(profile.home_q(robot))[:3]))
