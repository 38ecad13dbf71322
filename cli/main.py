"""The ``boundary-learn`` typer app: a thin layer over the library, one module per command."""

from __future__ import annotations

from typing import Annotated

import typer

from boundary_learn._version import __version__
from boundary_learn_cli.commands import bench, dataset, demo, robot, sample, simulate, train
from boundary_learn_cli.commands import refine as refine_cmd
from boundary_learn_cli.commands import campaign as campaign_cmd

app = typer.Typer(
    name="boundary-learn",
    no_args_is_help=True,
    add_completion=False,
    help="Learn smooth joint-space safety boundaries for robot arms (sampling → training → "
    "export → control).",
    pretty_exceptions_enable=False,
)
app.add_typer(robot.app, name="robot")
app.add_typer(sample.app, name="sample")
app.add_typer(dataset.app, name="dataset")
app.add_typer(train.app, name="train")
app.command("evaluate")(train.evaluate)
app.command("simulate")(simulate.simulate)
app.command("report")(simulate.report)
app.add_typer(bench.app, name="bench")
app.command("demo")(demo.demo)
app.command("refine")(refine_cmd.refine)
app.command("campaign")(campaign_cmd.campaign)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"boundary-learn {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version."),
    ] = False,
) -> None:
    """boundary-learn command line."""


def main() -> None:
    app()


if __name__ == "__main__":
    main()
