"""``boundary-learn sample pairs``, ``train sca-pairwise`` and ``certify-pairs``: the pairwise
SCA form (one head per link pair on its relative pose; :mod:`boundary_learn.export.pairwise`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from boundary_learn.errors import ConfigError
from boundary_learn_cli._common import (
    ForceOpt,
    ProfileOpt,
    RobotOpt,
    SrdfOpt,
    UrdfOpt,
    cap_workers,
    check_writable_dir,
    console,
    guard,
    print_json,
    refuse_existing_file,
    robot_for_artifact,
    robot_from_options,
)


def _pairs_to_learn(robot, exclude_never: bool) -> tuple[list[tuple[str, str]], list[str]]:
    """The checked pairs, less those proved never to collide (when asked and available)."""
    pairs = list(robot.allowed_pairs)
    if not exclude_never:
        return pairs, []
    from boundary_learn.robot.never_pairs import possibly_colliding_pairs

    keep = list(possibly_colliding_pairs(robot))
    return keep, [f"{a}–{b}" for a, b in pairs if (a, b) not in keep]


@guard
def sample_pairs(
    out: Annotated[Path, typer.Option("--out", help="Pair-data file to write (.npz).")],
    n_uniform: Annotated[int, typer.Option("--n-uniform", min=1, help="Uniform configurations "
                                           "(every pair labelled).")] = 400_000,
    n_focused: Annotated[int, typer.Option("--n-focused", min=0, help="Near-contact rows per "
                                           "pair (only its chain joints perturbed).")] = 50_000,
    seed: Annotated[int, typer.Option("--seed", help="Master seed.")] = 0,
    workers: Annotated[int, typer.Option("--workers", min=1, help="Worker processes.")] = 2,
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
    force: ForceOpt = False,
) -> None:
    """Exact per-pair signed distances (python-fcl) for the pairwise SCA form."""
    from boundary_learn.sampling.pair_data import generate_pair_data

    if out.suffix != ".npz":
        raise ConfigError(f"--out must be a .npz file, got {out}")
    refuse_existing_file(out, force, "pair-data file")
    check_writable_dir(out.parent)
    _, m = robot_from_options(robot, profile, urdf, srdf)
    with console.status(f"{m.name}: labelling {n_uniform:,} uniform + "
                        f"{n_focused:,} × {len(m.allowed_pairs)} pair rows"):
        d = generate_pair_data(m, n_uniform=n_uniform, n_focused=n_focused, seed=seed,
                               workers=cap_workers(workers))
    d.save(out)
    console.print(f"wrote {out}: {len(d.pairs)} pairs, {n_uniform:,} uniform rows, "
                  f"{len(d.focused_d):,} focused rows in {d.manifest['seconds']:.0f} s")


@guard
def train_pairwise_cmd(
    data: Annotated[Path, typer.Option("--data", help="Pair-data file (sample pairs).")],
    out: Annotated[Path, typer.Option("--out", help="Model file to write (.npz).")],
    arch: Annotated[str, typer.Option(help="Hidden widths of every head.")] = "64,64",
    steps: Annotated[int, typer.Option(min=1, help="Optimiser steps.")] = 8000,
    batch: Annotated[int, typer.Option(min=1, help="Rows per pair per step.")] = 2048,
    lr: Annotated[float, typer.Option()] = 3e-3,
    tau: Annotated[float, typer.Option(help="Smooth-minimum temperature τ (m).")] = 0.005,
    seed: Annotated[int, typer.Option()] = 0,
    cert_data: Annotated[Path | None, typer.Option(
        "--cert-data", help="Fresh pair data (another seed): certify the pair margins too.",
    )] = None,
    n_level: Annotated[int, typer.Option("--n-level", min=100,
                                         help="Level-set points per pair (certification).")] = 4000,
    keep_never_pairs: Annotated[bool, typer.Option(
        "--keep-never-pairs", help="Also learn pairs proved never to collide.")] = False,
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
    force: ForceOpt = False,
) -> None:
    """Train the pairwise SCA form (one Tanh head per pair on its relative pose)."""
    from boundary_learn.sampling.pair_data import PairData
    from boundary_learn.training.pairwise import PairwiseConfig, train_pairwise
    from boundary_learn_cli.commands.train import parse_arch

    cfg = PairwiseConfig(hidden=parse_arch(arch), steps=steps, batch=batch, lr=lr, tau_m=tau,
                         seed=seed)
    refuse_existing_file(out, force, "model file")
    check_writable_dir(out.parent)
    d = PairData.load(data)
    cd = PairData.load(cert_data) if cert_data is not None else None
    _, m = robot_for_artifact(d.manifest["robot"], robot, profile, urdf, srdf,
                              what=f"--data {data}")
    if cd is not None and cd.manifest.get("seed") == d.manifest.get("seed"):
        raise ConfigError("--cert-data has the training data's seed: certify on fresh data")
    pairs, dropped = _pairs_to_learn(m, not keep_never_pairs)
    if dropped:
        console.print(f"left out (proved never to collide): {', '.join(dropped)}")

    def show(step: int, total: int, tl: float, vl: float) -> None:
        console.print(f"step {step}/{total}: train loss {tl:.4g}, val loss {vl:.4g}",
                      highlight=False)

    _model, rec = train_pairwise(d, m, out, cfg, pairs=pairs, progress=show)
    console.print(f"wrote {out} ({len(pairs)} heads, {rec['seconds']:.0f} s)")
    if cd is not None:
        _certify(out, out, m, cd, n_level, seed)


def _certify(src: Path, dst: Path, m, cd, n_level: int, seed: int) -> dict:
    from boundary_learn import load_model
    from boundary_learn.certify.pairwise import certify_pairs, write_pair_margins

    model = load_model(src, robot=m)

    def show(p: int, n: int, r: dict) -> None:
        dist = r["level_distance_m"] or {}
        console.print(f"[{p + 1}/{n}] {r['pair'][0]}–{r['pair'][1]}: ε {100 * r['margin_m']:.2f} "
                      f"cm, level set {r['level_colliding']}/{r['level_points']} colliding, "
                      f"true distance p50 {100 * (dist.get('p50') or 0):.2f} cm", highlight=False)

    rec = certify_pairs(model, m, cd, n_level=n_level, seed=seed, progress=show)
    write_pair_margins(src, dst, rec)
    console.print(f"wrote {dst}: pair margins certified: {rec['certified']}")
    return rec


@guard
def certify_pairs_cmd(
    model: Annotated[Path, typer.Argument(help="Pairwise SCA model file (.npz).")],
    data: Annotated[Path, typer.Option("--data", help="Fresh pair data (not the training "
                                       "seed).")],
    out: Annotated[Path, typer.Option("--out", help="Certified model file to write.")],
    n_level: Annotated[int, typer.Option("--n-level", min=100)] = 4000,
    seed: Annotated[int, typer.Option()] = 0,
    json_out: Annotated[bool, typer.Option("--json", help="Print the record as JSON.")] = False,
    force: ForceOpt = False,
) -> None:
    """Certify a pairwise model's per-pair margins on fresh exact per-pair data."""
    from boundary_learn import load_model
    from boundary_learn.sampling.pair_data import PairData

    refuse_existing_file(out, force, "model file")
    check_writable_dir(out.parent)
    ev = load_model(model)
    if getattr(ev, "form", None) != "pairwise":
        raise ConfigError(f"{model} is not a pairwise SCA model (form {ev.form!r})")
    d = PairData.load(data)
    _, m = robot_for_artifact(ev.meta["robot"], None, None, None, None, what=str(model),
                              check=lambda r: ev.check_robot(r))
    if d.manifest["robot"]["urdf_sha256"] != m.urdf_sha256:
        raise ConfigError(f"--data {data} was made for another robot than {model}")
    train_seed = (ev.meta.get("training", {}).get("data_manifest") or {}).get("seed")
    if train_seed is not None and d.manifest.get("seed") == train_seed:
        raise ConfigError("--data has the training data's seed: certify on fresh data")
    rec = _certify(model, out, m, d, n_level, seed)
    if json_out:
        print_json(rec)
