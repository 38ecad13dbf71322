"""The same robot in Pinocchio (+ coal): an independent implementation for cross-checks and the
rigid-body dynamics of the controller.

:func:`build_pinocchio` loads the URDF with Pinocchio, locks the same joints as the
:class:`~boundary_learn.robot.RobotModel` (reduced model, e.g. Panda fingers closed), loads the
collision geometry with coal and keeps only the allowed pairs (the SRDF's ``disable_collisions``
removed). ``convex=True`` replaces every mesh by its convex hull (GJK/EPA, signed distances).

Continuous joints: Pinocchio represents a URDF ``continuous`` joint by the unit complex number
(cos θ, sin θ) (nq = 2, nv = 1; ``JointModelRUB*``), while q everywhere else in the toolkit holds
the angle θ (rad). :class:`ConfigurationMap` converts q (n = nv angles/positions) ↔ Pinocchio's
configuration (nq); velocities, accelerations and torques are nv-vectors in both.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from boundary_learn.errors import RobotModelError

if TYPE_CHECKING:
    from boundary_learn.robot.model import RobotModel


class ConfigurationMap:
    """q (nv,) ↔ Pinocchio configuration (nq,) for a model of 1-DoF joints.

    Revolute/prismatic joints copy their coordinate; continuous joints (nq = 2, nv = 1) map
    θ ↦ (cos θ, sin θ) and back by θ = atan2(sin, cos) ∈ (−π, π]. Other multi-coordinate joints
    (free-flyer, spherical, planar) are refused. Batched: q of shape (..., nv).

    Attributes:
        nq, nv: sizes of the two vectors.
        continuous: (nv,) bool, True for the continuous joints' velocity indices.
        identity: True when nq == nv (no continuous joint; both maps copy).
    """

    def __init__(self, model: Any) -> None:
        plain_q, plain_v, cont_q, cont_v = [], [], [], []
        for i in range(1, model.njoints):
            j = model.joints[i]
            if j.nq == j.nv == 0:  # a mimic joint: moves with its master, no coordinate
                continue
            if j.nq == j.nv == 1:
                plain_q.append(j.idx_q)
                plain_v.append(j.idx_v)
            elif j.nq == 2 and j.nv == 1:
                cont_q.append(j.idx_q)
                cont_v.append(j.idx_v)
            else:
                raise RobotModelError(
                    f"joint {model.names[i]!r} ({j.shortname()}, nq={j.nq}, nv={j.nv}) is not "
                    "supported: only revolute, prismatic and continuous joints are (lock it or "
                    "make it fixed in the URDF)"
                )
        self.nq, self.nv = int(model.nq), int(model.nv)
        self._pq, self._pv = np.array(plain_q, dtype=np.intp), np.array(plain_v, dtype=np.intp)
        self._cq, self._cv = np.array(cont_q, dtype=np.intp), np.array(cont_v, dtype=np.intp)
        self.continuous = np.zeros(self.nv, dtype=bool)
        self.continuous[self._cv] = True
        self.identity = not cont_q

    def to_pinocchio(self, q: Any) -> np.ndarray:
        """(..., nq) Pinocchio configuration of q (..., nv) (rad / m)."""
        q = np.asarray(q, dtype=np.float64)
        if self.identity:
            return q
        out = np.empty((*q.shape[:-1], self.nq))
        out[..., self._pq] = q[..., self._pv]
        th = q[..., self._cv]
        out[..., self._cq] = np.cos(th)
        out[..., self._cq + 1] = np.sin(th)
        return out

    def from_pinocchio(self, qp: Any) -> np.ndarray:
        """(..., nv) q of a Pinocchio configuration (..., nq); continuous angles in (−π, π]."""
        qp = np.asarray(qp, dtype=np.float64)
        if self.identity:
            return qp
        out = np.empty((*qp.shape[:-1], self.nv))
        out[..., self._pv] = qp[..., self._pq]
        out[..., self._cv] = np.arctan2(qp[..., self._cq + 1], qp[..., self._cq])
        return out

    def limits(self, model: Any, continuous_range: tuple[float, float] = (-np.pi, np.pi)
               ) -> tuple[np.ndarray, np.ndarray]:
        """(nv,) lower, upper position limits: the URDF's for revolute/prismatic joints,
        ``continuous_range`` (rad) for continuous ones (Pinocchio stores ±1.01 on cos/sin)."""
        lo = np.empty(self.nv)
        hi = np.empty(self.nv)
        lo[self._pv] = np.asarray(model.lowerPositionLimit)[self._pq]
        hi[self._pv] = np.asarray(model.upperPositionLimit)[self._pq]
        lo[self._cv], hi[self._cv] = continuous_range
        return lo, hi


def _mimic_joints(robot: RobotModel) -> dict[str, tuple[str, float, float]]:
    """URDF mimic joints of ``robot``: name → (master, multiplier, offset)."""
    tree = robot.tree
    out = {}
    for i in range(1, tree.n_links):
        if tree.mimic_index[i] >= 0:
            master = robot.joint_names[int(tree.mimic_index[i])]
            out[tree.joint_names[i]] = (master, float(tree.mimic_multiplier[i]),
                                        float(tree.offset[i]))
    # mimic joints of locked masters: the tree folded them into a constant offset
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(robot.urdf_path).getroot()
    except (ET.ParseError, OSError):  # pragma: no cover - the model was read from it
        return out
    for j in root.iter("joint"):
        mim = j.find("mimic")
        name = j.get("name", "")
        if mim is not None and name not in out and mim.get("joint") in robot.spec.locked_joints:
            out[name] = (str(mim.get("joint")), float(mim.get("multiplier", 1.0)),
                         float(mim.get("offset", 0.0)))
    return out


@dataclass(frozen=True)
class MimicMap:
    """q (n,) of the toolkit → the velocity-space coordinates (nv,) of a Pinocchio model that
    keeps mimic joints as joints of their own: v_model = P q̇, q_model = P q + b (a mimic joint
    = multiplier · master + offset). Exact for the coupled system: H = PᵀH_mP, nle = Pᵀnle_m,
    J = J_mP.

    Attributes:
        P: (nv, n) selection/coupling matrix. b: (nv,) offsets (rad / m).
    """

    P: np.ndarray
    b: np.ndarray

    @classmethod
    def of(cls, model: Any, joint_names: list[str],
           coupled: dict[str, tuple[str, float, float]]) -> MimicMap:
        k = {n: i for i, n in enumerate(joint_names)}
        P = np.zeros((int(model.nv), len(joint_names)))
        b = np.zeros(int(model.nv))
        for i in range(1, model.njoints):
            name, iv = model.names[i], model.joints[i].idx_v
            if name in k:
                P[iv, k[name]] = 1.0
            else:
                master, mult, off = coupled[name]
                P[iv, k[master]] = mult
                b[iv] = off
        return cls(P, b)

    def q(self, q: np.ndarray) -> np.ndarray:
        return np.asarray(q, dtype=np.float64) @ self.P.T + self.b

    def v(self, dq: np.ndarray) -> np.ndarray:
        return np.asarray(dq, dtype=np.float64) @ self.P.T


@dataclass
class PinocchioRobot:
    """Pinocchio model, data and collision geometry of a robot.

    Attributes:
        model, data: reduced kinematic/dynamic model (q order equals ``RobotModel.joint_names``).
        config: q ↔ Pinocchio configuration map (continuous joints: cos/sin).
        geom_model, geom_data: collision geometry with the allowed pairs only.
        pair_links: (link_a, link_b) of each collision pair, in ``geom_model`` pair order.
        mimic: None, or how q maps onto the model's coordinates when it keeps mimic joints that
            follow a moving master (``model.nv`` > len(q); :class:`MimicMap`).
    """

    model: Any
    data: Any
    geom_model: Any
    geom_data: Any
    pair_links: list[tuple[str, str]]
    config: ConfigurationMap
    mimic: MimicMap | None = None

    def pin_q(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio configurations (..., nq) of toolkit configurations q (..., n)."""
        q = np.asarray(q, dtype=np.float64)
        return self.config.to_pinocchio(self.mimic.q(q) if self.mimic is not None else q)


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
    # A URDF mimic joint is an independent joint in this model (Pinocchio's JointModelMimic is
    # not supported by computeAllTerms/ABA): one whose master is locked is locked with it at
    # multiplier·value + offset; one whose master moves stays, and ``mimic`` maps q onto it.
    full = pin.buildModelFromUrdf(urdf)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gfull = pin.buildGeomFromUrdf(full, urdf, pin.GeometryType.COLLISION, pkg_dirs)
    lock_ids = []
    qref = pin.neutral(full)
    locks = dict(robot.spec.locked_joints)
    follows = _mimic_joints(robot)
    for name, (master, mult, off) in follows.items():
        if master in locks:
            locks[name] = mult * float(locks[master]) + off
    for name, val in locks.items():
        if full.existJointName(name):
            jid = full.getJointId(name)
            lock_ids.append(jid)
            jnt = full.joints[jid]
            if jnt.nq == 2 and jnt.nv == 1:  # continuous: (cos, sin)
                qref[jnt.idx_q : jnt.idx_q + 2] = np.cos(val), np.sin(val)
            else:
                qref[jnt.idx_q] = val
    if lock_ids:
        model, gmodel = pin.buildReducedModel(full, gfull, lock_ids, qref)
    else:
        model, gmodel = full, gfull
    names = [model.names[i] for i in range(1, model.njoints)]
    coupled = {n: f for n, f in follows.items() if n in names}
    if [n for n in names if n not in coupled] != list(robot.joint_names):
        raise RuntimeError(f"Pinocchio joint order {names} != {list(robot.joint_names)}")
    mimic = MimicMap.of(model, list(robot.joint_names), coupled) if coupled else None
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
    return PinocchioRobot(model, model.createData(), gmodel, pin.GeometryData(gmodel), pair_links,
                          ConfigurationMap(model), mimic)


