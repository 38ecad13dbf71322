"""The campaign section of ``report.md``: targets table, worst episodes and histograms.

:func:`campaign_markdown` turns a finished campaign (``campaign.json``'s content) into markdown
and writes ``campaign_histograms.png`` (per-episode min exact self distance, min exact sphere
clearance, max joint-speed ratio |q̇ᵢ|/v_maxᵢ and max torque rate |τ̇ᵢ|, with the real arm's
limits drawn in); :func:`campaign_section` runs (or resumes) the campaign first.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn.simulation.output import fmt_value

__all__ = ["TARGETS", "campaign_config", "campaign_markdown", "campaign_section",
           "compare_markdown", "plot_campaign"]

#: Issue 11's campaign targets: (aggregate key, label, test on (value, episodes)).
TARGETS: tuple[tuple[str, str, Callable[[float, int], bool], str], ...] = (
    ("true_self_collision_episodes", "episodes with a true self-collision",
     lambda v, n: v == 0, "0"),
    ("sphere_penetration_episodes", "episodes with a sphere penetration",
     lambda v, n: v == 0, "0"),
    ("joint_limit_violation_episodes", "episodes with a joint-position limit violation",
     lambda v, n: v == 0, "0"),
    ("velocity_limit_violation_episodes", "episodes with a joint-velocity limit violation",
     lambda v, n: v == 0, "0"),
    ("torque_limit_violation_episodes", "episodes with a torque-limit violation",
     lambda v, n: v == 0, "0"),
    ("torque_rate_violation_episodes", "episodes with a torque-rate violation (the arm's limit)",
     lambda v, n: v == 0, "0"),
    ("floor_penetration_episodes", "episodes with a link below the floor (exact meshes)",
     lambda v, n: v == 0, "0"),
    ("hard_violation_episodes", "episodes with any hard row exceeded (self, sphere, joint "
     "position, velocity, torque, torque rate, floor)", lambda v, n: v == 0, "0"),
    ("fallback_step_fraction", "QP fallback steps (fraction of all steps)",
     lambda v, n: v <= 1e-3, "≤ 0.1 %"),
    ("settled_episodes", "episodes settled (‖q̇‖ < 0.05 rad/s over the last second)",
     lambda v, n: v >= 0.95 * n, "≥ 95 %"),
    ("reached_feasible_target_fraction", "episodes with a feasible target that reach it "
     "(settled within 2 cm)", lambda v, n: v >= 0.95, "≥ 95 %"),
    ("equilibrium_infeasible_target_fraction", "episodes with an infeasible target at a "
     "constrained equilibrium", lambda v, n: v >= 0.95, "≥ 95 %"),
)

#: For the fraction rows of :data:`TARGETS`: (numerator key, denominator key).
_FRACTIONS = {
    "reached_feasible_target_fraction": ("reached_feasible_target_episodes",
                                         "feasible_target_episodes"),
    "equilibrium_infeasible_target_fraction": ("equilibrium_infeasible_target_episodes",
                                               "infeasible_target_episodes"),
}


def _shown(a: dict[str, Any], key: str, n: int) -> str:
    """A target row's value as the table shows it."""
    v = a.get(key)
    if v is None:
        return "–"
    if key == "fallback_step_fraction":
        return f"{100 * v:.3f} % ({a['fallback_steps']}/{a['steps']} steps)"
    if key in _FRACTIONS:
        num, den = _FRACTIONS[key]
        return f"{a.get(num)}/{a.get(den)}"
    return f"{v}/{n}"


