"""``boundary-learn dataset info``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from boundary_learn.dataset import load_dataset
from boundary_learn.dataset.store import verify_counts
from boundary_learn_cli._common import (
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

app = typer.Typer(no_args_is_help=True, help="Inspect and verify dataset directories.")


@app.command("info")
@guard
def info(
    path: Annotated[Path, typer.Argument(help="Dataset directory.")],
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
    as_json: Annotated[bool, typer.Option("--json")] = False,
) -> None:
    """Verify checksums, the manifest's counts against the shards (and, given --robot, --profile
    or --urdf, that the dataset was made for that robot); summarise."""
    ds = load_dataset(path)
    if robot_options_given(robot, profile, urdf) or srdf is not None:
        robot_for_artifact(ds.manifest["robot"], robot, profile, urdf, srdf,
                           what=f"dataset {path}", dataset_dir=path)
    verify_counts(ds)
    m = ds.manifest
    if as_json:
        print_json({k: v for k, v in m.items() if k != "shards"} | {"rows": len(ds)})
        return
    console.print(f"[bold]{path}[/]: {m['kind']}, {len(ds)} rows, {len(m['shards'])} shards, "
                  "checksums OK, counts match the shards")
    console.print(f"robot {m['robot']['name']} (URDF sha256 {m['robot']['urdf_sha256'][:16]}…)")
    console.print(f"joints {ds.joint_names}")
    console.print(f"columns {ds.columns}")
    console.print(f"config {m['config'].get('sampler', m['config'])}")
    console.print(f"counts {m['counts']}")
