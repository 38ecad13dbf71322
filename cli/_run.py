"""Options that build a :class:`~boundary_learn.simulation.spec.RunSpec`'s constraints:
``--constraint NAME[:key=value,...]`` (any registered constraint, repeatable) and
``--plugin FILE.py|MODULE`` (a module that registers constraints of its own, imported first)."""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from boundary_learn.errors import ConfigError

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
    """Import every ``--plugin`` (a ``.py`` file by path, else a module name) and return the
    modules; a file is registered in ``sys.modules`` under its stem so that worker processes
    and pickles find it. Raises :class:`ConfigError` naming the plugin for any failure."""
    out = []
    for p in plugins or ():
        path = Path(p)
        try:
            if p.endswith(".py") or path.is_file():
                if not path.is_file():
                    raise ConfigError(f"--plugin {p}: no such file")
                name = path.stem
                if name in sys.modules and getattr(sys.modules[name], "__file__", None) == str(
                        path.resolve()):
                    out.append(sys.modules[name])
                    continue
                spec = importlib.util.spec_from_file_location(name, path.resolve())
                if spec is None or spec.loader is None:
                    raise ConfigError(f"--plugin {p}: not a Python module")
                mod = importlib.util.module_from_spec(spec)
                sys.modules[name] = mod
                spec.loader.exec_module(mod)
            else:
                mod = importlib.import_module(p)
        except ConfigError:
            raise
        except Exception as e:  # the plugin's own error, named, in one line
            sys.modules.pop(path.stem, None)
            raise ConfigError(f"--plugin {p}: importing it failed: {type(e).__name__}: "
                              f"{str(e).splitlines()[0] if str(e) else ''}") from None
        out.append(mod)
    return out


def constraint_specs(texts: list[str] | None) -> tuple[Any, ...]:
    """The ``--constraint`` options as :class:`~boundary_learn.simulation.spec.ConstraintSpec`
    objects, each name checked against the registry (after the plugins were imported) and each
    field against its config dataclass, so that a typo fails before anything runs."""
    from boundary_learn.control.constraints.registry import CONSTRAINTS
    from boundary_learn.simulation.spec import ConstraintSpec

    specs = tuple(ConstraintSpec.parse(t) for t in texts or ())
    for s in specs:
        if s.name not in CONSTRAINTS:
            raise ConfigError(f"--constraint {s.name}: no constraint is registered under that "
                              f"name; registered: {', '.join(sorted(CONSTRAINTS))} (one of your "
                              "own: --plugin FILE.py first)")
        cls = CONSTRAINTS[s.name].config
        known = {f for f in getattr(cls, "__dataclass_fields__", {})}
        stray = sorted(set(s.config) - known)
        if stray:
            raise ConfigError(f"--constraint {s.name}: unknown field(s) {', '.join(stray)}; "
                              f"{cls.__name__} has {', '.join(sorted(known)) or 'no fields'}")
    return specs
