"""Randomized safety campaign: many seeded episodes with every constraint on, checked against
exact geometry and the real arm's limits.

Each episode is a :class:`~boundary_learn.simulation.scenarios.Scenario` drawn from
``np.random.SeedSequence([campaign seed, episode index])`` alone, so any episode can be rerun
(:func:`make_episode`, :func:`run_episode`) without the rest of the campaign:

* **start** q₀: uniform inside the joint limits shrunk by ``start_joint_margin_rad``, kept when
  the exact self distance (GJK/EPA on the convex collision meshes) exceeds
  ``start_self_margin_m``, the manipulability exceeds the C4 floor by ``start_mi_margin`` and —
  with ``start_in_safe_set`` — the learned SCA's barrier is positive (an ECBF only promises
  invariance of its safe set from a state inside it);
* **target** x* of one of :data:`TARGET_KINDS`: ``inside_body`` (a point in the robot's base
  column: unreachable, the arm must hold at the self-collision boundary), ``behind_sphere``
  (beyond a sphere placed between the EE and the target) or ``workspace`` (anywhere reachable);
  the robot's geometry comes from its profile's ``[campaign]`` table (:class:`CampaignGeometry`);
* **spheres**: 0–2 (``behind_sphere``: at least one) of radius 5–12 cm, centred near the EE's
  straight path to x* so that they are in the way, each kept only if every body of the start
  pose is ``start_sphere_margin_m`` clear of it (exact mesh SDF);
* **pushes**: 1–3 world-frame forces of 5–30 N on the EE in random directions, all over by
  ``push_window_end_s`` (2.5 s) and before the last ``quiet_s`` seconds (so that "settled" can
  be judged); where pushes overlap, their sum is capped at the largest magnitude (the force on
  the EE never exceeds ``push_force_N[1]``).

Start poses also keep every link that can move down ``start_floor_margin_m`` above the profile's
floor (``[workspace] floor_z``) and off its table box (exact geometry), whether or not the
``floor`` constraint is on (``floor_constraint``, default on), so a campaign with and without
it draws the same episodes. Before an episode runs, :func:`target_feasibility` searches for a
configuration at its target that the controller could rest in (damped-least-squares IK from
seeded starts, each solution checked with exact geometry, the SCA model's safe set and the C4
floor): ``inside_body`` targets have none, ``behind_sphere`` targets often none; the
episode's ``target`` metrics and ``flags["target_feasible"]`` record the answer, and
``settled`` is split into ``reached_target`` and ``constrained_equilibrium`` (settled short
of x*, held by a constraint).

Every episode runs :func:`~boundary_learn.simulation.runner.simulate` (MuJoCo plant, the
R-CBF-QP at 1 kHz) with C1–C4 on. Its truth comes from exact geometry and per-step checks of the
real arm's limits (:class:`~boundary_learn.robot.limits.ArmLimits`) — the metrics that
``simulate()`` computes at every 1-ms step. An episode is one
:class:`~boundary_learn.simulation.spec.RunSpec` (the drawn scenario, the campaign's profile
object, the model files by path, the episode's plant variant, and ``constraints``: any
registered constraint added by name, a user's too — its module is imported in every worker
from ``plugins``).

Output folder::

    DIR/campaign.json              config, fingerprint, per-episode summary, aggregates
    DIR/models/                    copies of the model files the episodes used (sha256 in config)
    DIR/episode-NNNN/metrics.json  simulate()'s metrics + the episode's draw + violation flags
    DIR/episode-NNNN/log.npz       t, q, dq, x, tau, f_ext, self_distance, obstacle_clearance, …

An episode is finished when its ``metrics.json`` exists (written last, atomically, after an
atomic ``log.npz``); rerunning the same campaign skips finished episodes. Before anything in the
folder is written, :func:`check_campaign_folder` validates it: every episode's ``metrics.json``
(parses, complete, this episode's) and ``log.npz`` (opens, every member's CRC, its arrays) —
damaged episodes are named in one warning and re-run, finished ones kept — and
``campaign.json``: another configuration's is refused (:class:`CampaignMismatchError`) unless
``force=True``, which deletes the old run's files; a damaged or missing one is rebuilt from the
episodes (each records its campaign's fingerprint, ``campaign_fingerprint``) or, when they do
not record it, refused with what to do. ``campaign.json`` is rewritten only when the run is
complete, so a run that fails leaves it as it was.
"""

from __future__ import annotations

from boundary_learn.simulation.campaign.aggregate import (
    SUMMARY_KEYS,
    aggregate,
)
from boundary_learn.simulation.campaign.aggregate import _flags as _flags
from boundary_learn.simulation.campaign.config import (
    AGGREGATE_KEYS,
    TARGET_KINDS,
    CampaignConfig,
    CampaignMismatchError,
    Episode,
    code_sha256,
)
from boundary_learn.simulation.campaign.draw import (
    CampaignGeometry,
    episode_models,
    episode_variant,
    make_episode,
    target_feasibility,
)
from boundary_learn.simulation.campaign.draw import _tools as _tools
from boundary_learn.simulation.campaign.folder import (
    CampaignFolder,
    check_campaign_folder,
    episode_dir,
    read_episode,
)
from boundary_learn.simulation.campaign.run import (
    episode_spec,
    prepare_campaign,
    run_campaign,
    run_episode,
    usable_cpus,
)

__all__ = [
    "AGGREGATE_KEYS",
    "SUMMARY_KEYS",
    "TARGET_KINDS",
    "CampaignConfig",
    "CampaignFolder",
    "CampaignGeometry",
    "CampaignMismatchError",
    "Episode",
    "aggregate",
    "check_campaign_folder",
    "code_sha256",
    "episode_dir",
    "episode_models",
    "episode_spec",
    "episode_variant",
    "make_episode",
    "prepare_campaign",
    "read_episode",
    "run_campaign",
    "run_episode",
    "target_feasibility",
    "usable_cpus",
]
