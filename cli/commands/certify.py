"""``boundary-learn certify MODEL``: level-set certification of an SCA model, or the certified
C3 margin of a JSDF model (:mod:`boundary_learn_cli.commands.certify_jsdf`); exact geometry."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Annotated, Any

import typer

from boundary_learn.errors import ConfigError
from boundary_learn_cli._common import (
    ForceOpt,
    ProfileOpt,
    RobotOpt,
    SrdfOpt,
    UrdfOpt,
    check_writable_dir,
    console,
    err_console,
    guard,
    print_json,
    refuse_existing_file,
    robot_for_artifact,
)
from boundary_learn_cli.commands.sample import BackendOpt, RayAddressOpt, resolve_backend


def _cm(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.2f}"


def certify(
    model: Annotated[Path, typer.Argument(help="SCA or JSDF model file (.npz), or a bundled "
                                         "model's name (panda_sca).")],
    level: Annotated[
        float | None, typer.Option("--level", help="Level L to report (model units; default 0).")
    ] = None,
    n: Annotated[int, typer.Option("--n", help="Level-set points per level (JSDF models: (q, x) "
                                    "samples per link).")] = 100_000,
    seed: Annotated[int, typer.Option("--seed", help="Master seed (fresh streams).")] = 0,
    n_search: Annotated[
        int | None,
        typer.Option("--n-search", help="Points per level while bisecting ε* (default "
                     "min(N, 20000)); the result is verified on N fresh points."),
    ] = None,
    n_uniform: Annotated[
        int, typer.Option("--n-uniform", help="Fresh uniform test configurations (0: skip).")
    ] = 100_000,
    n_near: Annotated[
        int, typer.Option("--n-near", help="Fresh near-boundary (|d| ≤ 2 cm) rows (0: skip).")
    ] = 20_000,
    no_search: Annotated[
        bool, typer.Option("--no-search", help="Do not search the certified margin ε*.")
    ] = False,
    workers: Annotated[int, typer.Option("--workers", help="Labelling processes.")] = 1,
    backend: BackendOpt = "local",
    ray_address: RayAddressOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    write: Annotated[
        bool, typer.Option("--write", help="Store the result in the model file's metadata.")
    ] = False,
    out: Annotated[
        Path | None, typer.Option("--out", help="Write a certified copy of the model to this "
                                  "file instead (the model is left as it is; needed for a "
                                  "bundled model of an installed package).")
    ] = None,
    force: ForceOpt = False,
    band: Annotated[
        float | None, typer.Option("--band", help="JSDF models: certify at true distances "
                                   "0..BAND m from each link (default 0.15).")
    ] = None,
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
) -> None:
    """Sample the learned level set {Γ = L}, label it with exact geometry (mesh BVH collision,
    convex signed distance) and search the certified margin ε* (smallest level with zero
    colliding points among N samples of its level set). A JSDF model: measure its
    over-estimation of distance at N (q, x) per link within --band of the link (exact mesh
    distance) and derive the certified C3 margin (the controller's default ε_ECA)."""
    from boundary_learn.certify import certify as run_certify
    from boundary_learn.certify import write_certification
    from boundary_learn.export import load_model

    if level is not None and not math.isfinite(level):
        raise ConfigError(f"--level must be a finite number, got {level}")
    if n <= 0:
        raise ConfigError(f"--n must be a positive number of level-set points, got {n}")
    if n_search is not None and n_search <= 0:
        raise ConfigError(f"--n-search must be positive, got {n_search}")
    if n_uniform < 0 or n_near < 0:
        raise ConfigError("--n-uniform and --n-near must be >= 0")
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    if seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {seed}")
    model = _writable_target(model, write, out, force)
    backend, workers = resolve_backend(backend, ray_address, workers)
    ev = load_model(model)
    if getattr(ev, "kind", "") == "jsdf":  # the certified C3 margin (boundary_learn.certify.jsdf)
        from boundary_learn_cli.commands.certify_jsdf import certify_jsdf_model

        certify_jsdf_model(
            ev, model, n=n, seed=seed, band=band, workers=workers, as_json=as_json, write=write,
            out=out, robot=robot, profile=profile, urdf=urdf, srdf=srdf,
            sca_only={"--level": level is not None, "--n-search": n_search is not None,
                      "--no-search": no_search, "--n-uniform": n_uniform != 100_000,
                      "--n-near": n_near != 20_000, "--backend ray": backend != "local"})
        return
    if band is not None:
        raise ConfigError("--band applies to JSDF models only")
    if getattr(ev, "kind", "") != "sca":
        raise ConfigError(
            f"{model} is a {getattr(ev, 'kind', '?').upper()} model; certify needs a "
            "self-collision (SCA) model"
        )
    _check_level_range(ev, level)
    if write:
        _check_replaces_no_stronger(ev, model, n, no_search, force)
    # The robot the model names (bundled), or the one the options give; checked against it.
    _, rob = robot_for_artifact(ev.meta["robot"], robot, profile, urdf, srdf,
                                what=f"model {model}", check=ev.check_robot)

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("{task.description}"), BarColumn(),
                  TextColumn("{task.completed}/{task.total}"), TimeElapsedColumn(),
                  console=err_console, transient=True) as bar:
        tasks: dict[str, Any] = {}

        def progress(what: str, done: int, total: int) -> None:
            if what not in tasks:
                tasks[what] = bar.add_task(what, total=total)
            bar.update(tasks[what], completed=done, total=total)

        cert = run_certify(ev, rob, level=level, n=n, seed=seed, n_search=n_search,
                           search=not no_search, n_uniform=n_uniform, n_near=n_near,
                           workers=workers, backend=backend, ray_address=ray_address,
                           progress=progress)
    written = write_certification(model, cert, out) if write or out is not None else None
    d = cert.to_dict()
    if as_json:
        print_json(dict(d, margin_searched=not no_search))
        return
    _print(d, model, ev.units, written, searched=not no_search)


