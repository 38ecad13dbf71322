"""Drawing an episode from its seed alone: the start pose, the target, the spheres and the pushes
(exact-geometry checks), the target's feasibility, the plant variant."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from boundary_learn.errors import ConfigError
from boundary_learn.simulation.scenarios import (
    PAPER_CONSTRAINTS,
    ForcePulse,
    ForceSchedule,
    Scenario,
)
from boundary_learn.simulation.variants import PlantVariant

if TYPE_CHECKING:
    pass
from boundary_learn.simulation.campaign.config import (
    TARGET_KINDS,
    CampaignConfig,
    Episode,
)

__all__ = [
    "CampaignGeometry",
    "episode_models",
    "episode_variant",
    "make_episode",
    "target_feasibility",
]


@dataclass(frozen=True)
class CampaignGeometry:
    """Where a campaign on one arm draws its targets (m, base frame), from the profile's
    ``[campaign]`` table.

    Attributes:
        shoulder: (3,) centre of the workspace shell: the origin of the link the second joint
            moves, at the home pose (Panda: panda_link2 at z = 0.333 m).
        reach_m: the arm's reach from the shoulder (``reach_m``; default: the largest
            shoulder–EE distance over 2 000 seeded uniform configurations).
        target_distance_m: (min, max) shoulder distance of ``workspace`` targets, (0.3/0.85,
            0.75/0.85)·reach (Panda: 0.3–0.75 m).
        min_target_z_m: lowest target height (``min_target_z_m``, default 0.1 m).
        base_column_radius_m: half-width of the square of ``inside_body`` targets around the
            base axis (``base_column_radius_m``, default 0.1 m).
        base_column_top_m: top of the ``inside_body`` targets (``base_column_top_m``; default
            shoulder height + 0.25·reach).
    """

    shoulder: tuple[float, float, float]
    reach_m: float
    target_distance_m: tuple[float, float]
    min_target_z_m: float
    base_column_radius_m: float
    base_column_top_m: float

    @classmethod
    def of(cls, profile: Any, robot: Any) -> CampaignGeometry:
        """The geometry of ``profile``'s arm (``robot`` is its RobotModel)."""
        tree = robot.tree
        link = tree.link_names[int(np.flatnonzero(np.asarray(tree.q_index) ==
                                                  min(1, robot.n_joints - 1))[0])]
        home = profile.home_q(robot)
        sh = np.asarray(robot.fk(home, [link])[0][:3, 3], dtype=float)
        reach = profile.campaign_value("reach_m", None)
        if reach is None:
            q = robot.sample_uniform(np.random.default_rng(0), 2000)
            ee = robot.fk(q, [robot.end_effector])[:, 0, :3, 3]
            reach = float(np.linalg.norm(ee - sh, axis=1).max())
        reach = float(reach)
        top = profile.campaign_value("base_column_top_m", float(sh[2]) + 0.25 * reach)
        return cls((float(sh[0]), float(sh[1]), float(sh[2])), reach,
                   (reach * (0.3 / 0.85), reach * (0.75 / 0.85)),
                   float(profile.campaign_value("min_target_z_m", 0.1)),
                   float(profile.campaign_value("base_column_radius_m", 0.1)), float(top))


@dataclass
class _Tools:
    robot: Any
    profile: Any
    geometry: CampaignGeometry
    gt: Any
    dyn: Any
    limits: Any
    sca: Any = None


_TOOLS: dict[tuple[str, str], _Tools] = {}


def _tools(config: CampaignConfig, sca_model: Path | None) -> _Tools:
    """Robot, profile, exact geometry, dynamics and the SCA model file ``sca_model`` (None:
    none), built once per process."""
    prof = config.robot_profile()
    key = (prof.sha256(), str(sca_model))
    if key not in _TOOLS:
        from boundary_learn.control import PinocchioDynamics
        from boundary_learn.simulation.ground_truth import GroundTruth

        robot = prof.robot()
        sca = None
        if sca_model is not None:
            from boundary_learn.simulation.models import load_models

            sca, _ = load_models(None, robot, sca=True, jsdf=False, profile=prof,
                                 sca_model=sca_model)
        _TOOLS[key] = _Tools(robot, prof, CampaignGeometry.of(prof, robot), GroundTruth(robot),
                             PinocchioDynamics.from_robot(robot), prof.arm_limits(robot), sca)
    return _TOOLS[key]


