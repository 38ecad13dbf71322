"""Options that build a :class:`~boundary_learn.simulation.spec.RunSpec`'s constraints:
``--constraint NAME[:key=value,...]`` (any registered constraint, repeatable) and
``--plugin FILE.py|MODULE`` (a module that registers constraints of its own, imported first)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

ConstraintOpt = Annotated[list[str] | None, typer.Option(
    "--constraint", metavar="NAME[:key=value,...]",
    help="Add a registered controller constraint (repeatable), with its config fields, e.g. "
         "floor:margin=0.03 or, after --plugin, ee_floor:z_min=0.3 (tuples as a/b/c); an "
         "unknown name lists the registered ones.")]
PluginOpt = Annotated[list[str] | None, typer.Option(
    "--plugin", metavar="FILE.py|MODULE",
    help="Import a Python file or module first (repeatable): a constraint of your own "
         "registers itself there (docs/constraints.md), then --constraint names it.")]


def load_plugins(plugins: list[str] | None) -> list[Any]:
    """Import every ``--plugin`` (:func:`boundary_learn.simulation.spec.load_plugins`)."""
    from boundary_learn.simulation.spec import load_plugins as load

    return load(plugins)


def constraint_specs(texts: list[str] | None) -> tuple[Any, ...]:
    """The ``--constraint`` options as :class:`~boundary_learn.simulation.spec.ConstraintSpec`
    objects, each checked (:func:`~boundary_learn.simulation.spec.check_constraints`) after the
    plugins were imported, so that a typo fails before anything runs."""
    from boundary_learn.simulation.spec import ConstraintSpec, check_constraints

    specs = tuple(ConstraintSpec.parse(t) for t in texts or ())
    check_constraints(specs)
    return specs


def plugin_paths(plugins: list[str] | None) -> tuple[str, ...]:
    """The ``--plugin`` values as a campaign records them: a file as its absolute path (so that
    a resumed campaign, or its worker processes, find it from any folder), a module by name."""
    return tuple(str(Path(p).resolve()) if Path(p).is_file() else str(p) for p in plugins or ())
