"""``boundary-learn bench sampling``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from boundary_learn.errors import BoundaryLearnError
from boundary_learn_cli._common import (
    ModelDirOpt,
    ProfileOpt,
    RobotOpt,
    SrdfOpt,
    UrdfOpt,
    cap_workers,
    check_model_dir,
    console,
    guard,
    print_json,
    profile_from_options,
    robot_from_options,
)
from boundary_learn_cli.commands.sample import RayAddressOpt

app = typer.Typer(no_args_is_help=True, help="Benchmarks (ratios against same-run baselines).")


@app.command("sampling")
@guard
def sampling(
    n: Annotated[int, typer.Option(min=100, help="Configurations for ours and coal.")] = 20_000,
    n_naive: Annotated[int, typer.Option(min=10, help="Configurations for the naive loop.")] = 2000,
    workers: Annotated[int, typer.Option(min=1, help="Processes (ours) / threads (coal).")] = 2,
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    backend: Annotated[
        str,
        typer.Option("--backend", help="local | ray: with ray, also time dataset generation on "
                     "the local pool vs Ray (same run, same workers; the overhead ratio)."),
    ] = "local",
    ray_address: RayAddressOpt = None,
    backend_n: Annotated[
        int, typer.Option(min=100, help="--backend ray: rows of the timed dataset generation.")
    ] = 200_000,
    shard_size: Annotated[
        int, typer.Option(min=10, help="--backend ray: rows per shard (one Ray task each; "
                          "sample self-collision's default).")
    ] = 10_000,
    repeats: Annotated[
        int, typer.Option(min=1, help="--backend ray: alternating local/Ray runs (medians).")
    ] = 5,
    backends_only: Annotated[
        bool, typer.Option("--backends-only", help="--backend ray: skip the labelling "
                           "comparison (naive fcl, coal); time only local vs Ray.")
    ] = False,
) -> None:
    """Self-collision labels/s: naive python-fcl loop vs ours vs Pinocchio+coal (and, with
    --backend ray, dataset generation on the local process pool vs Ray)."""
    from boundary_learn.bench import sampling as b
    from boundary_learn.sampling.backends import check_backend

    backend = check_backend(backend, ray_address)
    if backends_only and backend != "ray":
        raise BoundaryLearnError("--backends-only needs --backend ray")
    workers = cap_workers(workers)
    _, model = robot_from_options(robot, profile, urdf, srdf)
    res: dict = {}
    if not backends_only:
        res = b.run(model, n=n, n_naive=n_naive, workers=workers)
    if backend == "ray":
        res["backends"] = b.run_backends(model, n=backend_n, shard_size=shard_size,
                                         workers=workers, repeats=repeats, address=ray_address)
    if as_json:
        print_json(res)
        return
    if not backends_only:
        _print_rates(res, "configs_per_second", "configurations / s",
                     f"self-collision labelling ({model.name})")
        console.print(f"agreement: {res['agreement']}")
    if backend == "ray":
        _print_backends(res["backends"])


def _print_backends(d: dict) -> None:
    t = Table("backend", "steady configurations / s", "end to end / s", "seconds per run",
              title=f"dataset generation, {d['workers']} workers: {d['job']}")
    for k, v in d["configs_per_second"].items():
        t.add_row(k, f"{v:,.0f}", f"{d['end_to_end_configs_per_second'][k]:,.0f}",
                  ", ".join(f"{x:.2f}" for x in d["seconds_per_run"][k]))
    console.print(t)
    ok = "[green]meets[/]" if d["meets_target"] else "[red]misses[/]"
    console.print(
        f"Ray overhead: [bold]{100 * d['ray_overhead_fraction']:+.1f} %[/] steady state ({ok} "
        f"the ≤ {100 * d['ray_overhead_target']:.0f} % target), "
        f"{100 * d['ray_overhead_end_to_end_fraction']:+.1f} % end to end; Ray start-up "
        f"{d['ray_startup_seconds']:.1f} s + first call {d['ray_first_call_seconds']:.1f} s "
        "once per command (within the target from "
        f"{d['rows_from_which_ray_startup_within_target']:,} rows on); identical shards: "
        f"{d['identical']}; load average before/after: {d['load_average_1_5_15min']}"
    )


def _print_rates(res: dict, key: str, unit: str, title: str) -> None:
    """Table of throughputs ``res[key]`` and the ``res['ratios']`` lines."""
    t = Table("method", unit, title=title)
    for k, v in res[key].items():
        t.add_row(k, f"{v:,.0f}")
    console.print(t)
    for k, v in res["ratios"].items():
        console.print(f"{k}: [bold]{v:.2f}×[/]")


@app.command("evaluator")
@guard
def evaluator(
    sca_model: Annotated[
        Path | None, typer.Option("--sca", help="SCA model file (default: the robot profile's "
                                  "sca file in --model-dir, else the bundled one).")
    ] = None,
    jsdf_model: Annotated[
        Path | None, typer.Option("--jsdf", help="JSDF model file (default: the robot "
                                  "profile's jsdf file in --model-dir, else the bundled one).")
    ] = None,
    model_dir: ModelDirOpt = None,
    batch: Annotated[int, typer.Option(min=10, help="Batch size.")] = 10_000,
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Value+gradient+Hessian: closed-form numpy vs torch autograd (single q and batch)."""
    from boundary_learn.bench import evaluator as b
    from boundary_learn.export import load_model

    prof = profile_from_options(robot, profile, urdf, srdf)
    check_model_dir(model_dir)
    sca_model = sca_model or prof.find_model("sca", model_dir)
    jsdf_model = jsdf_model or prof.find_model("jsdf", model_dir)
    sca, jsdf_m = load_model(sca_model), load_model(jsdf_model)
    if robot is not None or profile is not None or urdf is not None:
        rob = prof.robot()
        sca.check_robot(rob)
        jsdf_m.check_robot(rob)
    if sca.kind != "sca" or jsdf_m.kind != "jsdf":
        raise BoundaryLearnError(
            f"--sca {sca_model} is a {sca.kind} model and --jsdf {jsdf_model} a {jsdf_m.kind} "
            "model; give an SCA and a JSDF model file"
        )
    res = b.run(sca, jsdf_m, batch=batch)
    if as_json:
        print_json(res)
        return
    for k, v in res.items():
        if k != "ratios":
            console.print(f"{k}: {v:.1f}" if isinstance(v, float) else f"{k}: {v}")
    for k, v in res["ratios"].items():
        console.print(f"{k}: [bold]{v:.1f}×[/]")