def episode_models(config: CampaignConfig, model_dir: str | Path | None = None
                   ) -> dict[str, Path]:
    """{"sca": path, "jsdf": path} an episode runs: the profile's file names in ``model_dir``
    (:func:`run_campaign` passes its ``out/models`` copies), or the config's files
    (:meth:`CampaignConfig.model_paths`) when None."""
    if model_dir is None:
        return config.model_paths()
    prof = config.robot_profile()
    return {k: Path(model_dir) / prof.model_file(k) for k in ("sca", "jsdf")}


def _episode_tools(config: CampaignConfig, models: dict[str, Path]) -> _Tools:
    return _tools(config, models["sca"] if config.start_in_safe_set else None)


# --------------------------------------------------------------------------- drawing episodes
def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return np.asarray(v / np.linalg.norm(v))


def _workspace_point(rng: np.random.Generator, geo: CampaignGeometry) -> np.ndarray:
    """A point the arm can reach: ``geo.target_distance_m`` from the shoulder, z ≥
    ``geo.min_target_z_m`` (Panda: 0.3–0.75 m from z = 0.333 m, z ≥ 0.1 m)."""
    shoulder = np.asarray(geo.shoulder, dtype=float)
    while True:
        p = shoulder + _unit(rng) * rng.uniform(*geo.target_distance_m)
        if p[2] >= geo.min_target_z_m:
            return p


#: Start poses drawn before a campaign gives up (one line naming the requirement that failed).
_START_DRAWS = 20_000


def _sample_start(cfg: CampaignConfig, tools: _Tools, rng: np.random.Generator
                  ) -> tuple[np.ndarray, float, float, int]:
    from boundary_learn.control import manipulability

    lo = np.asarray(tools.robot.lower, dtype=float) + cfg.start_joint_margin_rad
    hi = np.asarray(tools.robot.upper, dtype=float) - cfg.start_joint_margin_rad
    eps_sca = max(float(getattr(tools.sca, "margin", 0.0)), 0.0) if tools.sca else 0.0
    if np.any(lo >= hi):
        bad = [n for n, a, b in zip(tools.robot.joint_names, lo, hi, strict=True) if a >= b]
        raise ConfigError(f"campaign: no start pose can lie {cfg.start_joint_margin_rad:g} rad "
                          f"inside the limits of {', '.join(bad)} (range too small); lower "
                          "start_joint_margin_rad")
    need_mi = cfg.floor() + float(cfg.arm_value("start_mi_margin"))
    need_sd = float(cfg.arm_value("start_self_margin_m"))
    floor_z, box = tools.profile.floor_z(), tools.profile.table_box()
    failed = {"mi": 0, "self": 0, "sca": 0, "floor": 0}
    best_mi = 0.0
    for draws in range(1, _START_DRAWS + 1):
        q = rng.uniform(lo, hi)
        mi = manipulability(tools.dyn.frame_jacobian(q)[:3])
        best_mi = max(best_mi, float(mi))
        if mi < need_mi:
            failed["mi"] += 1
            continue
        fc = tools.gt.floor_clearance(q, floor_z)[0]
        moves = tools.gt.floor_height_varies
        # links whose lowest point keeps its height (a first link turning about the vertical)
        # cannot approach the floor: they need only be above it
        if float(fc[moves].min(initial=np.inf)) < cfg.start_floor_margin_m \
                or float(fc[~moves].min(initial=np.inf)) < 0.0 or (box is not None and float(
                    tools.gt.table_clearance(q, box).min(initial=np.inf))
                < cfg.start_floor_margin_m):
            failed["floor"] += 1
            continue
        sd = float(tools.gt.self_distance(q)[0])
        if sd <= need_sd:
            failed["self"] += 1
            continue
        if cfg.start_in_safe_set and tools.sca is not None:
            if float(np.asarray(tools.sca.value(q)).reshape(-1)[0]) - eps_sca <= 0:
                failed["sca"] += 1
                continue
        return q, sd, mi, draws
    n = _START_DRAWS
    if failed["mi"] == n:
        why = (f"the manipulability floor: MI ≥ sa_floor {cfg.floor():.3g} + start_mi_margin "
               f"{need_mi - cfg.floor():.3g} m³ was reached by none (best {best_mi:.3g} m³); "
               "lower sa_floor / start_mi_margin in the profile's [campaign] table (`robot "
               "init` measures them on the arm)")
    elif failed["floor"] >= n - failed["mi"]:
        why = (f"the floor: every pose above the MI floor has a link within "
               f"start_floor_margin_m {cfg.start_floor_margin_m:g} m of the floor (floor_z "
               f"{floor_z:g} m) or the table; check the profile's [workspace] table")
    elif failed["self"] >= failed["sca"]:
        why = (f"the start self distance: {failed['self']} of the {n - failed['mi']} poses above "
               f"the MI floor are closer than start_self_margin_m {need_sd:g} m to "
               "self-collision; lower it in the profile's [campaign] table")
    else:
        why = (f"the SCA model's safe set: {failed['sca']} poses that pass the other tests have "
               f"Γ(q) − margin {eps_sca:g} ≤ 0 (the model refuses them); use a better-trained "
               "or certified SCA model")
    raise ConfigError(f"campaign: no admissible start pose for {tools.robot.name} in {n} "
                      f"draws: {why}")


