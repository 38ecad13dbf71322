"""``boundary-learn sample self-collision``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from boundary_learn.sampling import SelfCollisionSamplerConfig, sample_self_collision
from boundary_learn_cli._common import (
    ForceOpt,
    ProfileOpt,
    RobotOpt,
    SrdfOpt,
    UrdfOpt,
    cap_workers,
    check_disk_space,
    console,
    guard,
    profile_from_options,
    warn,
)

app = typer.Typer(no_args_is_help=True, help="Generate labelled datasets (resumable).")

BackendOpt = Annotated[
    str,
    typer.Option(
        "--backend",
        help="Where shards are computed: local (process pool) | ray (Ray tasks; the extra "
        "boundary-learn[ray]). Same bytes either way; either resumes the other.",
    ),
]
RayAddressOpt = Annotated[
    str | None,
    typer.Option(
        "--ray-address",
        help="--backend ray: cluster to use (auto | HOST:PORT | ray://HOST:10001); default: "
        "start a local Ray with --workers CPUs.",
    ),
]


def resolve_backend(backend: str, ray_address: str | None, workers: int) -> tuple[str, int]:
    """Validated backend (Ray importable) and workers (capped at the cores unless a cluster)."""
    from boundary_learn.sampling.backends import check_backend

    b = check_backend(backend, ray_address)
    return b, workers if ray_address is not None else cap_workers(workers)


def announce_backend(backend: str, ray_address: str | None, workers: int) -> None:
    """One line before a Ray run (its start-up takes seconds with the bar at zero)."""
    if backend == "ray":
        where = (f"the Ray cluster at {ray_address}" if ray_address is not None
                 else f"a local Ray with {workers} CPUs (start-up takes a few seconds)")
        console.print(f"backend ray: shards run as Ray tasks on {where}")


def progress_bar() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    )


def resolve_robot_for_sampling(robot: str | None, profile: Path | None, urdf: Path | None,
                               srdf: Path | None, out: Path):
    """Robot model for a sampling run (see ``_common.robot_from_options``). A robot without an
    SRDF (``--urdf`` alone, or a profile that names none) gets its allowed pairs computed
    MoveIt-style once and saved as ``OUT/robot.srdf`` (reused on resume, and by ``train`` /
    ``evaluate`` given the same robot options)."""
    from boundary_learn.robot.srdf import atomic_write_text

    prof = profile_from_options(robot, profile, urdf, srdf)
    if prof.srdf is None:
        gen = out / "robot.srdf"
        if not gen.is_file():
            from boundary_learn.intake.pairs import computed_pairs_srdf, pairs_cache_dir

            console.print(f"{prof.name}: no SRDF: allowed pairs computed from the geometry "
                          f"(MoveIt style, 10 000 samples; cached in {pairs_cache_dir()}), "
                          f"copied to {gen}")
            cached = computed_pairs_srdf(prof.spec())
            out.mkdir(parents=True, exist_ok=True)
            atomic_write_text(gen, cached.read_text())
        prof = prof.with_srdf(gen)
    return sanity_checked(prof.robot())


def sanity_checked(m):
    """Report pairs disabled on load, and disable (with a warning) allowed pairs that touch in
    (nearly) every configuration — they would make every row "collided"."""
    from boundary_learn.intake.pairs import always_colliding_pairs, disable_always_colliding

    for (a, b), why in m.auto_disabled_pairs.items():
        warn(f"{m.name}: pair {a}–{b} disabled automatically: {why}")
    found = always_colliding_pairs(m)
    if found:
        pairs = ", ".join(f"{a}–{b} ({100 * f:.0f} %)" for (a, b), f in sorted(found.items()))
        warn(f"{m.name}: pairs in contact in (nearly) every configuration, not listed in the "
             f"SRDF, disabled for this dataset: {pairs}; add them to the SRDF "
             "(reason \"Always\") to make this explicit")
        m = disable_always_colliding(m, found)
    return m


@app.command("self-collision")
@guard
def self_collision(
    out: Annotated[Path, typer.Option("--out", help="Dataset directory (created or resumed).")],
    n: Annotated[int, typer.Option("--n", help="Number of configurations.")] = 1_000_000,
    strategy: Annotated[str, typer.Option(help="uniform | boundary")] = "uniform",
    seed: Annotated[int, typer.Option(help="Master seed.")] = 0,
    workers: Annotated[int, typer.Option(min=1, help="Worker processes.")] = 2,
    distances: Annotated[
        bool, typer.Option("--distances", help="Also compute signed min distances (uniform).")
    ] = False,
    geometry: Annotated[str, typer.Option(help="Label geometry: mesh (BVH) | convex.")] = "mesh",
    shard_size: Annotated[int, typer.Option(help="Rows per shard.")] = 10_000,
    collided_fraction: Annotated[float, typer.Option(help="boundary: collided share.")] = 0.5,
    near_fraction: Annotated[
        float, typer.Option(help="boundary: share of free rows in the near band.")
    ] = 0.7,
    near_low: Annotated[float, typer.Option(help="boundary: near band low (m).")] = 0.001,
    near_high: Annotated[float, typer.Option(help="boundary: near band high (m).")] = 0.05,
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
    force: ForceOpt = False,
    backend: BackendOpt = "local",
    ray_address: RayAddressOpt = None,
) -> None:
    """Self-collision labels (python-fcl over the URDF meshes), uniform or boundary-focused."""
    from boundary_learn.errors import ConfigError

    if geometry not in ("mesh", "convex"):
        raise ConfigError(f"--geometry must be mesh or convex, got {geometry!r}")
    cfg = SelfCollisionSamplerConfig(
        n=n,
        strategy=strategy,  # type: ignore[arg-type]
        seed=seed,
        shard_size=shard_size,
        geometry=geometry,  # type: ignore[arg-type]
        distances=distances,
        collided_fraction=collided_fraction,
        near_fraction_of_free=near_fraction,
        near_band_m=(near_low, near_high),
    )
    cfg.validate()
    # A lower bound first (1 joint), so an absurd --n is refused before the robot is even loaded.
    check_disk_space(out, cfg.estimated_bytes(1), force=force, what=f"--n {n:,}")
    backend, workers = resolve_backend(backend, ray_address, workers)
    m = resolve_robot_for_sampling(robot, profile, urdf, srdf, out)
    check_disk_space(out, cfg.estimated_bytes(m.n_joints), force=force, what=f"--n {n:,}")
    announce_backend(backend, ray_address, workers)
    with progress_bar() as bar:
        task = bar.add_task(f"{m.name} {strategy}", total=n)

        def on_shard(done: int, total: int) -> None:
            bar.update(task, completed=done)

        s = sample_self_collision(m, cfg, out, workers=workers, on_shard=on_shard,
                                  backend=backend, ray_address=ray_address)
    print_summary(s)


def print_summary(s: dict) -> None:
    t = Table("band (signed min distance)", "rows", "share", title="distance bands")
    computed = max(s["distance_computed"], 1)
    for band, c in s["distance_bands"].items():
        t.add_row(band, str(c), f"{100 * c / computed:.1f} %")
    console.print(
        f"[bold]{s['out']}[/]: {s['rows']} rows ({s['shards']} shards), "
        f"collided {s['collided']} ({100 * s['collided_fraction']:.2f} %), free {s['free']}"
    )
    if s["distance_computed"]:
        console.print(t)
    else:
        console.print("distances not computed (pass --distances)")
    if s["new_rows"]:
        console.print(
            f"generated {s['new_rows']} rows in {s['seconds']:.2f} s "
            f"= [bold]{s['configs_per_second']:,.0f} configurations/s[/]"
            + (" (Ray, start-up included)" if s.get("backend") == "ray" else "")
            + (f" (resumed: {s['resumed_rows']} rows were already there)" if s["resumed_rows"]
               else "")
        )
    else:
        console.print("dataset already complete: nothing to do")


@app.command("jsdf")
@guard
def jsdf(
    out: Annotated[Path, typer.Option("--out", help="Dataset directory (created or resumed).")],
    configs: Annotated[int, typer.Option("--configs", help="Configurations.")] = 5000,
    points_per_config: Annotated[
        int, typer.Option("--points-per-config", help="Query points per configuration.")
    ] = 1000,
    seed: Annotated[int, typer.Option(help="Master seed.")] = 0,
    workers: Annotated[int, typer.Option(min=1, help="Worker processes.")] = 2,
    configs_per_shard: Annotated[int, typer.Option(help="Configurations per shard.")] = 100,
    joint_margin: Annotated[float, typer.Option(help="Widen joint ranges by this fraction.")] = (
        0.05
    ),
    unsigned: Annotated[
        bool,
        typer.Option("--unsigned", help="Label the unsigned distance |d| (m) to the meshes as "
                     "they are (default: signed; a mesh that stays open after repair is replaced "
                     "by its convex hull, with a warning naming the link)."),
    ] = False,
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
    force: ForceOpt = False,
    backend: BackendOpt = "local",
    ray_address: RayAddressOpt = None,
) -> None:
    """Exact signed distances from 3-D points to every link, as a function of q (JSDF data)."""
    from boundary_learn.sampling.jsdf import JsdfSamplerConfig, sample_jsdf

    cfg = JsdfSamplerConfig(configs=configs, points_per_config=points_per_config, seed=seed,
                            configs_per_shard=configs_per_shard, joint_margin=joint_margin,
                            unsigned=unsigned)
    cfg.validate()
    what = f"--configs {configs:,} × --points-per-config {points_per_config:,}"
    check_disk_space(out, cfg.estimated_bytes(1, 2), force=force, what=what)
    backend, workers = resolve_backend(backend, ray_address, workers)
    m = resolve_robot_for_sampling(robot, profile, urdf, srdf, out)
    from boundary_learn.sampling.jsdf import jsdf_bodies

    check_disk_space(out, cfg.estimated_bytes(m.n_joints, len(jsdf_bodies(m))), force=force,
                     what=what)
    total = configs * points_per_config
    announce_backend(backend, ray_address, workers)
    with progress_bar() as bar:
        task = bar.add_task(f"{m.name} jsdf", total=total)
        s = sample_jsdf(m, cfg, out, workers=workers,
                        on_shard=lambda done, _t: bar.update(task, completed=done),
                        backend=backend, ray_address=ray_address)
    t = Table("link", *next(iter(s["distance_histogram_per_link"].values())).keys(),
              title="signed distance histogram per link (rows)")
    for link, h in s["distance_histogram_per_link"].items():
        t.add_row(link, *(str(v) for v in h.values()))
    console.print(t)
    console.print(f"[bold]{s['out']}[/]: {s['rows']} rows = {s['configs']} configurations × "
                  f"{points_per_config} points × {s['links']} links"
                  + (" (unsigned distances)" if unsigned else ""))
    if s["new_rows"]:
        console.print(f"generated {s['new_rows']} rows in {s['seconds']:.1f} s = "
                      f"[bold]{s['distances_per_second']:,.0f} point-link distances/s[/]"
                      + (" (Ray, start-up included)" if s.get("backend") == "ray" else ""))
    else:
        console.print("dataset already complete: nothing to do")
