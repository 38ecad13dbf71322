"""``boundary-learn simulate`` (one scenario) and ``boundary-learn report`` (all of them)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from boundary_learn_cli._common import (
    ControlJitterOpt,
    ControlPeriodOpt,
    ForceOpt,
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
    guard,
    new_output_dir,
    plant_variant_from_options,
    refuse_nonempty_dir,
    robot_from_options,
    warn,
)
from boundary_learn_cli._run import (
    ConstraintOpt,
    PluginOpt,
    constraint_specs,
    load_plugins,
    plugin_paths,
)

ScaModelOpt = Annotated[
    Path | None, typer.Option("--sca-model", help="SCA model file (instead of --model-dir's).")
]
JsdfModelOpt = Annotated[
    Path | None, typer.Option("--jsdf-model", help="JSDF model file (instead of --model-dir's).")
]
PlantOpt = Annotated[str, typer.Option("--plant", help="mujoco (default) | pinocchio (ABA).")]
EvaluatorOpt = Annotated[
    str, typer.Option("--evaluator", help="numpy (default) | c: the learned models evaluated by "
                      "their generated C (compiled on demand with the system compiler, cached).")
]


def _check_evaluator(evaluator: str) -> None:
    from boundary_learn.errors import ConfigError
    from boundary_learn.export.c.compiled import EVALUATOR_BACKENDS

    if evaluator not in EVALUATOR_BACKENDS:
        raise ConfigError(f"--evaluator must be one of {', '.join(EVALUATOR_BACKENDS)}, got "
                          f"{evaluator!r}")


@guard
def simulate(
    scenario: Annotated[
        str, typer.Option("--scenario", help="A registered scenario: the paper's sca-jl, "
                          "eca-jl, eca-perturbed, sa-jl, all, and perturb (an unknown name "
                          "lists every registered one).")
    ],
    out: Annotated[Path, typer.Option("--out", help="Output directory.")],
    no_constraints: Annotated[
        bool, typer.Option("--no-constraints", help="Drop the scenario's C2/C3/C4 (keep JL).")
    ] = False,
    model_dir: ModelDirOpt = None,
    sca_model: ScaModelOpt = None,
    jsdf_model: JsdfModelOpt = None,
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
    duration: Annotated[
        float | None, typer.Option("--duration", help="Override the duration (s).")
    ] = None,
    plant: PlantOpt = "mujoco",
    max_speed: Annotated[
        float | None,
        typer.Option("--max-speed", help="Cap on ‖f(x)‖ in m/s (inf: the paper's uncapped DS)."),
    ] = None,
    sca_form: Annotated[
        str, typer.Option("--sca-form",
                          help="classification (paper) | distance | pairwise model file.")
    ] = "classification",
    no_plots: Annotated[bool, typer.Option("--no-plots", help="Skip the PNG figures.")] = False,
    gif: Annotated[
        bool, typer.Option("--gif", help="Also render run.gif offscreen (MUJOCO_GL=egl).")
    ] = False,
    force: ForceOpt = False,
    evaluator: EvaluatorOpt = "numpy",
    payload_kg: PayloadKgOpt = 0.0,
    payload_com: PayloadComOpt = (0.0, 0.0, 0.05),
    mass_scale: MassScaleOpt = 1.0,
    friction_viscous: FrictionViscousOpt = 0.0,
    friction_coulomb: FrictionCoulombOpt = 0.0,
    q_noise: QNoiseOpt = 0.0,
    qd_noise: QdNoiseOpt = 0.0,
    control_period: ControlPeriodOpt = 0.001,
    control_jitter: ControlJitterOpt = 0.0,
    observer_gain: ObserverGainOpt = None,
    known_push: KnownPushOpt = True,
    constraint: ConstraintOpt = None,
    plugin: PluginOpt = None,
) -> None:
    """Simulate one of the paper's experiments on a robot (geometry from its profile's
    [scenarios.*] tables); write metrics.json, log.npz and figures. The plant options make the
    simulated arm differ from the controller's model (recorded as ``plant_variant``)."""
    if gif:
        import os

        os.environ.setdefault("MUJOCO_GL", "egl")  # before MuJoCo is imported
    from boundary_learn.errors import ConfigError
    from boundary_learn.simulation.output import write_run
    from boundary_learn.simulation.runner import simulate as run_scenario
    from boundary_learn.simulation.scenarios import get_scenario
    from boundary_learn.simulation.spec import RunSpec

    check_model_dir(model_dir)
    _check_evaluator(evaluator)
    _check_plant(plant)
    variant = plant_variant_from_options(payload_kg, payload_com, mass_scale, friction_viscous,
                                         friction_coulomb, q_noise, qd_noise, control_period,
                                         control_jitter)
    if observer_gain is not None and not observer_gain > 0:
        raise ConfigError(f"--observer-gain must be > 0 s⁻¹, got {observer_gain}")
    from boundary_learn.simulation.models import SCA_FORMS

    if sca_form not in SCA_FORMS:
        raise ConfigError(f"unknown SCA form {sca_form!r} (--sca-form); choose one of "
                          f"{', '.join(SCA_FORMS)}")
    if duration is not None:
        from boundary_learn.simulation.scenarios import check_duration

        check_duration(duration)  # before the robot is read
    load_plugins(plugin)
    added = constraint_specs(constraint)
    prof, rob = robot_from_options(robot, profile, urdf, srdf)
    sc = get_scenario(scenario, prof, robot=rob)
    refuse_nonempty_dir(out, force)
    if duration is not None:
        from boundary_learn.simulation.scenarios import check_duration

        sc = sc.with_duration(check_duration(duration))
    if max_speed is not None:
        if not max_speed > 0:
            raise ConfigError(f"--max-speed must be > 0 m/s, got {max_speed}")
        import dataclasses

        sc = dataclasses.replace(sc, max_speed=float(max_speed))
    if no_constraints:
        sc = sc.without_constraints()
    spec = RunSpec(sc, profile=prof, robot=rob, model_dir=model_dir, sca_model=sca_model,
                   jsdf_model=jsdf_model, sca_form=sca_form, plant=plant, variant=variant,
                   constraints=added, evaluator=evaluator, observer_gain=observer_gain,
                   external_torque_estimate=known_push)
    with new_output_dir(out):
        r = run_scenario(spec)
        m = write_run(r, out, plots=not no_plots)
    clr = m["true_min_obstacle_clearance_m"]
    bal = m["passivity_min_balance_J"]
    console.print(
        f"{prof.name} {sc.label()}: {m['steps']} steps, "
        f"final error {m['final_position_error_m']:.4f} m, "
        f"min self distance {m['true_min_self_distance_m']:.4f} m, "
        + (f"min obstacle clearance {clr:.4f} m, " if clr is not None else "")
        + f"min JL margin {m['min_joint_limit_margin_rad']:.3f} rad, "
        f"min MI {m['min_manipulability']:.4f}, fallbacks {m['qp_fallback_steps']}, "
        + (f"min passivity balance {bal:.2e} J" if bal is not None else "no passive interval"),
        highlight=False,
    )
    from boundary_learn.simulation.runner import sphere_clearance_warning

    clr_warning = sphere_clearance_warning(m)
    if clr_warning:
        warn(clr_warning)
    if gif:
        from boundary_learn.simulation.render import render_gif

        render_gif(r, rob, out / "run.gif")
        console.print(f"wrote {out / 'run.gif'}", highlight=False)
    console.print(f"wrote {out / 'metrics.json'}", highlight=False)