@app.command("controller")
@guard
def controller(
    iterations: Annotated[int, typer.Option(min=10, help="Timed control steps (ours).")] = 3000,
    cvxpy_iterations: Annotated[
        int, typer.Option(min=1, help="Steps re-solved with the parametrised CVXPY problem.")
    ] = 300,
    cvxpy_rebuild_iterations: Annotated[
        int, typer.Option(min=1, help="Steps with the CVXPY problem formulated each step.")
    ] = 100,
    cvxpy_solver: Annotated[str, typer.Option(help="CVXPY back-end.")] = "CLARABEL",
    solver: Annotated[str, typer.Option(help="Our QP back-end (daqp, quadprog).")] = "daqp",
    sca_model: Annotated[
        Path | None, typer.Option(help="SCA model file (default: the campaign's, [models] sca).")
    ] = None,
    jsdf_model: Annotated[
        Path | None,
        typer.Option(help="JSDF model file (default: the campaign's, [models] jsdf)."),
    ] = None,
    variants: Annotated[
        bool, typer.Option(help="Also time the control models, the loop without the floor rows "
                           "and full Hessians.")
    ] = True,
    floor: Annotated[
        bool, typer.Option("--floor/--no-floor", help="The floor rows in the headline loop (on "
                           "in the campaign).")
    ] = True,
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    evaluator: Annotated[
        str, typer.Option("--evaluator", help="numpy (default) | c: the model files evaluated "
                          "by their generated C (then also timed with numpy, same run).")
    ] = "numpy",
) -> None:
    """One full R-CBF-QP control step (state in, τ out), C1–C4 and the floor active: ours vs
    CVXPY; median, p99 and max of every timing.

    The headline is the campaign's controller (its models and constraints). The robot (default
    panda) gives the home pose, every limit and the model file names; a robot without its
    trained models runs with analytic stand-ins (reported in ``evaluators``)."""
    from boundary_learn.bench import controller as b
    from boundary_learn.models import as_path

    sca_model, jsdf_model = (None if p is None else as_path(p) for p in (sca_model, jsdf_model))
    for p in (sca_model, jsdf_model):
        if p is not None and not p.exists():
            raise BoundaryLearnError(f"model file {p} does not exist")
    from boundary_learn.control.qp_solvers import available_solvers

    if solver != "auto" and solver not in available_solvers():
        raise BoundaryLearnError(
            f"--solver {solver!r} is not available; choose from {available_solvers()} or auto"
        )
    import cvxpy

    if cvxpy_solver.upper() not in cvxpy.installed_solvers():
        raise BoundaryLearnError(
            f"--cvxpy-solver {cvxpy_solver!r} is not installed; choose from "
            f"{sorted(cvxpy.installed_solvers())}"
        )
    from boundary_learn.export.c.compiled import EVALUATOR_BACKENDS

    if evaluator not in EVALUATOR_BACKENDS:
        raise BoundaryLearnError(f"--evaluator must be one of {', '.join(EVALUATOR_BACKENDS)}, "
                                 f"got {evaluator!r}")
    prof, robot_model = robot_from_options(robot, profile, urdf, srdf)
    res = b.run(
        evaluator=evaluator,
        iterations=iterations,
        cvxpy_iterations=cvxpy_iterations,
        cvxpy_rebuild_iterations=cvxpy_rebuild_iterations,
        cvxpy_solver=cvxpy_solver,
        solver=solver,
        sca_path=sca_model,
        jsdf_path=jsdf_model,
        variants=variants,
        profile=prof,
        robot=robot_model,
        floor=floor,
    )
    if as_json:
        print_json(res)
        return
    t = Table("path", "median µs", "p99 µs", "max µs",
              title=f"R-CBF-QP control step ({res['robot']}, "
                    f"{'C1–C4 + floor' if floor else 'C1–C4'})")

    def times(r: dict[str, Any]) -> list[str]:
        return [f"{r[k]:,.0f}" if r.get(k) is not None else "–"
                for k in ("step_median_us", "step_p99_us", "step_max_us")]

    t.add_row(f"ours ({res['solver']}), the campaign's models", *times(res))
    for key, label in (("cvxpy_rebuild", "CVXPY, formulated each step"),
                       ("cvxpy", "CVXPY, parametrised")):
        r = res[key]
        t.add_row(f"{label} ({r['solver']})", *times(r))
    for name, v in res["variants"].items():
        t.add_row(f"ours, {name.replace('_', ' ')}", *times(v))
    console.print(t)
    console.print(f"headline: {res['headline']}")
    for k, v in res["ratios"].items():
        console.print(f"{k}: [bold]{v:.1f}×[/]")
    console.print(f"evaluators: {res['evaluators']}")
    console.print(f"max |τ_ours − τ_cvxpy|: {res['max_abs_tau_diff_Nm']:.2e} N·m; "
                  f"fallback levels: {res['fallback_levels']}; meets targets: "
                  f"{res['meets_targets']}")