def _sphere_ok(c: np.ndarray, r: float, q0: np.ndarray, cfg: CampaignConfig,
               tools: _Tools) -> float | None:
    """Exact min clearance of the start pose to sphere (c, r), or None if below the margin."""
    clr = float(tools.gt.obstacle_clearance(q0, [(c, r)]).min())
    return clr if clr > float(cfg.arm_value("start_sphere_margin_m")) else None


#: Target draws per start pose, and start poses tried, before an episode gives up.
_TARGET_DRAWS = 200


_TARGET_STARTS = 20


def _draw_target(cfg: CampaignConfig, tools: _Tools, rng: np.random.Generator, kind: str,
                 q0: np.ndarray, x0: np.ndarray
                 ) -> tuple[np.ndarray, list[tuple[np.ndarray, float]], list[float]] | None:
    """(x*, spheres, their start clearances) of a ``kind`` target at least
    ``min_target_distance_m`` from the start EE position ``x0`` (``behind_sphere``: with the
    sphere in the way, clear of the start pose), or None after :data:`_TARGET_DRAWS` draws."""
    geo = tools.geometry
    for _ in range(_TARGET_DRAWS):
        spheres: list[tuple[np.ndarray, float]] = []
        clearances: list[float] = []
        if kind == "inside_body":
            b = geo.base_column_radius_m
            x_star = np.array([rng.uniform(-b, b), rng.uniform(-b, b),
                               rng.uniform(geo.min_target_z_m, geo.base_column_top_m)])
        elif kind == "workspace":
            x_star = _workspace_point(rng, geo)
        else:
            r = float(rng.uniform(*cfg.arm_value("sphere_radius_m")))
            d = _workspace_point(rng, geo) - x0
            d /= max(float(np.linalg.norm(d)), 1e-9)
            c = x0 + d * (r + rng.uniform(0.08, 0.25))
            clr = _sphere_ok(c, r, q0, cfg, tools)
            if clr is None:
                continue
            x_star = c + d * (r + rng.uniform(0.05, 0.2))
            spheres.append((c, r))
            clearances.append(clr)
        if float(np.linalg.norm(x_star - x0)) >= cfg.min_target_distance_m:
            return x_star, spheres, clearances
    return None


def make_episode(config: CampaignConfig, index: int, *, model_dir: str | Path | None = None
                 ) -> Episode:
    """Draw episode ``index`` of the campaign (deterministic in (config, model files, index)).

    ``model_dir``: folder with the models under the profile's file names (default: the
    config's files, :func:`episode_models`); only the SCA model is used here (start poses
    inside its safe set).
    """
    config.validate()
    return _draw(config, index, _episode_tools(config, episode_models(config, model_dir)))