@guard
def report(
    out: Annotated[Path, typer.Option("--out", help="Output directory.")] = Path("report_out"),
    model_dir: ModelDirOpt = None,
    sca_model: ScaModelOpt = None,
    jsdf_model: JsdfModelOpt = None,
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
    quick: Annotated[bool, typer.Option("--quick", help="Short durations (about a minute).")] = (
        False
    ),
    plant: PlantOpt = "mujoco",
    force: ForceOpt = False,
    campaign_episodes: Annotated[int, typer.Option(
        "--campaign-episodes", help="Add a randomized safety campaign of N episodes (0: none).",
    )] = 0,
    evaluator: EvaluatorOpt = "numpy",
    constraint: ConstraintOpt = None,
    plugin: PluginOpt = None,
) -> None:
    """Run every scenario with and without constraints on a robot; write report.md (the paper's
    claims vs ours). --constraint adds a registered constraint to every constrained run and
    to the campaign's episodes."""
    from boundary_learn.errors import ConfigError
    from boundary_learn.simulation.report import write_report

    if campaign_episodes < 0:
        raise ConfigError(f"--campaign-episodes must be >= 0, got {campaign_episodes}")
    check_model_dir(model_dir)
    _check_evaluator(evaluator)
    _check_plant(plant)
    load_plugins(plugin)
    added = constraint_specs(constraint)
    prof, rob = robot_from_options(robot, profile, urdf, srdf)
    refuse_nonempty_dir(out, force)
    with new_output_dir(out):
        s = write_report(out, model_dir, quick, plant=plant,
                         progress=lambda line: console.print(line, highlight=False),
                         campaign_episodes=campaign_episodes, profile=prof, robot=rob,
                         sca_model=sca_model, jsdf_model=jsdf_model, evaluator=evaluator,
                         warn=warn, constraints=added,
                         plugins=plugin_paths(plugin))
    console.print(f"{prof.name}: {s['passed']}/{s['passed'] + s['failed']} claims pass "
                  f"({s['runtime_s']:.0f} s): {s['report']}", highlight=False)
    if s["failed"]:
        for c in s["claims"]:
            if not c["passed"]:
                console.print(f"  fail: {c['scenario']}: {c['claim']} — ours {c['ours']}",
                              highlight=False)


def _check_plant(plant: str) -> None:
    from boundary_learn.errors import ConfigError
    from boundary_learn.simulation.plant import PLANTS

    if plant not in PLANTS:
        raise ConfigError(f"unknown plant {plant!r} (--plant); choose one of {', '.join(PLANTS)}")