def pinocchio_collided(pr: PinocchioRobot, q: np.ndarray) -> np.ndarray:
    """(B,) any allowed pair in contact, with coal (one configuration at a time)."""
    import pinocchio as pin

    out = np.zeros(len(q), dtype=bool)
    for k, qk in enumerate(pr.pin_q(q)):
        out[k] = pin.computeCollisions(pr.model, pr.data, pr.geom_model, pr.geom_data, qk, True)
    return out


def pinocchio_min_distance(pr: PinocchioRobot, q: np.ndarray) -> np.ndarray:
    """(B,) minimum signed distance (m) over allowed pairs, with coal (convex model)."""
    import pinocchio as pin

    out = np.empty(len(q))
    for k, qk in enumerate(pr.pin_q(q)):
        pin.computeDistances(pr.model, pr.data, pr.geom_model, pr.geom_data, qk)
        out[k] = min(r.min_distance for r in pr.geom_data.distanceResults)
    return out


def pinocchio_collided_parallel(pr: PinocchioRobot, q: np.ndarray, threads: int = 2) -> np.ndarray:
    """(B,) collision labels with ``computeCollisionsInParallel`` over a GeometryPool."""
    import pinocchio as pin

    pool = pin.GeometryPool(pr.model, pr.geom_model, threads)
    res = pin.computeCollisionsInParallel(
        threads, pool,
        np.ascontiguousarray(pr.pin_q(q).T), True
    )
    return np.asarray(res, dtype=bool)