certify = guard(certify)


def _writable_target(model: Path, write: bool, out: Path | None, force: bool) -> Path:
    """The model file to read (a bundled name resolved), after checking — before any work —
    that the requested write can happen: never into an installed package, never over an
    existing ``--out`` without ``--force``."""
    from boundary_learn import models as bundled

    path = bundled.as_path(model)
    if write and out is not None:
        raise ConfigError("give --write (store in MODEL) or --out FILE (a certified copy), "
                          "not both")
    if write and bundled.is_installed_bundle(path):
        raise ConfigError(f"{model} is a bundled model inside the installed package, which "
                          "certify never modifies; pass --out FILE to write a certified copy")
    if write and path.is_file() and not (os.access(path, os.W_OK)
                                         and os.access(path.parent, os.W_OK)):
        raise ConfigError(f"{path} is read-only (or its folder is), and --write rewrites it; "
                          "pass --out FILE to write a certified copy instead, or make it "
                          "writable")
    if out is not None:
        if out.resolve() == path.resolve():
            raise ConfigError("--out is the model itself; use --write to store the result in it")
        if bundled.is_installed_bundle(out):
            raise ConfigError(f"--out {out} is inside the installed package; choose a file "
                              "elsewhere")
        refuse_existing_file(out, force, "model file")
        check_writable_dir(out.parent if str(out.parent) else Path("."))
    return path


def _check_level_range(ev: Any, level: float | None, n_probe: int = 2000) -> None:
    """Refuse a ``--level`` far outside the values Γ takes (its level set is empty; projecting
    onto it overflows): measured on ``n_probe`` seeded uniform configurations."""
    import numpy as np

    if level is None:
        return
    lo, hi = np.asarray(ev.lower, dtype=float), np.asarray(ev.upper, dtype=float)
    q = lo + np.random.default_rng(0).random((n_probe, lo.size)) * (hi - lo)
    v = np.asarray(ev.value(q), dtype=float).reshape(-1)
    v = v[np.isfinite(v)]
    if not v.size:
        return
    vmin, vmax = float(v.min()), float(v.max())
    span = max(vmax - vmin, 1e-9)
    if not vmin - span <= level <= vmax + span:
        raise ConfigError(
            f"--level {level:g} is far outside the values Γ takes on this model ({vmin:.4g} … "
            f"{vmax:.4g} over {n_probe} uniform configurations), so its level set is empty; "
            f"choose a level between {vmin:.4g} and {vmax:.4g}")


