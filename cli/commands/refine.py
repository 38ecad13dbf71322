"""``boundary-learn refine``: active refinement of an SCA model on its own level sets."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from boundary_learn_cli._common import (
    ProfileOpt,
    RobotOpt,
    SrdfOpt,
    UrdfOpt,
    console,
    guard,
    robot_for_artifact,
)


@guard
def refine(
    model: Annotated[Path, typer.Option("--model", help="SCA model file to refine (.npz).")],
    data: Annotated[Path, typer.Option("--data", help="The model's training dataset (read "
                                       "only: replay rows against forgetting).")],
    out: Annotated[Path, typer.Option("--out", help="Refined model file to write (.npz).")],
    rounds: Annotated[int, typer.Option("--rounds", help="Refinement rounds.")] = 3,
    per_round: Annotated[int, typer.Option("--per-round", help="Labelled configurations "
                                           "added per round.")] = 20_000,
    seed: Annotated[int, typer.Option(help="Master seed.")] = 0,
    minutes_per_round: Annotated[
        float | None, typer.Option("--minutes-per-round", help="Fine-tuning budget per round "
                                   "(resumable).")] = 4.0,
    epochs_per_round: Annotated[int, typer.Option("--epochs-per-round")] = 3,
    lr: Annotated[float, typer.Option(help="Fine-tuning learning rate.")] = 5e-4,
    replay_rows: Annotated[int, typer.Option("--replay-rows", help="Rows of --data mixed into "
                                             "every round.")] = 400_000,
    new_repeat: Annotated[int, typer.Option("--new-repeat", help="Weight (repeats per epoch) "
                                            "of the refinement rows.")] = 4,
    certify_n: Annotated[int, typer.Option("--certify-n", help="Level-set points per level "
                                           "of the per-round certification.")] = 4000,
    overestimate_weight: Annotated[
        float, typer.Option("--overestimate-weight", help="Distance form: weight of "
                            "over-estimated distance (conservative loss; 1 = symmetric).")
    ] = 1.0,
    levels: Annotated[str, typer.Option("--levels", help="Sampled levels as fractions of ε* "
                                        "(comma-separated).")] = "0,0.5,1",
    level_shares: Annotated[str, typer.Option("--level-shares", help="Share of the level-set "
                                              "points per level (comma-separated).")] = (
        "0.4,0.2,0.4"),
    exploit: Annotated[float, typer.Option("--exploit", help="Share of each round spent on "
                                           "neighbours of the worst offenders (colliding, "
                                           "Γ ≥ ε*/4).")] = 0.0,
    visited: Annotated[
        list[Path] | None, typer.Option("--visited", help="Closed-loop log.npz (with a 'q' "
                                        "array) whose states are sampled; repeatable.")
    ] = None,
    uniform_test: Annotated[Path | None, typer.Option(help="Independent uniform test set.")] = (
        None),
    near_test: Annotated[Path | None, typer.Option(help="Independent dataset for the "
                                                   "near-boundary test set.")] = None,
    data_out: Annotated[Path | None, typer.Option("--data-out", help="Refinement dataset "
                                                  "directory (default: <out>.refine-data).")
                        ] = None,
    device: Annotated[str, typer.Option(help="cpu | cuda | auto")] = "cpu",
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite --out.")] = False,
) -> None:
    """Sample the model's level sets Γ = 0 and Γ = ε*, label exactly, append, fine-tune, repeat."""
    from boundary_learn.errors import ConfigError
    from boundary_learn.export import load_model
    from boundary_learn.training.refine import RefineConfig
    from boundary_learn.training.refine import refine as run_refine

    if rounds <= 0:
        raise ConfigError(f"--rounds must be a positive number of rounds, got {rounds}")
    if not model.is_file():
        raise ConfigError(f"model file not found: {model}")
    if not data.is_dir():
        raise ConfigError(f"dataset directory not found: {data}")
    try:
        fr = tuple(float(x) for x in levels.split(",") if x.strip())
        sh = tuple(float(x) for x in level_shares.split(",") if x.strip())
    except ValueError:
        raise ConfigError("--levels and --level-shares must be comma-separated numbers") from None
    cfg = RefineConfig(level_fractions=fr, level_shares=sh, rounds=rounds, per_round=per_round,
                       seed=seed,
                       minutes_per_round=minutes_per_round, epochs_per_round=epochs_per_round,
                       lr=lr, replay_rows=replay_rows, new_repeat=new_repeat,
                       certify_n=certify_n, exploit_fraction=exploit,
                       overestimate_weight=overestimate_weight, device=device)
    cfg.validate()  # every option checked before the robot is read
    m0 = load_model(model, check_limits="ignore")
    if getattr(m0, "kind", "") != "sca":
        raise ConfigError(f"{model} is a {getattr(m0, 'kind', '?').upper()} model; refine needs "
                          "a self-collision (SCA) model")
    _, rob = robot_for_artifact(m0.meta["robot"], robot, profile, urdf, srdf,
                                what=f"model {model}", dataset_dir=data, check=m0.check_robot)
    res = run_refine(model, data, out, cfg, robot=rob, visited=list(visited or []),
                     uniform_test=uniform_test, near_test=near_test, data_out=data_out,
                     force=force, progress=lambda s: console.print(s, highlight=False))
    console.print("round | ε* | colliding at Γ=0 | colliding at ε* | p50 d at ε* (cm) | "
                  "uniform acc | near acc", highlight=False)
    for rec in res["rounds"]:
        z, e, t = rec["level_sets"]["zero"], rec["level_sets"]["margin"], rec.get("test", {})
        p50v = e.get("distance_percentiles_m", {}).get("p50")
        p50 = float("nan") if p50v is None else 100 * p50v
        ua = f"{100 * t['uniform_accuracy']:.2f} %" if t else "—"
        na = f"{100 * t['near_boundary_accuracy']:.2f} %" if t else "—"
        console.print(f"{rec['round']} | {rec['margin']:.4g} | {z['colliding']}/{z['n']} | "
                      f"{e['colliding']}/{e['n']} | {p50:.2f} | {ua} | {na}", highlight=False)
    console.print(f"wrote {res['out']} (refinement data: {res['dataset']})")
