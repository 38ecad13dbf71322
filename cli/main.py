"""The ``boundary-learn`` typer app: a thin layer over the library, one module per command."""

from __future__ import annotations

import sys
import warnings
from collections.abc import Sequence
from typing import Annotated, Any

import typer
from typer._click.exceptions import ClickException, NoArgsIsHelpError
from typer.core import TyperGroup

from boundary_learn._version import __version__
from boundary_learn_cli._common import STATE, debug_enabled, one_line, report_error
from boundary_learn_cli.commands import bench, dataset, demo, robot, sample, simulate, train
from boundary_learn_cli.commands import campaign as campaign_cmd
from boundary_learn_cli.commands import certify as certify_cmd
from boundary_learn_cli.commands import export as export_cmd
from boundary_learn_cli.commands import pairwise as pairwise_cmd
from boundary_learn_cli.commands import refine as refine_cmd


class OneLineErrors(TyperGroup):
    """The root group: every error ends as one line on stderr (see ``_common``'s docstring).

    Usage errors (unknown option, bad value) print ``error: … (see 'CMD --help')``, exit code 2;
    exceptions that escaped a command's ``guard`` are classified the same way as inside it.
    """

    def main(  # type: ignore[override]
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        **extra: Any,
    ) -> Any:
        STATE.debug = False  # set again by the root callback when --debug is given
        try:
            rv = super().main(args=args, prog_name=prog_name, complete_var=complete_var,
                              standalone_mode=False, **extra)
        except NoArgsIsHelpError as e:
            typer.echo(e.format_message())
            code = e.exit_code
        except ClickException as e:
            ctx = getattr(e, "ctx", None)
            hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
            typer.echo(f"error: {one_line(e.format_message())}{hint}", err=True)
            code = e.exit_code
        except typer.Abort:
            typer.echo("aborted", err=True)
            code = 1
        except KeyboardInterrupt:
            typer.echo("interrupted: everything written so far is intact; re-run the same "
                       "command to resume", err=True)
            code = 130
        except Exception as e:
            if debug_enabled():
                raise
            code = report_error(e)
        else:
            code = rv if isinstance(rv, int) else 0
        if standalone_mode:
            sys.exit(code)
        return code


app = typer.Typer(
    cls=OneLineErrors,
    name="boundary-learn",
    no_args_is_help=True,
    add_completion=False,
    help="Learn smooth joint-space safety boundaries for robot arms (sampling → training → "
    "export → control).",
    pretty_exceptions_enable=False,
)
sample.app.command("pairs")(pairwise_cmd.sample_pairs)
train.app.command("sca-pairwise")(pairwise_cmd.train_pairwise_cmd)
app.add_typer(robot.app, name="robot")
app.add_typer(sample.app, name="sample")
app.add_typer(dataset.app, name="dataset")
app.add_typer(train.app, name="train")
app.command("evaluate")(train.evaluate)
app.command("simulate")(simulate.simulate)
app.command("report")(simulate.report)
app.add_typer(bench.app, name="bench")
app.command("demo")(demo.demo)
app.command("campaign")(campaign_cmd.campaign)
app.command("refine")(refine_cmd.refine)
app.command("certify")(certify_cmd.certify)
app.command("certify-pairs")(pairwise_cmd.certify_pairs_cmd)
app.add_typer(export_cmd.app, name="export")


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
    debug: Annotated[
        bool,
        typer.Option("--debug", help="Show tracebacks of internal errors (also: "
                                     "BOUNDARY_LEARN_DEBUG=1)."),
    ] = False,
) -> None:
    """boundary-learn command line."""
    STATE.debug = debug
    warnings.showwarning = _warning_line


def _warning_line(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: Any = None, line: str | None = None) -> None:
    """Library warnings (e.g. q outside the joint limits) as one ``warning:`` line."""
    typer.echo(f"warning: {one_line(str(message))}", err=True)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
