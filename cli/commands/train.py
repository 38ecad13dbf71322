"""``boundary-learn train sca | jsdf`` and ``boundary-learn evaluate``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from boundary_learn.errors import ConfigError
from boundary_learn_cli._common import (
    ForceOpt,
    ProfileOpt,
    RobotOpt,
    SrdfOpt,
    UrdfOpt,
    check_writable_dir,
    console,
    guard,
    print_json,
    refuse_existing_file,
    robot_for_artifact,
    robot_options_given,
)

app = typer.Typer(no_args_is_help=True, help="Train Tanh MLP boundary models; export to numpy.")


def parse_arch(arch: str) -> tuple[int, ...]:
    from boundary_learn.errors import ConfigError

    try:
        widths = tuple(int(w) for w in arch.split(",") if w.strip())
    except ValueError:
        msg = f"--arch must be comma-separated widths like 80,50,30,10, got {arch!r}"
        raise ConfigError(msg) from None
    if not widths or min(widths) < 1:
        raise ConfigError(f"--arch must list positive widths, got {arch!r}")
    return widths


def epoch_printer(every: int = 1):
    def show(state: Any, m: dict[str, float]) -> None:
        if state.epoch % every == 0:
            parts = ", ".join(
                f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                for k, v in m.items() if k != "epoch"
            )
            console.print(f"epoch {state.epoch}: {parts}", highlight=False)

    return show


DataOpt = Annotated[Path, typer.Option("--data", help="Training dataset directory.")]
OutOpt = Annotated[Path, typer.Option("--out", help="Model file to write (.npz).")]


@app.command("sca")
@guard
def sca(
    data: DataOpt,
    out: OutOpt,
    form: Annotated[str, typer.Option(help="classification (paper) | distance (metres)")] = (
        "classification"
    ),
    arch: Annotated[str, typer.Option(help="Hidden widths.")] = "80,50,30,10",
    epochs: Annotated[int, typer.Option(min=1)] = 200,
    batch_size: Annotated[int, typer.Option(min=1)] = 4096,
    lr: Annotated[float, typer.Option()] = 3e-3,
    patience: Annotated[int, typer.Option(min=1)] = 20,
    minutes: Annotated[float | None, typer.Option(help="Wall-clock budget (resumable).")] = None,
    seed: Annotated[int, typer.Option()] = 0,
    max_rows: Annotated[int | None, typer.Option(help="Use at most this many rows.")] = None,
    distance_clip: Annotated[float, typer.Option(help="distance form: clip (m).")] = 0.10,
    uniform_test: Annotated[
        Path | None, typer.Option(help="Independent uniform test dataset (with distances).")
    ] = None,
    near_test: Annotated[
        Path | None, typer.Option(help="Independent dataset for the near-boundary test set.")
    ] = None,
    device: Annotated[str, typer.Option(help="cpu | cuda | auto")] = "auto",
    periodic: Annotated[str, typer.Option(
        "--periodic", help="auto: joints whose range spans a full turn (>= 2π, or continuous) "
        "enter as (sin q, cos q), so Γ is exactly periodic in them | none: raw q.")] = "auto",
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
    force: ForceOpt = False,
) -> None:
    """Train the self-collision boundary Γ_SCA(q) and export it (the robot options, when given,
    must name the robot the dataset was made for)."""
    from boundary_learn.training import validate as val
    from boundary_learn.training.loop import LoopConfig
    from boundary_learn.training.sca import SCATrainConfig, describe, train_sca

    # Everything that can be wrong is checked before the first epoch.
    val.check_options(lr=lr, seed=seed, max_rows=max_rows, minutes=minutes)
    hidden = parse_arch(arch)
    if not distance_clip > 0:
        raise ConfigError(f"--distance-clip must be > 0 m, got {distance_clip}")
    refuse_existing_file(out, force, "model file")
    check_writable_dir(out.parent)
    device = val.check_device(device)
    ds = val.open_training_data(data, "self_collision")
    if robot_options_given(robot, profile, urdf) or srdf is not None:
        robot_for_artifact(ds.manifest["robot"], robot, profile, urdf, srdf,
                           what=f"--data {data}", dataset_dir=data)
    if form not in ("classification", "distance"):
        raise ConfigError(f"--form must be classification or distance, got {form!r}")
    if periodic not in ("auto", "none"):
        raise ConfigError(f"--periodic must be auto or none, got {periodic!r}")
    val.check_sca_classes(ds, max_rows, form)
    val.check_sca_test_sets(uniform_test, near_test, ds)
    val.check_checkpoint(out.with_name(out.name + ".ckpt.npz"))
    cfg = SCATrainConfig(
        form=form,  # type: ignore[arg-type]
        hidden=hidden,
        distance_clip_m=distance_clip,
        max_rows=max_rows,
        periodic=periodic,
        loop=LoopConfig(epochs=epochs, batch_size=batch_size, lr=lr, patience=patience,
                        minutes=minutes, seed=seed, device=device),
    )
    r = train_sca(data, out, cfg, uniform_test=uniform_test, near_test=near_test,
                  progress=epoch_printer())
    console.print(f"wrote {r['out']} ({r['training']['epochs_run']} epochs, "
                  f"stopped: {r['training']['stopped']})")
    console.print(describe(r["metrics"]), highlight=False)


@app.command("jsdf")
@guard
def jsdf(
    data: DataOpt,
    out: OutOpt,
    form: Annotated[str, typer.Option(help="structured (per-link SDF ∘ FK) | monolithic")] = (
        "structured"
    ),
    arch: Annotated[str | None, typer.Option(help="Hidden widths (default per form).")] = None,
    epochs: Annotated[int, typer.Option(min=1)] = 100,
    batch_size: Annotated[int, typer.Option(min=1)] = 8192,
    lr: Annotated[float, typer.Option()] = 3e-3,
    patience: Annotated[int, typer.Option(min=1)] = 15,
    minutes: Annotated[float | None, typer.Option(help="Wall-clock budget (resumable).")] = None,
    seed: Annotated[int, typer.Option()] = 0,
    max_rows: Annotated[int | None, typer.Option(help="Use at most this many rows.")] = None,
    test: Annotated[
        Path | None, typer.Option(help="Independent JSDF test dataset (other configurations).")
    ] = None,
    device: Annotated[str, typer.Option(help="cpu | cuda | auto")] = "auto",
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
    force: ForceOpt = False,
) -> None:
    """Train the joint-space SDF Γᵢ(q, x) for every link and export it (the structured form needs
    the robot's kinematics: --robot/--profile/--urdf, default the dataset's bundled robot)."""
    from boundary_learn.training import validate as val
    from boundary_learn.training.jsdf import JsdfTrainConfig, train_jsdf
    from boundary_learn.training.loop import LoopConfig

    val.check_options(lr=lr, seed=seed, max_rows=max_rows, minutes=minutes)
    if form not in ("structured", "monolithic"):
        raise ConfigError(f"--form must be structured or monolithic, got {form!r}")
    hidden = parse_arch(arch) if arch else ((64, 64, 64) if form == "structured"
                                            else (256, 256, 256, 256))
    refuse_existing_file(out, force, "model file")
    check_writable_dir(out.parent)
    device = val.check_device(device)
    ds = val.open_training_data(data, "jsdf")
    if test is not None:
        val.check_test_set(test, option="--test", kind="jsdf", train=ds)
    val.check_checkpoint(out.with_name(out.name + ".ckpt.npz"))
    _, rob = robot_for_artifact(ds.manifest["robot"], robot, profile, urdf, srdf,
                                what=f"--data {data}", dataset_dir=data)

    cfg = JsdfTrainConfig(
        form=form,  # type: ignore[arg-type]
        hidden=hidden,
        max_rows=max_rows,
        loop=LoopConfig(epochs=epochs, batch_size=batch_size, lr=lr, patience=patience,
                        minutes=minutes, seed=seed, device=device),
    )
    r = train_jsdf(data, out, cfg, test=test, robot=rob, progress=epoch_printer())
    mt = r["metrics"]
    console.print(f"wrote {r['out']}")
    for link, v in mt["per_link"].items():
        console.print(f"  {link:>12}: MAE {v['mae_cm']:.3f} cm, near (≤10 cm) MAE "
                      f"{v['near_mae_cm']:.3f} cm, RMSE {v['near_rmse_cm']:.3f} cm, max "
                      f"{v['max_cm']:.2f} cm", highlight=False)
    console.print(f"worst near-surface MAE {mt['worst_near_mae_cm']:.3f} cm, worst max "
                  f"{mt['worst_max_cm']:.2f} cm", highlight=False)


def evaluate(
    model: Annotated[Path, typer.Argument(help="Model file (.npz).")],
    data: Annotated[Path, typer.Option("--data", help="Dataset with exact labels.")],
    near_band: Annotated[float, typer.Option(help="SCA: near-boundary |d| (m).")] = 0.02,
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
    as_json: Annotated[bool, typer.Option("--json")] = False,
) -> None:
    """Metrics of a model file on any dataset of its robot (exact-geometry labels); the robot
    options, when given, must name the robot of both."""
    import numpy as np

    from boundary_learn.dataset import check_robot, load_dataset
    from boundary_learn.errors import ConfigError
    from boundary_learn.export import load_model
    from boundary_learn.training.metrics import (
        describe_free_space,
        free_space_rejected,
        jsdf_report,
        sca_classification_metrics,
    )

    if not (np.isfinite(near_band) and near_band > 0):
        raise ConfigError(f"--near-band must be a finite distance > 0 m, got {near_band}")
    m = load_model(model)
    ds = load_dataset(data)
    check_robot(ds.manifest["robot"], m.meta["robot"], what=f"dataset {data}",
                other=f"model {model}", pairs=m.kind != "jsdf")
    if robot_options_given(robot, profile, urdf) or srdf is not None:
        robot_for_artifact(m.meta["robot"], robot, profile, urdf, srdf, what=f"model {model}",
                           dataset_dir=data, check=m.check_robot)
    res: dict[str, Any] = {"model": str(model), "data": str(data), "rows": len(ds)}
    if m.kind == "sca":
        if ds.manifest["kind"] != "self_collision":
            raise ConfigError(f"{data} is a {ds.manifest['kind']} dataset; SCA models need "
                              "self_collision data")
        g = m.value(np.asarray(ds.q))
        res["all"] = sca_classification_metrics(g, ds.collided)
        res["at_margin"] = sca_classification_metrics(g, ds.collided, m.margin)
        d = np.asarray(ds.min_distance)
        if np.isfinite(d).all():
            res["free_space_at_margin"] = free_space_rejected(g, ds.collided, d, m.margin)
            sel = np.abs(d) <= near_band
            res["near_boundary"] = (
                sca_classification_metrics(g[sel], ds.collided[sel]) if sel.any()
                else {"rows": 0, "note": f"no rows with |distance| <= {near_band} m"}
            )
    else:
        if ds.manifest["kind"] != "jsdf":
            raise ConfigError(f"{data} is a {ds.manifest['kind']} dataset; JSDF models need "
                              "jsdf data")
        missing = [n for n in m.link_names if n not in ds.link_names]
        if missing:
            raise ConfigError(f"{data} has no distances to the model's links {missing} (it has "
                              f"{ds.link_names})")
        idx = [ds.link_names.index(n) for n in m.link_names]
        pred = m.value(np.asarray(ds.q), np.asarray(ds.points))
        res.update(jsdf_report(pred, np.asarray(ds.distances)[:, idx], m.link_names))
    if as_json:
        print_json(res)
        return
    for k, v in res.items():
        if k != "free_space_at_margin":
            console.print(f"{k}: {v}", highlight=False)
    if "free_space_at_margin" in res:
        console.print("free space given away at the model's margin: "
                      + describe_free_space(res["free_space_at_margin"]), highlight=False)


evaluate = guard(evaluate)
