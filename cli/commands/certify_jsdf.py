"""``boundary-learn certify JSDF_MODEL``: the certified C3 margin of a JSDF model (called by
:mod:`boundary_learn_cli.commands.certify` for models of kind ``jsdf``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from boundary_learn.errors import ConfigError
from boundary_learn_cli._common import console, err_console, print_json, robot_for_artifact

#: The distance band's upper end (m) when --band is not given: covers the default 10-cm
#: scenario sphere (its centre is 10 cm from a link when the clearance reaches 0) with room.
DEFAULT_BAND_M = 0.15


def _cm(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.3f}"


def certify_jsdf_model(ev: Any, model: Path, *, n: int, seed: int, band: float | None,
                       workers: int, as_json: bool, write: bool, out: Path | None,
                       robot: Any, profile: Any, urdf: Any, srdf: Any,
                       sca_only: dict[str, bool]) -> None:
    """Certify the JSDF evaluator ``ev`` (read from ``model``) and print / store the result.

    ``sca_only``: option name → whether it was given; options that only mean something for a
    level-set (SCA) certification are refused rather than ignored."""
    from boundary_learn.certify import write_certification
    from boundary_learn.certify.jsdf import certify_jsdf, check_band

    given = [k for k, v in sca_only.items() if v]
    if given:
        raise ConfigError(
            f"{', '.join(given)} {'applies' if len(given) == 1 else 'apply'} only to "
            f"self-collision (SCA) models; {model} is a JSDF model, certified with --n "
            "(samples per link), --band (m) and --seed")
    band_m = DEFAULT_BAND_M if band is None else float(band)
    check_band(0.0, band_m)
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

        cert = certify_jsdf(ev, rob, n=n, band_max_m=band_m, seed=seed, n_threads=workers,
                            progress=progress)
    written = None
    if write or out is not None:
        written = write_certification(model, cert.to_dict(), out)
    d = cert.to_dict()
    if as_json:
        print_json(d)
        return
    _print(d, model, written)


def _print(d: dict[str, Any], model: Path, written: Path | None) -> None:
    from rich.table import Table

    cfg = d["config"]
    t = Table(title=f"over-estimation Γ − d of {model.name} (cm) at true distance "
              f"{_cm(cfg['band_min_m'])}–{_cm(cfg['band_max_m'])} cm, {cfg['n_per_link']} "
              "(q, x) per link")
    for c in ("link", "max", "p50", "p90", "p99", "p99.9", "p99 |e|", "over-est."):
        t.add_column(c, justify="right")
    for name, s in [*d["per_link"].items(), ("all", d["overall"])]:
        q = s["over_estimation_quantiles_m"]
        t.add_row(name, _cm(s["max_over_estimation_m"]), _cm(q["p50"]), _cm(q["p90"]),
                  _cm(q["p99"]), _cm(q["p99.9"]), _cm(s["abs_error_quantiles_m"]["p99"]),
                  f"{100 * s['over_estimated_fraction']:.1f} %")
    console.print(t)
    console.print(
        f"certified C3 margin ε* = {d['margin']:.4g} m (max over-estimation); 95 % bound on "
        f"the share of each link's band over-estimated by more than ε*: "
        f"{d['exceed_ub95']:.2g}; covers spheres of radius ≤ {cfg['band_max_m']:g} m",
        highlight=False)
    console.print(f"{d['seconds']:.0f} s" + (f"; wrote the certification into {written}"
                                              if written is not None else ""), highlight=False)