@app.command("codegen")
@guard
def codegen(
    models: Annotated[
        list[Path] | None, typer.Argument(help="Model files (default: every models/*.npz).")
    ] = None,
    batch: Annotated[int, typer.Option(min=10, help="Batch size of the Hessian timing.")] = 1000,
    repeats: Annotated[int, typer.Option(min=5, help="Single-q calls timed per path.")] = 300,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Generated C vs the numpy evaluator per model form (same run): single-q value + gradient +
    directional curvature, and batched Hessians."""
    from boundary_learn.bench import codegen as b

    paths = list(models) if models else sorted(Path("models").glob("*.npz"))
    for p in paths:
        if not p.is_file():
            raise BoundaryLearnError(f"model file {p} does not exist")
    res = b.run(paths, batch=batch, repeats=repeats)
    if as_json:
        print_json(res)
        return
    t = Table("model", "form", "numpy µs", "C (Python) µs", "C µs", "C vs numpy",
              f"batch {batch} Hessian numpy/C ms",
              title="single q: value + gradient + q̇ᵀ∇²Γq̇ (JSDF: all links, 1 point)")
    for name, r in res["models"].items():
        s = r["single_directional_us"]
        bh = r[f"batch{batch}_hessian_ms"]
        t.add_row(name, r["form"], f"{s['numpy']:.1f}", f"{s['c_from_python']:.1f}",
                  f"{s['c']:.2f}", f"{r['single_directional_ratio']['c']:.1f}×",
                  f"{bh['numpy']:.1f} / {bh['c']:.1f}")
    console.print(t)


@app.command("jsdf")
@guard
def jsdf(
    n_points: Annotated[int, typer.Option(min=1000, help="Points per link (ours).")] = 50_000,
    n_baseline: Annotated[int, typer.Option(min=100, help="Points per link (baselines).")] = 2000,
    workers: Annotated[int, typer.Option(min=1, help="Processes for the dataset timing.")] = 2,
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Signed point-link distances/s: ours vs trimesh vs python-fcl, plus dataset throughput."""
    from boundary_learn.bench import jsdf as b

    _, model = robot_from_options(robot, profile, urdf, srdf)
    res = b.run(model, n_points=n_points, n_baseline=n_baseline, workers=cap_workers(workers))
    if as_json:
        print_json(res)
        return
    _print_rates(res, "point_link_distances_per_second", "point-link distances / s",
                 f"signed distances ({model.name})")
    d = res["dataset"]
    console.print(f"dataset generation ({d['workers']} workers): "
                  f"{d['point_link_distances_per_second']:,.0f} distances/s → 5000 × 1000 × "
                  f"{d['links']} in ~{d['projected_5000x1000_seconds']:.0f} s")
