"""PNG figures like the paper's Fig. 3/4: h(t) per constraint, true distances with and without
constraints, MI(t), passivity/energy balance and the external force (matplotlib, Agg)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn.simulation.runner import SimulationResult

__all__ = ["plot_runs"]


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _label(r: SimulationResult) -> str:
    return "with constraints" if r.scenario.constrained else "without constraints"


def plot_runs(results: Sequence[SimulationResult], out_dir: str | Path,
              prefix: str = "") -> dict[str, str]:
    """Write the figures of one scenario (one run, or the with/without pair) into ``out_dir``.

    Returns {figure kind: file name} (names relative to ``out_dir``): ``h``, ``distances``,
    ``manipulability``, ``energy``, ``force``.
    """
    plt = _plt()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, str] = {}
    title = results[0].scenario.name
    con = [r for r in results if r.scenario.constrained] or list(results)
    figures = (("h", _fig_h(plt, con[0], title)),
               ("distances", _fig_distances(plt, results, title)),
               ("manipulability", _fig_mi(plt, results, title)),
               ("energy", _fig_energy(plt, results, title)),
               ("force", _fig_force(plt, con[0], title)))
    for kind, fig in figures:
        if fig is None:
            continue
        name = f"{prefix}{kind}.png"
        fig.tight_layout()
        fig.savefig(out / name, dpi=90)
        plt.close(fig)
        files[kind] = name
    return files


def _fig_h(plt: Any, r0: SimulationResult, title: str) -> Any:
    """h(t) per constraint (learned/analytic barrier values seen by the controller); None
    without constraint values in the log."""
    hkeys = [k for k in r0.log if k.startswith("h_")]
    if not hkeys:
        return None
    fig, axes = plt.subplots(len(hkeys), 1, figsize=(6, 1.8 * len(hkeys) + 0.6),
                             sharex=True, squeeze=False)
    for ax, k in zip(axes[:, 0], hkeys, strict=True):
        ax.plot(r0.log["t"], r0.log[k])
        ax.axhline(0.0, color="k", lw=0.7, ls="--")
        ax.set_ylabel(k[2:].replace("_", " "), fontsize=8)
    axes[0, 0].set_title(f"{title}: h(t), {_label(r0)} (min over rows)")
    axes[-1, 0].set_xlabel("t (s)")
    return fig


def _fig_distances(plt: Any, results: Sequence[SimulationResult], title: str) -> Any:
    """True distances (exact geometry): self distance, and obstacle clearance if any."""
    has_obs = any("obstacle_clearance" in r.log for r in results)
    fig, axes = plt.subplots(1 + has_obs, 1, figsize=(6, 2.4 * (1 + has_obs) + 0.4),
                             squeeze=False)
    for r in results:
        axes[0, 0].plot(r.log["t"], r.log["self_distance"] * 100, label=_label(r))
        if has_obs and "obstacle_clearance" in r.log:
            axes[1, 0].plot(r.log["t"], r.log["obstacle_clearance"].min(axis=1) * 100,
                            label=_label(r))
    axes[0, 0].axhline(0.0, color="k", lw=0.7, ls="--")
    axes[0, 0].set_ylabel("self distance (cm)")
    axes[0, 0].set_title(f"{title}: exact-geometry distances")
    axes[0, 0].legend(fontsize=7)
    if has_obs:
        axes[1, 0].axhline(0.0, color="k", lw=0.7, ls="--")
        axes[1, 0].set_ylabel("obstacle clearance (cm)")
        axes[1, 0].legend(fontsize=7)
    axes[-1, 0].set_xlabel("t (s)")
    return fig


def _fig_mi(plt: Any, results: Sequence[SimulationResult], title: str) -> Any:
    """Manipulability, with C4's floor where a run has the singularity constraint."""
    fig, ax = plt.subplots(figsize=(6, 2.6))
    for r in results:
        ax.plot(r.log["t"], r.log["mi"], label=_label(r))
    if any("singularity" in r.scenario.constraints for r in results):
        ax.axhline(results[0].scenario.sa_floor, color="r", lw=0.8, ls="--", label="floor ε_SA")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("MI (m³)")
    ax.set_title(f"{title}: manipulability")
    ax.legend(fontsize=7)
    return fig


def _fig_energy(plt: Any, results: Sequence[SimulationResult], title: str) -> Any:
    """Storage S(t) and the passivity balance on passive intervals."""
    fig, axes = plt.subplots(2, 1, figsize=(6, 4.2), sharex=True)
    for r in results:
        axes[0].plot(r.log["t"], r.log["storage"], label=_label(r))
        axes[1].plot(r.log["t"], r.log["balance"], ".", ms=2, label=_label(r))
    axes[0].set_ylabel("storage S (J)")
    axes[0].set_title(f"{title}: energy; balance ∫Fᵀẋdt − ΔS on passive intervals")
    axes[0].legend(fontsize=7)
    axes[1].axhline(0.0, color="k", lw=0.7, ls="--")
    axes[1].set_ylabel("balance (J)")
    axes[1].set_xlabel("t (s)")
    return fig


def _fig_force(plt: Any, r0: SimulationResult, title: str) -> Any:
    """The external force on the EE (world frame)."""
    fig, ax = plt.subplots(figsize=(6, 2.4))
    f = np.asarray(r0.log["f_ext"])
    for i, c in enumerate("xyz"):
        ax.plot(r0.log["t"], f[:, i], label=f"F_{c}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("F_ext (N)")
    ax.set_title(f"{title}: external force on the EE")
    ax.legend(fontsize=7)
    return fig