def _draw(cfg: CampaignConfig, index: int, tools: _Tools) -> Episode:
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, index]))
    kind = TARGET_KINDS[int(rng.integers(len(TARGET_KINDS)))]
    draws = 0
    for _ in range(_TARGET_STARTS):  # a start that admits no target of this kind: a new start
        q0, sd0, mi0, n = _sample_start(cfg, tools, rng)
        draws += n
        x0 = np.asarray(tools.dyn.frame_position(q0), dtype=float)
        n_sph = int(rng.integers(cfg.n_spheres[0], cfg.n_spheres[1] + 1))
        if kind == "behind_sphere":
            n_sph = max(n_sph, 1)
        found = _draw_target(cfg, tools, rng, kind, q0, x0)
        if found is not None:
            break
    else:
        raise ConfigError(f"episode {index}: no {kind} target ({_TARGET_DRAWS} draws) from any "
                          f"of {_TARGET_STARTS} start poses: this arm's [campaign] geometry "
                          "(target_distance_m, min_target_z_m, base column, sphere radii) "
                          "leaves no room for one; widen it in the profile")
    assert found is not None
    x_star, spheres, clearances = found
    for _ in range(200):  # the remaining spheres, near the straight path x0 → x*
        if len(spheres) >= n_sph:
            break
        r = float(rng.uniform(*cfg.arm_value("sphere_radius_m")))
        c = x0 + rng.uniform(0.3, 0.8) * (x_star - x0) + rng.normal(scale=0.05, size=3)
        clr = _sphere_ok(c, r, q0, cfg, tools)
        if clr is not None:
            spheres.append((c, r))
            clearances.append(clr)
    # pushes: all over before the quiet tail
    push_end = min(cfg.push_window_end_s, cfg.duration_s - cfg.quiet_s)
    pulses: list[ForcePulse] = []
    for _ in range(int(rng.integers(cfg.n_pushes[0], cfg.n_pushes[1] + 1))):
        start = float(rng.uniform(min(cfg.push_start_s, push_end), push_end))
        end = min(start + float(rng.uniform(*cfg.push_length_s)), push_end)
        f = _unit(rng) * rng.uniform(*cfg.push_force_N)
        if end > start:
            pulses.append(ForcePulse(start, end, (float(f[0]), float(f[1]), float(f[2]))))
    pulses.sort(key=lambda p: p.start)
    sc = Scenario(
        name=f"campaign-{index:04d}",
        description=f"campaign seed {cfg.seed} episode {index}: target {kind}, "
                    f"{len(spheres)} sphere(s), {len(pulses)} push(es)",
        duration_s=float(cfg.duration_s),
        x_star=(float(x_star[0]), float(x_star[1]), float(x_star[2])),
        ds_gain=cfg.ds_gain,
        max_speed=cfg.max_speed,
        damping=cfg.damping,
        obstacles=tuple(((float(c[0]), float(c[1]), float(c[2])), float(r))
                        for c, r in spheres),
        forces=ForceSchedule(tuple(pulses), max_norm=float(cfg.push_force_N[1])),
        constraints=frozenset(PAPER_CONSTRAINTS) | ({"floor"} if cfg.floor_constraint else set()),
        q0=tuple(float(v) for v in q0),
        sa_floor=cfg.floor(),
        quick_duration_s=float(cfg.duration_s),
        robot=tools.profile.name,
    )
    return Episode(index, cfg.seed, kind, sc, sd0,
                   float(min(clearances)) if clearances else None, float(mi0), draws)


# --------------------------------------------------------------------------- target feasibility
#: IK iterations per seed, and how close (m) a solution must come to x* to count.
_IK_ITERATIONS = 100


_IK_TOLERANCE_M = 0.005


