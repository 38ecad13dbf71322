"""``boundary-learn demo``: the quick end-to-end job on the bundled Franka (``make demo``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from boundary_learn_cli._common import console, guard


@guard
def demo(
    out: Annotated[Path, typer.Option("--out", help="Output directory.")] = Path("demo_out"),
    n: Annotated[int, typer.Option(help="Configurations per dataset.")] = 20_000,
    workers: Annotated[int, typer.Option(min=1)] = 2,
) -> None:
    """Sample uniform and boundary-focused Panda self-collision datasets, summarise, plot."""
    from boundary_learn.robot import RobotModel
    from boundary_learn.sampling import SelfCollisionSamplerConfig, sample_self_collision
    from boundary_learn.sampling.self_collision import Strategy
    from boundary_learn_cli.commands.sample import print_summary

    out.mkdir(parents=True, exist_ok=True)
    robot = RobotModel.from_preset("panda")
    console.rule(f"[bold]boundary-learn demo[/] — {robot.name}, {robot.n_joints} joints, "
                 f"{len(robot.allowed_pairs)} allowed pairs")
    report: dict[str, object] = {"robot": robot.identity()}
    strategies: tuple[Strategy, ...] = ("uniform", "boundary")
    for strategy in strategies:
        cfg = SelfCollisionSamplerConfig(
            n=n, strategy=strategy, seed=0, shard_size=max(1000, n // 4), distances=True
        )
        console.print(f"\n[bold]{strategy}[/] self-collision dataset → {out / strategy}")
        s = sample_self_collision(robot, cfg, out / strategy, workers=workers)
        print_summary(s)
        report[strategy] = s
    (out / "report.json").write_text(json.dumps(report, indent=2, default=str))
    _plot(out)
    console.print(f"\nwrote {out / 'report.json'} and {out / 'distance_histogram.png'}")


def _plot(out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from boundary_learn.dataset import load_dataset

    fig, ax = plt.subplots(figsize=(7, 4))
    for strategy in ("uniform", "boundary"):
        ds = load_dataset(out / strategy)
        d = np.clip(ds.min_distance * 100, -5, 20)
        ax.hist(d, bins=100, alpha=0.6, label=f"{strategy} ({100 * ds.collided.mean():.1f} % "
                "collided)")
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel("signed minimum self distance over allowed pairs [cm] (clipped to [-5, 20])")
    ax.set_ylabel("configurations")
    ax.set_title("Panda self-collision datasets: exact FCL labels")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "distance_histogram.png", dpi=120)
    plt.close(fig)
