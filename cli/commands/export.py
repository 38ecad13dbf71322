"""``boundary-learn export c``: C99 evaluators a C/C++ controller can link."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from boundary_learn_cli._common import (
    ForceOpt,
    ProfileOpt,
    RobotOpt,
    SrdfOpt,
    UrdfOpt,
    console,
    guard,
    print_json,
    robot_for_artifact,
    robot_options_given,
)

app = typer.Typer(no_args_is_help=True, help="Export model files for other languages.")


@app.command("c")
@guard
def export_c(
    model: Annotated[Path, typer.Argument(help="Model file (.npz): SCA (any form), SVM SCA, "
                                               "structured or monolithic JSDF.")],
    out: Annotated[Path, typer.Option("--out", help="Output folder (P.h, P.c, CMakeLists.txt, "
                                                     "P.pc.in).")],
    prefix: Annotated[
        str | None, typer.Option("--prefix", help="C symbol prefix (default: the file stem).")
    ] = None,
    float_type: Annotated[
        str, typer.Option("--float", help="double (default) | float: the weights' and the "
                          "interface's scalar type (arithmetic is double in both).")
    ] = "double",
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
    force: ForceOpt = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Generate one C99 header and source for MODEL (no allocation, libm only; value, gradient,
    Hessian, and the directional curvature q̇ᵀ∇²Γq̇ an ECBF needs; single and batched), with a
    CMake file and a pkg-config file. With --robot/--profile/--urdf the model must be for it."""
    from boundary_learn.errors import ConfigError
    from boundary_learn.export.c.build import write_export
    from boundary_learn.export.c.generator import FLOAT_TYPES, generate, load_any

    if float_type not in FLOAT_TYPES:
        raise ConfigError(f"--float must be one of {', '.join(FLOAT_TYPES)}, got {float_type!r}")
    m = load_any(model)
    if robot_options_given(robot, profile, urdf) or srdf is not None:
        robot_for_artifact(m.meta["robot"], robot, profile, urdf, srdf, what=f"model {model}",
                           check=m.check_robot)
    gen = generate(m, prefix=prefix, float_type=float_type)
    files = write_export(gen, out, force=force)
    res = {"model": str(model), "model_sha256": gen.model_sha256, "prefix": gen.prefix,
           "form": gen.form, "float": gen.float_type, "n_joints": gen.n_joints,
           "n_links": gen.n_links, "stack_bytes": gen.stack_bytes,
           "files": [str(f) for f in files]}
    if as_json:
        print_json(res)
        return
    console.print(f"{model} ({gen.form}, {gen.float_type}) → {out}: "
                  + ", ".join(f.name for f in files), highlight=False)
    console.print(f"use from CMake: add_subdirectory({out}) + target_link_libraries(<target> "
                  f"PRIVATE {gen.prefix})", highlight=False)
