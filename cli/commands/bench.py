"""``boundary-learn bench sampling``."""

from __future__ import annotations

from typing import Annotated

import typer
from boundary_learn_cli._common import RobotOpt, console, guard, print_json
from rich.table import Table

app = typer.Typer(no_args_is_help=True, help="Benchmarks (ratios against same-run baselines).")


@app.command("sampling")
@guard
def sampling(
    n: Annotated[int, typer.Option(min=100, help="Configurations for ours and coal.")] = 20_000,
    n_naive: Annotated[int, typer.Option(min=10, help="Configurations for the naive loop.")] = 2000,
    workers: Annotated[int, typer.Option(min=1, help="Processes (ours) / threads (coal).")] = 2,
    robot: RobotOpt = "panda",
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Self-collision labels/s: naive python-fcl loop vs ours vs Pinocchio+coal."""
    from boundary_learn.bench import sampling as b
    from boundary_learn.robot import load_robot

    res = b.run(load_robot(robot), n=n, n_naive=n_naive, workers=workers)
    if as_json:
        print_json(res)
        return
    t = Table("method", "configurations / s", title=f"self-collision labelling ({robot})")
    for k, v in res["configs_per_second"].items():
        t.add_row(k, f"{v:,.0f}")
    console.print(t)
    for k, v in res["ratios"].items():
        console.print(f"{k}: [bold]{v:.2f}×[/]")
    console.print(f"agreement: {res['agreement']}")
