"""``boundary-learn campaign``: a seeded randomized safety campaign (all constraints on, exact
geometry and the real arm's limits checked on every 1-ms step)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from boundary_learn.errors import ConfigError
from boundary_learn_cli._common import (
    ControlJitterOpt,
    ControlPeriodOpt,
    FrictionCoulombOpt,
    FrictionViscousOpt,
    KnownPushOpt,
    MassScaleOpt,
    ModelDirOpt,
    ObserverGainOpt,
    PayloadComOpt,
    PayloadKgOpt,
    ProfileOpt,
    QdNoiseOpt,
    QNoiseOpt,
    RobotOpt,
    SrdfOpt,
    UrdfOpt,
    check_model_dir,
    console,
    err_console,
    guard,
    plant_variant_from_options,
    print_json,
    profile_from_options,
    warn,
)
from boundary_learn_cli._run import (
    ConstraintOpt,
    PluginOpt,
    constraint_specs,
    load_plugins,
    plugin_paths,
)


@guard
def campaign(
    episodes: Annotated[int, typer.Option("--episodes", help="Number of episodes (>= 1).")],
    out: Annotated[Path, typer.Option("--out", help="Campaign folder (created; resumable).")],
    seed: Annotated[int, typer.Option("--seed", help="Campaign seed; episode i draws from "
                                                     "numpy's SeedSequence of (seed, i).")] = 0,
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
    model_dir: ModelDirOpt = None,
    sca_model: Annotated[
        Path | None, typer.Option("--sca-model", help="SCA model file (overrides --model-dir's).")
    ] = None,
    jsdf_model: Annotated[
        Path | None,
        typer.Option("--jsdf-model", help="JSDF model file (overrides --model-dir's)."),
    ] = None,
    duration: Annotated[
        float | None,
        typer.Option("--duration", help="Simulated time per episode (s); default: the "
                                        "library's CampaignConfig.duration_s."),
    ] = None,
    workers: Annotated[
        int, typer.Option("--workers", help="Parallel episode processes (capped at the cores).")
    ] = 1,
    plant: Annotated[str, typer.Option("--plant", help="mujoco (default) | pinocchio.")] = (
        "mujoco"
    ),
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object (the aggregate), no progress.")
    ] = False,
    force: Annotated[
        bool, typer.Option("--force", help="Delete a different campaign found in --out.")
    ] = False,
    floor: Annotated[
        bool, typer.Option("--floor/--no-floor", help="The floor constraint (every link above "
                           "the profile's floor and off its table box); the truth measures the "
                           "floor either way.")
    ] = True,
    payload_kg: PayloadKgOpt = 0.0,
    payload_com: PayloadComOpt = (0.0, 0.0, 0.05),
    mass_scale: MassScaleOpt = 1.0,
    friction_viscous: FrictionViscousOpt = 0.0,
    friction_coulomb: FrictionCoulombOpt = 0.0,
    q_noise: QNoiseOpt = 0.0,
    qd_noise: QdNoiseOpt = 0.0,
    control_period: ControlPeriodOpt = 0.001,
    control_jitter: ControlJitterOpt = 0.0,
    push_max: Annotated[
        float | None, typer.Option("--push-max", help="Largest push magnitude (N); default: "
                                   "the library's push_force_N range (5–30 N).")] = None,
    observer_gain: ObserverGainOpt = None,
    known_push: KnownPushOpt = True,
    draw_plant: Annotated[
        bool, typer.Option("--draw-plant", help="Each episode draws its plant within the "
                           "bounds: payload in [0, --payload-kg], mass scale in 1 ± "
                           "|--mass-scale − 1|.")] = False,
    constraint: ConstraintOpt = None,
    plugin: PluginOpt = None,
) -> None:
    """Run (or resume) a randomized safety campaign; write DIR/episode-NNNN/{log.npz,
    metrics.json} and DIR/campaign.json. Rerunning the same command skips finished episodes."""
    import dataclasses

    from boundary_learn.simulation.campaign import CampaignConfig, run_campaign, usable_cpus
    load_plugins(plugin)
    added = constraint_specs(constraint)
    prof = profile_from_options(robot, profile, urdf, srdf)  # checks the options and files
    variant = plant_variant_from_options(payload_kg, payload_com, mass_scale, friction_viscous,
                                         friction_coulomb, q_noise, qd_noise, control_period,
                                         control_jitter)
    cfg = CampaignConfig(
        episodes=episodes, seed=seed, robot=prof.name, profile=prof,
        model_dir=str(check_model_dir(model_dir)) if model_dir is not None else None,
        sca_model=str(sca_model) if sca_model is not None else None,
        jsdf_model=str(jsdf_model) if jsdf_model is not None else None,
        plant=plant, workers=workers, floor_constraint=floor, variant=variant,
        observer_gain=observer_gain, known_push=known_push, draw_plant=draw_plant,
        constraints=added, plugins=plugin_paths(plugin),
    )
    if push_max is not None:
        if not push_max > 0:
            raise ConfigError(f"--push-max must be > 0 N, got {push_max}")
        lo = min(cfg.push_force_N[0], float(push_max))
        cfg = dataclasses.replace(cfg, push_force_N=(lo, float(push_max)))
    if duration is not None:
        cfg = dataclasses.replace(cfg, duration_s=float(duration))
    cfg.validate()
    if workers > usable_cpus() and not as_json:
        err_console.print(f"note: --workers {workers} capped at the {usable_cpus()} usable "
                          "cores", highlight=False)
    if as_json:
        result = run_campaign(cfg, out, force=force, warn=warn)
        print_json(dict(result["aggregate"], out=str(out), seed=seed,
                        runtime_s=result["runtime_s"], ran_episodes=result["ran_episodes"]))
        return
    result = _run_with_progress(cfg, out, force, episodes)
    for line in _summary_lines(result, prof.name, seed, out):
        console.print(line, highlight=False)


def _run_with_progress(cfg: Any, out: Path, force: bool, episodes: int) -> dict[str, Any]:
    """``run_campaign`` with a progress bar that counts the episodes with a violation."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from boundary_learn.simulation.campaign import run_campaign

    counts = {"bad": 0}
    bar = Progress(TextColumn("campaign"), BarColumn(), MofNCompleteColumn(),
                   TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.description}"),
                   console=console)
    task = bar.add_task("", total=episodes, start=False)

    def progress(done: int, total: int, s: dict[str, Any] | None) -> None:
        if s is None:  # the folder and models are checked: show the bar from now on
            bar.start()
            bar.start_task(task)
        else:
            f = s["flags"]
            counts["bad"] += bool(f.get("hard_violation") or f["true_self_collision"]
                                  or f["sphere_penetration"] or f["joint_limit_violation"]
                                  or f["velocity_limit_violation"]
                                  or f["torque_limit_violation"]
                                  or f["torque_rate_violation"]
                                  or f.get("floor_penetration"))
        bar.update(task, completed=done,
                   description=f"episodes with a violation: {counts['bad']}")

    try:
        return run_campaign(cfg, out, force=force, progress=progress, warn=warn)
    finally:
        bar.stop()