def target_feasibility(cfg: CampaignConfig, tools: _Tools, ep: Episode) -> dict[str, Any]:
    """Does episode ``ep``'s target have a configuration the controller could rest in?

    Damped-least-squares IK for x* from q₀, the home pose and ``cfg.feasibility_seeds`` seeded
    uniform configurations (the episode's own stream, ``SeedSequence([seed, index, 1])``),
    ``_IK_ITERATIONS`` steps each, kept C1's ε inside the joint limits. A solution within
    ``_IK_TOLERANCE_M`` of x* is *admissible* when its exact self distance is > 0, the SCA
    model's barrier Γ(q) − margin ≥ 0 (when the campaign loaded it), its manipulability ≥ C4's
    floor, every link is ≥ C3's ε (ExternalCollisionConfig.eps) clear of every sphere and (with
    the floor on) ≥ the floor constraint's margin above the floor (exact geometry).

    Returns ``{"feasible": True | False | None, "method", "seeds", "solutions", "admissible",
    "rejected": {reason: count}}``: True when an admissible solution was found; False when none
    was (no proof: a sampling search — but an ``inside_body`` target is infeasible by
    construction); None when not checked (``feasibility_seeds`` = 0).
    """
    from boundary_learn.control import ControllerConfig, FloorConfig, manipulability

    if cfg.feasibility_seeds == 0:
        return {"feasible": None, "method": "not checked (feasibility_seeds = 0)"}
    robot, dyn, gt, sc = tools.robot, tools.dyn, tools.gt, ep.scenario
    cc = ControllerConfig()
    eps_jl = cc.constraint_config("joint_limits").eps
    eps_eca = cc.constraint_config("external_collision").eps
    lo = np.asarray(robot.lower, dtype=float) + eps_jl
    hi = np.asarray(robot.upper, dtype=float) - eps_jl
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, ep.index, 1]))
    seeds = [np.asarray(sc.q0, dtype=float), tools.profile.home_q(robot),
             *rng.uniform(lo, hi, size=(cfg.feasibility_seeds, robot.n_joints))]
    x_star = np.asarray(sc.x_star, dtype=float)
    eps_sca = max(float(getattr(tools.sca, "margin", 0.0)), 0.0) if tools.sca else 0.0
    floor_need = FloorConfig().margin if cfg.floor_constraint else 0.0
    rejected = {"unreached": 0, "mi": 0, "floor": 0, "self": 0, "sca": 0, "sphere": 0}
    solutions = 0
    for q in seeds:
        q = np.clip(q, lo, hi)
        for _ in range(_IK_ITERATIONS):
            e = x_star - dyn.frame_position(q)
            if float(np.linalg.norm(e)) < 1e-4:
                break
            J = dyn.frame_jacobian(q)[:3]
            q = np.clip(q + J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(3), e), lo, hi)
        if float(np.linalg.norm(x_star - dyn.frame_position(q))) > _IK_TOLERANCE_M:
            rejected["unreached"] += 1
            continue
        solutions += 1
        box = tools.profile.table_box()
        if manipulability(dyn.frame_jacobian(q)[:3]) < sc.sa_floor:
            rejected["mi"] += 1
        elif float(gt.floor_clearance(q, tools.profile.floor_z()).min(initial=np.inf)) \
                < floor_need or (box is not None and cfg.floor_constraint and float(
                    gt.table_clearance(q, box).min(initial=np.inf)) < floor_need):
            rejected["floor"] += 1
        elif float(gt.self_distance(q)[0]) <= 0:
            rejected["self"] += 1
        elif tools.sca is not None and float(
                np.asarray(tools.sca.value(q)).reshape(-1)[0]) - eps_sca < 0:
            rejected["sca"] += 1
        elif sc.obstacles and float(gt.obstacle_clearance(q, sc.obstacles).min()) < eps_eca:
            rejected["sphere"] += 1
        else:
            return {"feasible": True, "method": _FEASIBILITY_METHOD, "seeds": len(seeds),
                    "solutions": solutions, "admissible": 1, "rejected": rejected,
                    "q_rad": q.tolist()}
    return {"feasible": False, "method": _FEASIBILITY_METHOD, "seeds": len(seeds),
            "solutions": solutions, "admissible": 0, "rejected": rejected}


_FEASIBILITY_METHOD = ("damped-least-squares IK from q0, home and seeded uniform starts; "
                       "exact self distance, SCA safe set, MI floor, sphere clearance ≥ ε_ECA, "
                       "floor margin")


def episode_variant(config: CampaignConfig, index: int) -> PlantVariant:
    """Episode ``index``'s plant variant: the config's (or, with ``draw_plant``, one drawn
    within its bounds from ``SeedSequence([seed, index, 2])``), with the sensor noise and
    jitter seeded by ``SeedSequence([seed, index, 1])`` (both independent of the episode's
    start, target, spheres and pushes, so a campaign with and without a variant draws the
    same episodes)."""
    v = config.variant
    noise_seed = int(np.random.SeedSequence([config.seed, index, 1]).generate_state(1)[0])
    if config.draw_plant:
        rng = np.random.default_rng(np.random.SeedSequence([config.seed, index, 2]))
        d = abs(v.mass_scale - 1.0)
        v = dataclasses.replace(v, payload_kg=float(rng.uniform(0.0, v.payload_kg)),
                                mass_scale=float(rng.uniform(1.0 - d, 1.0 + d)))
    return dataclasses.replace(v, noise_seed=noise_seed)
