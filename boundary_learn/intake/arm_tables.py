"""Arm intake: the tables ``robot init`` writes into a new arm's profile, measured on the arm
(a home pose, the campaign's geometry, the workspace floor), seeded and deterministic.

Above :mod:`boundary_learn.robot` and :mod:`boundary_learn.sampling` (exact labels); the
campaign measures the same tables for an arm given by its URDF alone.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from boundary_learn.errors import RobotModelError
from boundary_learn.robot.model import RobotModel

__all__ = ["campaign_table", "choose_home", "workspace_table"]


def choose_home(robot: RobotModel, *, n_samples: int = 2048, seed: int = 0,
                joint_margin: float = 0.1, min_self_distance_m: float = 0.05,
                min_height_m: float = 0.1) -> tuple[np.ndarray, dict[str, float]]:
    """A home pose for an arm that has none: the most manipulable of ``n_samples`` seeded uniform
    configurations that are collision-free with margin.

    Candidates lie ``joint_margin``·range inside the joint limits (continuous joints: [−π, π]),
    are free of self-collision (meshes, python-fcl) with a convex-hull self distance ≥
    min(``min_self_distance_m``, the median distance of the collision-free candidates; no
    distance condition when every hull distance is ≤ 0, e.g. hulls of neighbouring links that
    always overlap), and put the end effector at least ``min_height_m`` above the base origin;
    the 256 most manipulable are checked. The score is the position
    manipulability MI = √det(J Jᵀ) (m³) of the end effector, J the 3×n position Jacobian by
    central differences of the numpy FK (step 1e-6 rad). The middle of the joint range — the
    default when no home is given — is often a singular, stretched pose (Kinova: MI ≈ 1e-14).

    Returns (q (n,), facts: ``mi_m3``, ``self_distance_m``, ``ee_height_m``, ``candidates``).
    Raises :class:`RobotModelError` when no sample qualifies.
    """
    from boundary_learn.sampling.labeler import SelfCollisionLabeler

    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(robot.lower), robot.lower, -math.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, math.pi)
    span = hi - lo
    q = lo + joint_margin * span + rng.random((n_samples, robot.n_joints)) * (
        (1 - 2 * joint_margin) * span)
    ee = [robot.tree.link_index(robot.end_effector)]

    def pos(qq: np.ndarray) -> np.ndarray:
        return np.asarray(robot.tree.forward(qq, ee)[:, 0, :3, 3])

    x = pos(q)
    keep = x[:, 2] >= min_height_m
    h = 1e-6
    J = np.empty((n_samples, 3, robot.n_joints))
    for j in range(robot.n_joints):
        dq = np.zeros(robot.n_joints)
        dq[j] = h
        J[:, :, j] = (pos(q + dq) - pos(q - dq)) / (2 * h)
    mi = np.sqrt(np.maximum(np.linalg.det(J @ np.swapaxes(J, 1, 2)), 0.0))
    order = [int(i) for i in np.argsort(-mi) if keep[i]]
    if robot.allowed_pairs and order:
        # exact distances of the candidates, most manipulable first; the margin is capped by
        # the median distance of the collision-free ones (an arm whose neighbouring links are
        # always a few mm apart cannot have 5 cm anywhere)
        lab = SelfCollisionLabeler(robot, "convex")
        top = order[:256]
        hit = SelfCollisionLabeler(robot, "mesh").collided(q[top])
        d = lab.min_distance(q[top])
        free = d[(d > 0) & ~hit]
        need = min(min_self_distance_m, float(np.median(free))) if free.size else -np.inf
        for c, dd, bad in zip(top, d, hit, strict=True):
            if not bad and dd >= need:
                return q[c], {"mi_m3": float(mi[c]), "self_distance_m": float(dd),
                              "ee_height_m": float(x[c, 2]), "candidates": float(n_samples)}
    elif order:
        i = order[0]
        return q[i], {"mi_m3": float(mi[i]), "self_distance_m": math.inf,
                      "ee_height_m": float(x[i, 2]), "candidates": float(n_samples)}
    raise RobotModelError(
        f"no collision-free home pose found among {n_samples} samples of {robot.name} (self "
        f"distance >= {min_self_distance_m} m, end effector >= {min_height_m} m above the base); "
        "set `home = [...]` in the profile"
    )


def campaign_table(robot: RobotModel, home: np.ndarray, *, n_samples: int = 2048, seed: int = 0,
                   joint_margin_rad: float = 0.15) -> tuple[dict[str, Any], dict[str, float]]:
    """A ``[campaign]`` table for an arm, measured on its own samples (``robot init``).

    ``n_samples`` seeded uniform configurations ``joint_margin_rad`` inside the limits (the
    campaign's start region); of the collision-free ones (meshes) the position manipulability
    MI = √det(JJᵀ) of the end effector (central differences of the numpy FK) and the exact self
    distance. Then:

    * ``sa_floor`` (C4's ε_SA) = the 10th percentile of MI, ``start_mi_margin`` = half the gap to
      the median (starts need MI ≥ floor + margin: about 70 % of the free samples pass);
    * ``start_self_margin_m`` = min(3 cm, half the median self distance);
    * ``reach_m`` = the largest shoulder–end-effector distance (shoulder: the origin of the link
      the second joint moves, at ``home``), and from it the target region and sphere sizes:
      ``base_column_radius_m`` and ``min_target_z_m`` = min(0.1 m, 0.12·reach),
      ``start_sphere_margin_m`` = min(5 cm, 0.06·reach), ``sphere_radius_m`` = [min(5 cm,
      0.06·reach), min(12 cm, 0.14·reach)] (the Panda's values at its 0.85 m reach).

    Returns (table, facts: ``free_fraction``, ``mi_median_m3``, ``self_distance_median_m``).
    Raises :class:`RobotModelError` when no sample is collision-free.
    """
    from boundary_learn.sampling.labeler import SelfCollisionLabeler

    rng = np.random.default_rng([seed, 7])
    lo = np.where(np.isfinite(robot.lower), robot.lower, -math.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, math.pi)
    lo_s, hi_s = lo + joint_margin_rad, hi - joint_margin_rad
    lo_s, hi_s = np.where(lo_s < hi_s, lo_s, lo), np.where(lo_s < hi_s, hi_s, hi)
    q = lo_s + rng.random((n_samples, robot.n_joints)) * (hi_s - lo_s)
    free = ~SelfCollisionLabeler(robot, "mesh").collided(q) if robot.allowed_pairs else \
        np.ones(n_samples, dtype=bool)
    if not free.any():
        raise RobotModelError(f"{robot.name}: none of {n_samples} random configurations is free "
                              "of self-collision; check the SRDF / locked joints")
    qf = q[free]
    ee = [robot.tree.link_index(robot.end_effector)]

    def pos(qq: np.ndarray) -> np.ndarray:
        return np.asarray(robot.tree.forward(qq, ee)[:, 0, :3, 3])

    h = 1e-6
    J = np.empty((len(qf), 3, robot.n_joints))
    for j in range(robot.n_joints):
        dq = np.zeros(robot.n_joints)
        dq[j] = h
        J[:, :, j] = (pos(qf + dq) - pos(qf - dq)) / (2 * h)
    mi = np.sqrt(np.maximum(np.linalg.det(J @ np.swapaxes(J, 1, 2)), 0.0))
    sd = (SelfCollisionLabeler(robot, "convex").min_distance(qf[:512]) if robot.allowed_pairs
          else np.full(1, 0.1))
    tree = robot.tree
    link = tree.link_names[int(np.flatnonzero(np.asarray(tree.q_index) ==
                                              min(1, robot.n_joints - 1))[0])]
    shoulder = robot.fk(np.asarray(home, dtype=float), [link])[0][:3, 3]
    qa = robot.sample_uniform(np.random.default_rng(0), 2000)
    reach = float(np.linalg.norm(robot.fk(qa, [robot.end_effector])[:, 0, :3, 3] - shoulder,
                                 axis=1).max())

    def r3(x: float) -> float:
        return float(f"{x:.3g}")

    floor, med = float(np.quantile(mi, 0.1)), float(np.median(mi))
    table = {
        "reach_m": round(reach, 3),
        "base_column_radius_m": round(min(0.1, 0.12 * reach), 3),
        "min_target_z_m": round(min(0.1, 0.12 * reach), 3),
        "sa_floor": r3(floor),
        "start_mi_margin": r3(0.5 * (med - floor)),
        "start_self_margin_m": round(min(0.03, 0.5 * float(np.median(sd))), 4),
        "start_sphere_margin_m": round(min(0.05, 0.06 * reach), 3),
        "sphere_radius_m": [round(min(0.05, 0.06 * reach), 3), round(min(0.12, 0.14 * reach), 3)],
    }
    facts = {"free_fraction": float(free.mean()), "mi_median_m3": med,
             "self_distance_median_m": float(np.median(sd))}
    return table, facts


def workspace_table(robot: RobotModel, home: np.ndarray, *,
                    clearance_m: float = 0.05) -> tuple[dict[str, Any], dict[str, float]]:
    """A ``[workspace]`` table for an arm, from its own home pose (``robot init``).

    The floor defaults to the mounting plane z = 0 of the base frame. The profile's home is the
    arm's rest pose, so it must stand above the floor: when every link some joint moves has its
    lowest mesh vertex above z = 0 at ``home`` (a floor-mounted arm: the Panda, the UR arms),
    the table is empty (floor_z = 0). Otherwise the arm hangs below its base frame — a
    humanoid's shoulder-mounted arm, say — and z = 0 is no floor: ``floor_z`` is put
    ``clearance_m`` below the home pose's lowest point (set the real floor by hand when it is
    known).

    Returns (table, facts: ``home_lowest_point_m``, the lowest vertex of the moving links at
    ``home`` in m).
    """
    root = robot.tree.link_names[0]
    links = [ln for ln in robot.collision_links if robot.rigid_body_of(ln) != root]
    if not links:
        return {}, {"home_lowest_point_m": math.inf}
    T = robot.fk(np.asarray(home, dtype=float), links)
    low = math.inf
    for i, ln in enumerate(links):
        V = np.asarray(robot.geometry[ln].mesh.vertices, dtype=float)
        low = min(low, float((V @ T[i, 2, :3] + T[i, 2, 3]).min()))
    facts = {"home_lowest_point_m": low}
    if low >= 0.0:
        return {}, facts
    return {"floor_z": round(low - clearance_m, 3)}, facts