def _summary_lines(result: dict[str, Any], robot: str, seed: int, out: Path) -> list[str]:
    """The human-readable summary of a finished campaign (``--json`` prints the aggregate)."""
    a = result["aggregate"]
    w = a["worst"]

    def wv(key: str, fmt: str) -> str:
        v = w.get(key)
        return "–" if v is None else f"{format(v['value'], fmt)} (episode {v['episode']})"

    n = a["episodes"]
    lines = [
        f"{robot}: {n} episodes ({result['ran_episodes']} run now, "
        f"{result['runtime_s']:.0f} s), "
        f"seed {seed}: {out / 'campaign.json'}",
        f"  self-collision episodes      {a['true_self_collision_episodes']}/{n}",
        f"  sphere penetration episodes  {a['sphere_penetration_episodes']}/{n}",
        f"  joint-limit violations       {a['joint_limit_violation_episodes']}/{n}",
        f"  velocity-limit violations    {a['velocity_limit_violation_episodes']}/{n}",
        f"  torque-limit violations      {a['torque_limit_violation_episodes']}/{n}",
        f"  torque-rate violations       {a['torque_rate_violation_episodes']}/{n}",
        f"  floor penetration episodes   {a['floor_penetration_episodes']}/{n}",
        f"  any hard-row violation       {a['hard_violation_episodes']}/{n}",
        f"  reflex episodes (any limit)  {a['reflex_episodes']}/{n}",
        f"  settled                      {a['settled_episodes']}/{n} (at the target "
        f"{a['reached_target_episodes']}, at a constrained equilibrium "
        f"{a['constrained_equilibrium_episodes']})",
        f"  targets with a feasible rest {a['feasible_target_episodes']}/{n}: reached "
        f"{a['reached_feasible_target_episodes']}; infeasible "
        f"{a['infeasible_target_episodes']}: at an equilibrium "
        f"{a['equilibrium_infeasible_target_episodes']}",
        f"  fallback steps               {a['fallback_steps']}/{a['steps']} "
        f"({100 * (a['fallback_step_fraction'] or 0):.3f} %)",
        f"  worst: min self distance {wv('min_self_distance_m', '.4f')} m, min sphere "
        f"clearance {wv('min_sphere_clearance_m', '.4f')} m, min floor clearance "
        f"{wv('min_floor_clearance_m', '.4f')} m, max speed ratio "
        f"{wv('max_joint_speed_ratio', '.2f')}, max torque rate "
        f"{wv('max_torque_rate_Nm_s', '.0f')} N·m/s",
    ]
    return lines