def _check_replaces_no_stronger(ev: Any, model: Path, n: int, no_search: bool,
                                force: bool) -> None:
    """``--write`` must not silently replace a stronger certification (more points per level,
    or a certified ε* that this run does not search)."""
    old = ev.meta.get("certification") if isinstance(getattr(ev, "meta", None), dict) else None
    if not isinstance(old, dict) or force:
        return
    old_n = (old.get("config") or {}).get("n")
    old_m = old.get("margin")
    eps = f"ε* {old_m:.4g}" if isinstance(old_m, int | float) else "no ε*"
    why = None
    if isinstance(old_n, int) and n < old_n:
        why = (f"over {old_n} level-set points per level ({eps}); this run (--n {n}) would "
               f"replace it with one over {n}")
    elif no_search and old_m is not None:
        why = (f"with a certified margin ({eps}, {old_n} points per level); --no-search would "
               "replace it with one without ε*")
    if why:
        raise ConfigError(f"{model} already carries a certification {why}; pass --force to "
                          "replace it, or --out FILE to write a certified copy")


def _print(d: dict[str, Any], model: Path, units: str, wrote: Path | None, *,
           searched: bool = True) -> None:
    from rich.table import Table

    t = Table(title=f"level sets of {model.name} (Γ in {units or 'model units'})")
    for c in ("level", "N", "colliding", "95 % UB", "p1 cm", "p10 cm", "p50 cm", "p90 cm",
              "converged"):
        t.add_column(c, justify="right")
    rows = [d["level_set"], *d["other_levels"]]
    if d["margin_stats"]:
        rows.append(d["margin_stats"])
    for s in sorted(rows, key=lambda s: s["level"]):
        p = s["distance_percentiles_m"]
        t.add_row(f"{s['level']:.4g}", str(s["n"]), str(s["colliding"]),
                  f"{s['colliding_ub95']:.2e}", _cm(p["p1"]), _cm(p["p10"]), _cm(p["p50"]),
                  _cm(p["p90"]), f"{100 * s['converged_fraction']:.0f} %")
    console.print(t)
    m = d["margin"]
    if not searched:
        ls = d["level_set"]
        console.print(f"certified margin ε*: not searched (--no-search); the level set Γ = "
                      f"{ls['level']:.4g} has {ls['colliding']} colliding of {ls['n']} points"
                      + (" (none collides: a candidate margin; certify without --no-search to "
                         "search ε*)" if ls["colliding"] == 0 else ""), highlight=False)
    else:
        console.print(f"certified margin ε* = {m:.4g}" if m is not None else
                      "certified margin ε*: not found (no level without colliding points)",
                      highlight=False)
    for key in ("uniform", "near_boundary"):
        a = d["accuracy"].get(key)
        if not a:
            continue
        parts = [f"{name.removeprefix('at_')} (Γ > {v['level']:.4g}): acc "
                 f"{100 * v['accuracy']:.2f} %, FNR {100 * v['fnr']:.2f} %, FPR "
                 f"{100 * v['fpr']:.2f} %" for name, v in a.items() if isinstance(v, dict)
                 and "accuracy" in v]
        console.print(f"{key} ({a['rows']} rows): " + "; ".join(parts), highlight=False)
    from boundary_learn.training.metrics import describe_free_space

    for name, v in (d["accuracy"].get("uniform") or {}).items():
        if isinstance(v, dict) and "free_space" in v:
            console.print(f"free space given away at {name.removeprefix('at_')}: "
                          + describe_free_space(v["free_space"]), highlight=False)
    console.print(f"{d['seconds']:.0f} s" + (f"; wrote the certification into {wrote}"
                                              if wrote is not None else ""), highlight=False)
