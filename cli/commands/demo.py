"""``boundary-learn demo``: the quick end-to-end job on one robot (default: the bundled Franka
Panda, ``make demo``; ``--robot ur5``, ``--profile FILE`` or ``--urdf X`` for another arm).

1. the whole path on a small scale: sample the arm's self-collision data (uniform and
   boundary-focused, exact FCL labels) → train a small SCA network → export → evaluate the
   exported numpy model on independent test data;
2. the paper's simulated experiments (placed on the arm by its profile) with the shipped models
   (``models/``, the profile's file names), each with and without its constraints, summarised
   in ``report.md`` with plots.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from boundary_learn_cli._common import (
    ModelDirOpt,
    ProfileOpt,
    RobotOpt,
    SrdfOpt,
    UrdfOpt,
    cap_workers,
    check_model_dir,
    check_writable_dir,
    console,
    guard,
    robot_from_options,
)


@guard
def demo(
    out: Annotated[Path, typer.Option("--out", help="Output directory.")] = Path("demo_out"),
    n: Annotated[int, typer.Option(help="Configurations per small dataset.")] = 20_000,
    workers: Annotated[int, typer.Option(min=1)] = 2,
    model_dir: ModelDirOpt = None,
    skip_simulation: Annotated[bool, typer.Option(help="Only the data/training part.")] = False,
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
) -> None:
    """Small sample → train → export run, then the paper's experiments and a report."""
    from boundary_learn.errors import ConfigError
    from boundary_learn.sampling import SelfCollisionSamplerConfig, sample_self_collision
    from boundary_learn.sampling.self_collision import Strategy
    from boundary_learn.training.loop import LoopConfig
    from boundary_learn.training.sca import SCATrainConfig, describe, train_sca
    from boundary_learn_cli.commands.sample import print_summary

    if n < 1000:
        raise ConfigError(f"--n must be >= 1000 configurations for the demo, got {n}")
    prof, rob = robot_from_options(robot, profile, urdf, srdf)
    if not skip_simulation:
        check_model_dir(model_dir)
        for kind in ("sca", "jsdf"):
            if not prof.find_model(kind, model_dir).is_file():
                where = f"--model-dir {model_dir} nor the" if model_dir is not None else "the"
                raise ConfigError(
                    f"neither {where} bundled models hold {prof.model_file(kind)} (needed for "
                    "the simulations); pass --model-dir with the folder holding it, or "
                    "--skip-simulation"
                )
    workers = cap_workers(workers)
    t0 = time.perf_counter()
    check_writable_dir(out)
    console.rule(f"[bold]boundary-learn demo[/] — {rob.name}, {rob.n_joints} joints, "
                 f"{len(rob.allowed_pairs)} allowed pairs")
    report: dict[str, Any] = {"robot": rob.identity()}
    data = out / "data"
    seeds = {"uniform": 1, "boundary": 0, "boundary_test": 2}
    for name, seed in seeds.items():
        strategy: Strategy = "uniform" if name == "uniform" else "boundary"
        cfg = SelfCollisionSamplerConfig(
            n=n if name != "boundary_test" else n // 2, strategy=strategy, seed=seed,
            shard_size=max(1000, n // 4), distances=True,
        )
        console.print(f"\n[bold]{name}[/] self-collision dataset → {data / name}")
        s = sample_self_collision(rob, cfg, data / name, workers=workers)
        print_summary(s)
        report[name] = s
    _plot(data, out, rob.name)
    console.print("\n[bold]train[/] a small SCA network (paper architecture, ~1 min) → export")
    tcfg = SCATrainConfig(loop=LoopConfig(epochs=40, batch_size=512, lr=3e-3, minutes=1.0,
                                          device="cpu"))
    r = train_sca(data / "boundary", out / "demo_sca.npz", tcfg,
                  uniform_test=data / "uniform", near_test=data / "boundary_test")
    console.print(f"exported {out / 'demo_sca.npz'}: {describe(r['metrics'])}", highlight=False)
    report["demo_training"] = r
    if not skip_simulation:
        from boundary_learn.simulation.report import write_report

        src = model_dir if model_dir is not None else "the bundled models"
        console.print(f"\n[bold]simulations[/] of the paper's experiments with {src}")
        report["simulation"] = write_report(out / "simulation", model_dir, quick=True,
                                            profile=prof, robot=rob)
    from boundary_learn.robot.srdf import atomic_write_text

    atomic_write_text(out / "report.json", json.dumps(report, indent=2, default=str))
    console.print(f"\ndone in {time.perf_counter() - t0:.0f} s: {out / 'report.json'}, "
                  f"{out / 'distance_histogram.png'}"
                  + ("" if skip_simulation else f", {out / 'simulation' / 'report.md'}"))


def _plot(data: Path, out: Path, robot_name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from boundary_learn.dataset import load_dataset

    fig, ax = plt.subplots(figsize=(7, 4))
    for strategy in ("uniform", "boundary"):
        ds = load_dataset(data / strategy)
        d = np.clip(ds.min_distance * 100, -5, 20)
        ax.hist(d, bins=100, alpha=0.6, label=f"{strategy} ({100 * ds.collided.mean():.1f} % "
                "collided)")
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel("signed minimum self distance over allowed pairs [cm] (clipped to [-5, 20])")
    ax.set_ylabel("configurations")
    ax.set_title(f"{robot_name} self-collision datasets: exact FCL labels")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "distance_histogram.png", dpi=120)
    plt.close(fig)
