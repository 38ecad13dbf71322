"""Shared CLI pieces: consoles, user-error handling, robot options."""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console

from boundary_learn.errors import BoundaryLearnError

console = Console()
err_console = Console(stderr=True)

F = TypeVar("F", bound=Callable[..., Any])


def guard(fn: F) -> F:
    """Turn user errors into one clear line on stderr and a non-zero exit (no traceback)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except BoundaryLearnError as e:
            err_console.print(f"[bold red]error:[/] {e}", markup=True, highlight=False)
            raise typer.Exit(e.exit_code) from None
        except KeyboardInterrupt:
            err_console.print(
                "interrupted: everything written so far is intact; re-run the same command to "
                "resume"
            )
            raise typer.Exit(130) from None

    return wrapper  # type: ignore[return-value]


RobotOpt = Annotated[
    str, typer.Option("--robot", help="Bundled robot (panda, ur5); ignored with --urdf.")
]
UrdfOpt = Annotated[
    Path | None, typer.Option("--urdf", help="URDF file of another robot (meshes resolved).")
]
SrdfOpt = Annotated[
    Path | None,
    typer.Option("--srdf", help="SRDF with disable_collisions (default: bundled or computed)."),
]


def print_json(obj: Any) -> None:
    sys.stdout.write(json.dumps(obj, indent=2, default=_json_default) + "\n")


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o))
