"""The same robot in Pinocchio (+ coal): an independent implementation for cross-checks and the
rigid-body dynamics of the controller.

:func:`build_pinocchio` loads the URDF with Pinocchio, locks the same joints as the
:class:`~boundary_learn.robot.RobotModel` (reduced model, e.g. Panda fingers closed), loads the
collision geometry with coal and keeps only the allowed pairs (the SRDF's ``disable_collisions``
removed). ``convex=True`` replaces every mesh by its convex hull (GJK/EPA, signed distances).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from boundary_learn.robot.model import RobotModel


@dataclass
class PinocchioRobot:
    """Pinocchio model, data and collision geometry of a robot.

    Attributes:
        model, data: reduced kinematic/dynamic model (q order equals ``RobotModel.joint_names``).
        geom_model, geom_data: collision geometry with the allowed pairs only.
        pair_links: (link_a, link_b) of each collision pair, in ``geom_model`` pair order.
    """

    model: Any
    data: Any
    geom_model: Any
    geom_data: Any
    pair_links: list[tuple[str, str]]


def build_pinocchio(robot: RobotModel, *, convex: bool = False) -> PinocchioRobot:
    import coal
    import pinocchio as pin

    urdf = str(robot.urdf_path)
    pkg_dirs = [str(robot.urdf_path.parent)]
    try:
        from boundary_learn.robot.assets import example_robot_data_root

        pkg_dirs.append(str(example_robot_data_root().parent))
    except Exception:  # pragma: no cover
        pass
    full = pin.buildModelFromUrdf(urdf)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gfull = pin.buildGeomFromUrdf(full, urdf, pin.GeometryType.COLLISION, pkg_dirs)
    lock_ids = []
    qref = pin.neutral(full)
    for name, val in robot.spec.locked_joints.items():
        if full.existJointName(name):
            jid = full.getJointId(name)
            lock_ids.append(jid)
            qref[full.joints[jid].idx_q] = val
    if lock_ids:
        model, gmodel = pin.buildReducedModel(full, gfull, lock_ids, qref)
    else:
        model, gmodel = full, gfull
    names = [model.names[i] for i in range(1, model.njoints)]
    if names != list(robot.joint_names):
        raise RuntimeError(f"Pinocchio joint order {names} != {list(robot.joint_names)}")
    if convex:
        for go in gmodel.geometryObjects:
            g = go.geometry
            if isinstance(g, coal.BVHModelBase):
                g.buildConvexRepresentation(False)
                go.geometry = g.convex
    link_of = []
    for go in gmodel.geometryObjects:
        link_of.append(model.frames[go.parentFrame].name)
    allowed = set(robot.allowed_pairs)
    for i in range(len(link_of)):
        for j in range(i + 1, len(link_of)):
            a, b = sorted((link_of[i], link_of[j]))
            if a != b and (a, b) in allowed:
                gmodel.addCollisionPair(pin.CollisionPair(i, j))
    pair_links = []
    for cp in gmodel.collisionPairs:
        a, b = sorted((link_of[cp.first], link_of[cp.second]))
        pair_links.append((a, b))
    return PinocchioRobot(model, model.createData(), gmodel, pin.GeometryData(gmodel), pair_links)


def pinocchio_collided(pr: PinocchioRobot, q: np.ndarray) -> np.ndarray:
    """(B,) any allowed pair in contact, with coal (one configuration at a time)."""
    import pinocchio as pin

    out = np.zeros(len(q), dtype=bool)
    for k, qk in enumerate(np.asarray(q, dtype=np.float64)):
        out[k] = pin.computeCollisions(pr.model, pr.data, pr.geom_model, pr.geom_data, qk, True)
    return out


def pinocchio_min_distance(pr: PinocchioRobot, q: np.ndarray) -> np.ndarray:
    """(B,) minimum signed distance (m) over allowed pairs, with coal (convex model)."""
    import pinocchio as pin

    out = np.empty(len(q))
    for k, qk in enumerate(np.asarray(q, dtype=np.float64)):
        pin.computeDistances(pr.model, pr.data, pr.geom_model, pr.geom_data, qk)
        out[k] = min(r.min_distance for r in pr.geom_data.distanceResults)
    return out


def pinocchio_collided_parallel(pr: PinocchioRobot, q: np.ndarray, threads: int = 2) -> np.ndarray:
    """(B,) collision labels with ``computeCollisionsInParallel`` over a GeometryPool."""
    import pinocchio as pin

    pool = pin.GeometryPool(pr.model, pr.geom_model, threads)
    res = pin.computeCollisionsInParallel(
        threads, pool, np.ascontiguousarray(np.asarray(q, dtype=np.float64).T), True
    )
    return np.asarray(res, dtype=bool)