def plot_campaign(campaign: dict[str, Any], out_png: str | Path) -> Path:
    """Write the 2×2 histogram figure of the per-episode worst values; return its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    eps = campaign["episodes"]

    def col(key: str) -> np.ndarray:
        return np.array([e[key] for e in eps if e.get(key) is not None], dtype=float)

    limits = (campaign.get("arm_limits") or {})
    known = [float(v) for v in limits.get("torque_rate_Nm_s") or [] if v is not None]
    rate_lim = min(known) if known else float("nan")  # no line for an unknown limit
    fig, axs = plt.subplots(2, 2, figsize=(10, 7))
    panels = (
        (axs[0, 0], 100 * col("true_min_self_distance_m"), "min exact self distance (cm)",
         0.0, False),
        (axs[0, 1], 100 * col("true_min_obstacle_clearance_m"),
         "min exact sphere clearance (cm; episodes with spheres)", 0.0, False),
        (axs[1, 0], col("max_joint_speed_ratio"), "max |q̇ᵢ| / velocity limitᵢ", 1.0, False),
        (axs[1, 1], col("max_torque_rate_Nm_s"), "max |τ̇ᵢ| (N·m/s)", rate_lim, True),
    )
    for ax, v, label, limit, logx in panels:
        if v.size:
            lo, hi = np.nanmin([float(v.min()), limit]), np.nanmax([float(v.max()), limit])
            if logx:
                lo = max(lo, 1.0)
                bins = np.geomspace(lo / 1.2, hi * 1.2, 31)
                ax.set_xscale("log")
            else:
                pad = 0.05 * max(hi - lo, 1e-3)
                bins = np.linspace(lo - pad, hi + pad, 31)
            ax.hist(v, bins=bins, color="tab:blue", alpha=0.8)
        else:
            ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center")
        ax.set_xlabel(label)
        ax.set_ylabel("episodes")
        if np.isfinite(limit):
            ax.axvline(limit, color="tab:red", ls="--", lw=1.2, label="limit")
            ax.legend(loc="best", fontsize=8)
    fig.suptitle(f"campaign: {len(eps)} episodes, seed {campaign.get('seed')}")
    fig.tight_layout()
    p = Path(out_png)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=90)
    plt.close(fig)
    return p




def campaign_markdown(campaign: dict[str, Any], out_dir: str | Path,
                      rel_prefix: str = "") -> str:
    """Markdown section for a finished campaign; writes the figure into ``out_dir``.

    Args:
        campaign: ``campaign.json``'s content (:func:`~.campaign.run_campaign`'s return).
        out_dir: folder of the figure (``campaign_histograms.png``).
        rel_prefix: path of ``out_dir`` relative to the markdown file (for the image link).
    """
    a = campaign["aggregate"]
    cfg = campaign["config"]
    n = int(a["episodes"])
    fig = plot_campaign(campaign, Path(out_dir) / "campaign_histograms.png")
    rows = ["| target | ours | wanted | result |", "|---|---|---|---|"]
    for key, label, ok, wanted in TARGETS:
        v = a.get(key)
        passed = v is not None and ok(float(v), n)
        rows.append(f"| {label} | {_shown(a, key, n)} | {wanted} | "
                    f"{'pass' if passed else '**fail**'} |")
    w = a["worst"]
    worst = ["| worst over the campaign | value | episode |", "|---|---|---|"]
    for key, label in (
        ("min_self_distance_m", "min exact self distance (m)"),
        ("min_sphere_clearance_m", "min exact sphere clearance (m)"),
        ("min_joint_limit_margin_rad", "min joint-limit margin (rad)"),
        ("max_joint_speed_ratio", "max joint-speed ratio"),
        ("max_joint_acceleration_ratio", "max joint-acceleration ratio"),
        ("max_torque_ratio", "max torque ratio"),
        ("max_torque_rate_Nm_s", "max torque rate (N·m/s)"),
        ("max_final_position_error_m", "max final position error (m)"),
        ("min_floor_clearance_m", "min exact floor clearance of the moving links (m)"),
    ):
        e = w.get(key)
        worst.append(f"| {label} | {fmt_value(e['value']) if e else '–'} | "
                     f"{e['episode'] if e else '–'} |")
    arm = campaign.get("robot") or cfg.get("robot") or "the arm"
    other = (f"Also: {a['reflex_episodes']}/{n} episodes with a step the real {arm} would stop "
             f"on (any limit; by kind: "
             + ", ".join(f"{k} {v}" for k, v in (a.get('reflex_episodes_by_kind') or {}).items())
             + f"), {a['acceleration_limit_violation_episodes']}/{n} over the joint "
             f"acceleration limits, {a['torque_limit_violation_episodes']}/{n} over the torque "
             f"limits, {a['fallback_episodes']}/{n} with a QP fallback step; settled "
             f"{a['settled_episodes']}/{n} = {a.get('reached_target_episodes', '–')} at the "
             f"target + {a.get('constrained_equilibrium_episodes', '–')} at a constrained "
             f"equilibrium; targets with a feasible rest: "
             f"{a.get('feasible_target_episodes', '–')}, without: "
             f"{a.get('infeasible_target_episodes', '–')} (IK search with exact checks).")
    robot_opt = (f"--profile {cfg['profile']}" if cfg.get("profile") else
                 f"--urdf {cfg['urdf']}" if cfg.get("urdf") else f"--robot {arm}")
    cmd = (f"boundary-learn campaign {robot_opt} --episodes {n} --seed {campaign['seed']} "
           f"--duration {cfg['duration_s']:g} "
           + (f"--model-dir {cfg['model_dir']} " if cfg.get("model_dir") else "")
           + "--out DIR")
    lines = [
        f"## Randomized safety campaign ({arm})",
        "",
        f"{n} seeded episodes of {cfg['duration_s']:g} s (seed {campaign['seed']}), every "
        "constraint on (joint limits, self-collision, external collision, singularity, "
        + ("the floor, " if cfg.get("floor_constraint", False) else "")
        + "and the controller's own velocity/torque-rate rows where it has them). Each "
        "episode: a "
        "collision-free start (exact self distance > "
        f"{100 * cfg['start_self_margin_m']:g} cm, ≥ {cfg['start_joint_margin_rad']:g} rad "
        f"inside the joint limits, ≥ {100 * cfg['start_sphere_margin_m']:g} cm from every "
        "sphere), a target inside the body, behind a sphere or elsewhere in the workspace, "
        f"{cfg['n_spheres'][0]}–{cfg['n_spheres'][1]} spheres of "
        f"{100 * cfg['sphere_radius_m'][0]:g}–{100 * cfg['sphere_radius_m'][1]:g} cm, "
        f"{cfg['n_pushes'][0]}–{cfg['n_pushes'][1]} pushes of "
        f"{cfg['push_force_N'][0]:g}–{cfg['push_force_N'][1]:g} N on the EE (none in the "
        f"last {cfg['quiet_s']:g} s). Truth: exact geometry and the arm's limits (its profile), "
        f"checked on every 1-ms step ({', '.join(campaign.get('truth_source') or ['–'])}). "
        f"Every episode reruns from (seed, index): `{cmd}`.",
        "",
        *rows,
        "",
        *worst,
        "",
        other,
        "",
        f"![campaign histograms]({rel_prefix}{fig.name})",
        "",
    ]
    return "\n".join(lines)


def campaign_config(episodes: int, *, model_dir: str | Path | None = None,
                    plant: str = "mujoco", quick: bool = False, seed: int = 0,
                    profile: Any = None, sca_model: str | Path | None = None,
                    jsdf_model: str | Path | None = None, constraints: tuple[Any, ...] = (),
                    plugins: tuple[str, ...] = ()) -> Any:
    """The :class:`~boundary_learn.simulation.campaign.CampaignConfig` of a report's campaign
    section (arguments as :func:`campaign_section`)."""
    from boundary_learn.robot.profile import RobotProfile
    from boundary_learn.simulation.campaign import CampaignConfig

    if profile is not None and not isinstance(profile, str | RobotProfile):
        raise TypeError(f"profile must be a RobotProfile or a name, got {type(profile)}")
    robot = {"robot": profile or "panda"} if profile is None or isinstance(profile, str) else {
        "robot": profile.name, "profile": profile}
    cfg = CampaignConfig(episodes=int(episodes), seed=seed,
                         model_dir=str(model_dir) if model_dir is not None else None,
                         plant=plant, **robot,
                         sca_model=str(sca_model) if sca_model is not None else None,
                         jsdf_model=str(jsdf_model) if jsdf_model is not None else None,
                         constraints=tuple(constraints), plugins=tuple(plugins))
    if quick:
        import dataclasses

        cfg = dataclasses.replace(cfg, duration_s=3.0)
    return cfg


def campaign_section(out_dir: str | Path, episodes: int, *, model_dir: str | Path | None = None,
                     plant: str = "mujoco", quick: bool = False, seed: int = 0,
                     rel_prefix: str = "campaign/", force: bool = False,
                     progress: Callable[[str], None] | None = None, profile: Any = None,
                     sca_model: str | Path | None = None,
                     jsdf_model: str | Path | None = None,
                     warn: Callable[[str], None] | None = None,
                     constraints: tuple[Any, ...] = (), plugins: tuple[str, ...] = ()) -> str:
    """Run (or resume) a campaign of ``episodes`` into ``out_dir`` and return its section.

    ``quick``: 3-s episodes instead of the default 5 s. ``progress`` gets one line per
    finished episode. ``force``: replace a different campaign found in ``out_dir``.
    ``profile``: the robot's profile (bundled name or
    :class:`~boundary_learn.robot.profile.RobotProfile`; a profile read from a file is passed
    on by its path; default: the CLI's default robot). ``sca_model``/``jsdf_model``: model
    files instead of ``model_dir``'s. ``warn``: one line per warning (damaged episodes re-run,
    a rebuilt campaign.json; see :func:`~.campaign.run_campaign`). ``constraints``/``plugins``:
    as :class:`~boundary_learn.simulation.campaign.CampaignConfig`'s.
    """
    from boundary_learn.simulation.campaign import run_campaign

    cfg = campaign_config(episodes, model_dir=model_dir, plant=plant, quick=quick, seed=seed,
                          profile=profile, sca_model=sca_model, jsdf_model=jsdf_model,
                          constraints=constraints, plugins=plugins)

    def tick(done: int, total: int, s: dict[str, Any] | None) -> None:
        if progress and s is not None:
            progress(f"campaign episode {s['index']} ({done}/{total}): "
                     f"{'settled' if s['flags']['settled'] else 'not settled'}")

    result = run_campaign(cfg, out_dir, progress=tick, force=force, warn=warn)
    return campaign_markdown(result, out_dir, rel_prefix)


def compare_markdown(campaigns: dict[str, dict[str, Any]]) -> str:
    """One markdown table of several campaigns side by side (e.g. before / after a controller
    change): the target counts, the median and worst per-episode peaks.

    Args:
        campaigns: {column label: ``campaign.json`` content}.
    """
    labels = list(campaigns)

    def med(c: dict[str, Any], key: str) -> str:
        v = [e[key] for e in c["episodes"] if e.get(key) is not None]
        return fmt_value(float(np.median(v))) if v else "–"

    def worst(c: dict[str, Any], key: str) -> str:
        w = c["aggregate"]["worst"].get(key)
        return f"{fmt_value(w['value'])} (ep. {w['episode']})" if w else "–"

    rows: list[tuple[str, Callable[[dict[str, Any]], str]]] = [
        ("episodes × duration (s)",
         lambda c: f"{c['aggregate']['episodes']} × {c['config']['duration_s']:g}"),
    ]
    for key, label, _, wanted in TARGETS:
        def cell(c: dict[str, Any], key: str = key) -> str:
            a = c["aggregate"]
            if key == "fallback_step_fraction":
                return f"{100 * (a[key] or 0):.3f} %"
            return _shown(a, key, a["episodes"])
        rows.append((f"{label} (target {wanted})", cell))
    rows += [
        ("episodes the real arm would stop (any limit)",
         lambda c: f"{c['aggregate']['reflex_episodes']}/{c['aggregate']['episodes']}"),
        ("joint-acceleration limit exceeded",
         lambda c: f"{c['aggregate']['acceleration_limit_violation_episodes']}/"
                   f"{c['aggregate']['episodes']}"),
        ("max joint-speed ratio: median / worst",
         lambda c: f"{med(c, 'max_joint_speed_ratio')} / {worst(c, 'max_joint_speed_ratio')}"),
        ("max torque rate (N·m/s): median / worst",
         lambda c: f"{med(c, 'max_torque_rate_Nm_s')} / {worst(c, 'max_torque_rate_Nm_s')}"),
        ("min exact self distance (m), worst", lambda c: worst(c, "min_self_distance_m")),
        ("min exact sphere clearance (m), worst", lambda c: worst(c, "min_sphere_clearance_m")),
        ("min exact floor clearance (m), worst", lambda c: worst(c, "min_floor_clearance_m")),
    ]
    out = ["| | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for label, fn in rows:
        out.append(f"| {label} | " + " | ".join(fn(campaigns[k]) for k in labels) + " |")
    return "\n".join(out) + "\n"
