"""The workspace floor (and an optional table box) under every link: hard ECBF rows.

A real arm stands on a mounting plane, often on a table; nothing else in the controller stops a
link from going through it (issue 20: in 3 of 30 campaign episodes the end effector went down to
z = −0.21 m). The barrier is built from the robot's own collision meshes, so it works for any
arm profile:

* every collision link is attached to the Pinocchio joint that carries it; links carried by the
  same joint (a hand, its fingers and the last link) form one rigid **body**, whose points are
  the vertices of the convex hull of its collision meshes' hulls, in that joint's frame. The
  lowest point of a body over a plane is always one of these vertices, so the floor rows see the
  exact lowest point of the collision geometry (not a sphere or capsule approximation);
* bodies carried by no joint (the base) are left out; so are, for the floor, bodies whose lowest
  point cannot change height (a first link turning about the vertical axis): measured on 64
  seeded configurations when the barrier is built;
* per body and step, the ``points_per_link`` lowest vertices (floor) — or those nearest the
  table box — each get one row, so the row count is fixed and the next vertex to become the
  lowest one is constrained before it is.

Rows (p a vertex's world position, J_p its 3×n point Jacobian, p̈|_{q̈=0} its classical
acceleration at zero joint acceleration, all from one Pinocchio
``computeJointJacobiansTimeVariation`` pass):

    floor:  h = p_z − z_floor − ε,            ∇h = J_p[2],         q̇ᵀ∇²h q̇ = p̈_z|_{q̈=0};
    table:  h = d_box(p) − ε,                 ∇h = uᵀJ_p,          q̇ᵀ∇²h q̇ = u·p̈ + ṗᵀ∇²d ṗ,

with d_box the signed distance of p to the axis-aligned box (u = ∇d, the unit vector from the
box's nearest point; ∇²d = (P − uuᵀ)/d outside, P the projection onto the axes along which p
lies outside the box's slab: 0 over a face, the line metric over an edge, the point metric over
a corner). The floor rows are exact for the collision geometry; the table rows are exact for a
link vertex against a box face, and over-estimate the clearance where a link's *edge* passes a
box edge (at most by the hull's edge length; the simulation's truth is exact).

p̈ of a point p of a body with world-frame spatial velocity (v_O, ω) and spatial acceleration
(a_O, α) = J̇q̇ at q̈ = 0 (Pinocchio's world-frame Jacobian and its time variation):
v_p = v_O + ω × p, p̈ = a_O + α × p + ω × v_p.

Like C1 these rows are hard (never relaxed at level 0; at fallback level 1 with the
controller's ``hard_relax_weight``). The margin ε keeps a centimetre for model error and the
discrete-time step. The floor height and the table come from the robot's profile
(``[workspace] floor_z``, ``table_min``/``table_max``; :func:`workspace_config_fields`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from boundary_learn.control.constraints.base import Barrier, BarrierValue
from boundary_learn.control.constraints.registry import (
    ConstraintConfig,
    ConstraintConfigError,
    ConstraintContext,
    param,
    register_constraint,
)
from boundary_learn.control.kinematics import skew
from boundary_learn.control.state import RobotState

if TYPE_CHECKING:
    from boundary_learn.robot.model import RobotModel

__all__ = ["FloorBarrier", "FloorConfig", "body_points", "merge_floor_config",
           "workspace_config_fields"]

#: Seeded configurations on which a body's lowest point is checked to move vertically.
_VARIABILITY_SAMPLES = 64


@dataclass(frozen=True)
class FloorConfig(ConstraintConfig):
    """Every link above the floor (the mounting plane) and outside an optional table box
    (hard): h = p_z − z − ε per body's lowest hull vertices, h = d_box(p) − ε for the table."""

    z: float = param(0.0, "m", "height of the floor (the profile's [workspace] floor_z)")
    margin: float = param(0.01, "m", "clearance ε kept above the floor and off the table",
                          "nonnegative")
    k1: float = param(100.0, "s⁻²", "ECBF gain on h", "positive")
    k2: float = param(20.0, "s⁻¹", "ECBF gain on ḣ", "positive")
    points_per_link: int = param(2, "1", "rows per body and surface: its lowest hull vertices",
                                 "positive")
    table_min: tuple[float, float, float] | None = param(
        None, "m", "min corner (x, y, z) of a table box (None: no table)", "any")
    table_max: tuple[float, float, float] | None = param(
        None, "m", "max corner (x, y, z) of the table box", "any")

    def __post_init__(self) -> None:
        super().__post_init__()
        if int(self.points_per_link) != self.points_per_link:
            raise ConstraintConfigError(f"FloorConfig.points_per_link must be an integer, got "
                                        f"{self.points_per_link!r}")
        if (self.table_min is None) != (self.table_max is None):
            raise ConstraintConfigError("FloorConfig: give both table_min and table_max (m) or "
                                        "neither")
        if self.table_min is not None and self.table_max is not None:
            lo = np.asarray(self.table_min, dtype=float)
            hi = np.asarray(self.table_max, dtype=float)
            if lo.shape != (3,) or hi.shape != (3,) or not (
                    np.isfinite(lo).all() and np.isfinite(hi).all() and np.all(lo < hi)):
                raise ConstraintConfigError(
                    f"FloorConfig: the table box needs finite corners (x, y, z) with table_min < "
                    f"table_max, got {self.table_min!r}, {self.table_max!r}")


def workspace_config_fields(profile: Any) -> dict[str, Any]:
    """:class:`FloorConfig` fields from a robot profile's ``[workspace]`` table (the floor
    height and the table box)."""
    box = profile.table_box()
    return {"z": profile.floor_z(), "table_min": None if box is None else box[0],
            "table_max": None if box is None else box[1]}


@dataclass(frozen=True)
class _Body:
    """One rigid body of collision geometry: the Pinocchio joint carrying it, its collision
    links, its hull vertices in the joint's frame (m)."""

    joint: int
    links: tuple[str, ...]
    vertices: np.ndarray


def _hull_vertices(points: np.ndarray) -> np.ndarray:
    """The vertices of the convex hull of ``points`` (the points themselves when qhull fails,
    e.g. for a flat set)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        return np.asarray(points[ConvexHull(points).vertices], dtype=np.float64)
    except (QhullError, ValueError):
        return np.unique(np.asarray(points, dtype=np.float64), axis=0)


def body_points(robot: RobotModel, model: Any) -> list[_Body]:
    """The rigid bodies of ``robot``'s collision geometry that a joint moves, with their hull
    vertices in the frame of the Pinocchio joint (of ``model``) that carries them."""
    by_joint: dict[int, tuple[list[str], list[np.ndarray]]] = {}
    for ln in robot.collision_links:
        if not model.existFrame(ln):
            raise ConstraintConfigError(f"constraint 'floor': link {ln!r} is not a frame of the "
                                        "Pinocchio model")
        f = model.frames[model.getFrameId(ln)]
        j = int(f.parentJoint)
        if j == 0:  # carried by no joint: the base
            continue
        verts = np.vstack([np.asarray(p.vertices, dtype=np.float64)
                           for p in robot.geometry[ln].convex_pieces])
        R, t = np.asarray(f.placement.rotation), np.asarray(f.placement.translation)
        names, pts = by_joint.setdefault(j, ([], []))
        names.append(ln)
        pts.append(verts @ R.T + t)
    return [_Body(j, tuple(names), _hull_vertices(np.vstack(pts)))
            for j, (names, pts) in sorted(by_joint.items())]


@register_constraint("floor", FloorConfig)
class FloorBarrier(Barrier):
    """Keep every body's collision geometry ε above the floor and ε outside the table (hard).

    Args:
        robot: the :class:`~boundary_learn.robot.model.RobotModel` (collision meshes, joint
            order; its Pinocchio model is built here, as the controller's is).
        z: floor height (m, base frame).
        margin: ε (m).
        k1, k2: ECBF gains (s⁻², s⁻¹).
        points_per_link: rows per body and surface (its lowest / nearest hull vertices).
        table: ((x, y, z) min, (x, y, z) max) of a table box (m), or None.
    """

    def __init__(
        self,
        robot: RobotModel,
        *,
        z: float = 0.0,
        margin: float = 0.01,
        k1: float = 100.0,
        k2: float = 20.0,
        points_per_link: int = 2,
        table: tuple[Sequence[float], Sequence[float]] | None = None,
        name: str = "floor",
    ) -> None:
        super().__init__(name, k1, k2, soft=False)
        import pinocchio as pin

        from boundary_learn.robot.pinocchio_model import build_pinocchio

        pr = build_pinocchio(robot)
        self._pin = pin
        self.model = pr.model
        self.data = pr.model.createData()
        self.z = float(z)
        self.margin = float(margin)
        bodies = body_points(robot, self.model)
        if not bodies:
            raise ConstraintConfigError(f"constraint 'floor': no collision link of "
                                        f"{robot.name} is moved by a joint")
        nv = int(self.model.nv)
        # support mask: velocity columns of the joints that move each body
        mask = np.zeros((len(bodies), nv))
        for b, body in enumerate(bodies):
            for jid in self.model.supports[body.joint]:
                if jid > 0:
                    jm = self.model.joints[jid]
                    mask[b, jm.idx_v: jm.idx_v + jm.nv] = 1.0
        self._mimic = pr.mimic
        self._P = pr.mimic.P if pr.mimic is not None else None  # model velocity = P q̇
        self._cfg = None if pr.config.identity else pr.config
        self.bodies = bodies
        self._joints = [bd.joint for bd in bodies]
        self._mask = mask
        counts = [bd.vertices.shape[0] for bd in bodies]
        self._V = np.vstack([bd.vertices for bd in bodies])  # (N, 3) in joint frames
        self._body_of = np.repeat(np.arange(len(bodies)), counts)  # (N,)
        # per body, its homogeneous vertices padded to the largest count (B, max count, 4);
        # the padding's score is +inf (self._inf), so it is never selected
        n_max = max(counts)
        self._Vpad = np.zeros((len(bodies), n_max, 4))
        self._Vpad[..., 3] = 1.0
        self._inf = np.full((len(bodies), n_max), np.inf)
        for b, bd in enumerate(bodies):
            self._Vpad[b, : counts[b], :3] = bd.vertices
            self._inf[b, : counts[b]] = 0.0
        self._k = int(min(points_per_link, min(counts)))
        # floor rows only for bodies whose lowest point can change height
        rng = np.random.default_rng(0)
        lows = np.array([self._lowest(qs) for qs in
                         robot.sample_uniform(rng, _VARIABILITY_SAMPLES)])  # (S, B)
        self._floor_bodies = np.flatnonzero(np.ptp(lows, axis=0) > 1e-6)
        fb = self._floor_bodies
        self._Vpad_f = np.ascontiguousarray(self._Vpad[fb])  # (F, max count, 4)
        self._inf_f = self._inf[fb]
        self._g_f = np.repeat(fb, self._k)  # body of each floor row
        self._mask_f = self._mask[self._g_f]  # (F·k, nv)
        self._rows_f = np.arange(len(fb))[:, None]
        self._arange_f = np.arange(len(fb))
        # without a table only the floor bodies' poses are read: their joints, and each floor
        # row's index into that (F, 4, 4) stack
        self._joints_f = [self._joints[b] for b in fb.tolist()]
        self._g_local = np.repeat(np.arange(len(fb)), self._k)
        self._C = np.zeros((len(self._g_f), 6))  # per floor row: [0, 0, 1, p_y, −p_x, 0]
        self._C[:, 2] = 1.0
        self._offset = self.z + self.margin
        self._oMi = self.data.oMi
        self._zbuf = np.empty((len(fb), self._Vpad.shape[1], 1))
        self._cols = np.empty((len(fb), self._k), dtype=np.intp)
        self.table: tuple[np.ndarray, np.ndarray] | None = None
        if table is not None:
            lo, hi = (np.asarray(c, dtype=np.float64) for c in table)
            self.table = (lo, hi)
        rows: list[str] = []
        for fb_i in self._floor_bodies.tolist():
            rows += [f"floor:{bodies[fb_i].links[0]}:{i}" for i in range(self._k)]
        if self.table is not None:
            for bd in bodies:
                rows += [f"table:{bd.links[0]}:{i}" for i in range(self._k)]
        self._rows = tuple(rows)

    @classmethod
    def from_config(cls, config: FloorConfig, ctx: ConstraintContext) -> FloorBarrier:
        """The rows on the context's robot model (its collision meshes)."""
        robot = ctx.require("floor", "robot", "the robot model (its collision meshes)")
        table = None
        if config.table_min is not None and config.table_max is not None:
            table = (tuple(config.table_min), tuple(config.table_max))
        return cls(robot, z=config.z, margin=config.margin, k1=config.k1, k2=config.k2,
                   points_per_link=int(config.points_per_link), table=table)

    @property
    def row_names(self) -> tuple[str, ...]:
        return self._rows

    # ------------------------------------------------------------------ kinematics
    def _model_q(self, q: np.ndarray) -> np.ndarray:
        qm = q if self._mimic is None else self._mimic.q(q)
        return qm if self._cfg is None else self._cfg.to_pinocchio(qm)

    def _poses(self) -> np.ndarray:
        """(B, 4, 4) world poses of the joints carrying the bodies (after a kinematics pass)."""
        d = self.data
        return np.array([d.oMi[j].homogeneous for j in self._joints])

    def _heights(self, T: np.ndarray, bodies: np.ndarray) -> np.ndarray:
        """(len(bodies), max count) heights (m) of the bodies' hull vertices (+inf padding)."""
        # homogeneous vertices, padded per body: one batched mat-vec with each pose's z row
        return (self._Vpad[bodies] @ T[bodies, 2, :, None])[..., 0] + self._inf[bodies]

    def _lowest(self, q: np.ndarray) -> np.ndarray:
        """(B,) height of each body's lowest vertex at q (m)."""
        self._pin.forwardKinematics(self.model, self.data, self._model_q(np.asarray(q, float)))
        return self._heights(self._poses(), np.arange(len(self.bodies))).min(axis=1)

    def points(self, q: np.ndarray) -> np.ndarray:
        """(N, 3) world positions of every body's hull vertices at q (m)."""
        self._pin.forwardKinematics(self.model, self.data, self._model_q(np.asarray(q, float)))
        T = self._poses()[self._body_of]
        return np.einsum("nij,nj->ni", T[:, :3, :3], self._V) + T[:, :3, 3]

    def _select(self, score: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(rows, k) column indices of the ``k`` smallest entries of each row of ``score``
        (``score`` is overwritten; ``out``: an (rows, k) integer buffer for the result)."""
        k = self._k
        n_rows, n_cols = score.shape
        if k >= n_cols:
            return np.broadcast_to(np.arange(k), (n_rows, k))
        if k > 2:
            return np.argpartition(score, k - 1, axis=1)[:, :k]
        cols = np.empty((n_rows, k), dtype=np.intp) if out is None else out
        rows = np.arange(n_rows)
        first = score.argmin(axis=1)  # k ≤ 2: one or two argmins beat a partition
        cols[:, 0] = first
        if k == 2:
            score[rows, first] = np.inf
            cols[:, 1] = score.argmin(axis=1)
        return cols

    def evaluate(self, state: RobotState) -> BarrierValue:
        d = self.data
        q, dq = state.q, state.dq
        vm = dq if self._P is None else self._P @ dq
        self._pin.computeJointJacobiansTimeVariation(self.model, d, self._model_q(q), vm)
        oMi = self._oMi
        table = self.table is not None
        if table:  # (B, 4, 4) poses of every body's joint (the table rows see all bodies)
            T = np.array([oMi[j].homogeneous for j in self._joints])
            Tf, g = T[self._floor_bodies], self._g_f
        else:  # (F, 4, 4) poses of the floor bodies' joints only
            T = Tf = np.array([oMi[j].homogeneous for j in self._joints_f])
            g = self._g_local
        J, dJ = d.J, d.dJ  # (6, nv) world-frame spatial Jacobian and its time variation
        mask, C = self._mask_f, self._C
        # floor: the k lowest hull vertices of each body (heights: one batched mat-vec)
        z = np.matmul(self._Vpad_f, Tf[:, 2, :, None], out=self._zbuf)[..., 0]
        z += self._inf_f
        if self._k == 2 and z.shape[1] > 2:  # _select's two argmins, inline
            cols = self._cols
            first = z.argmin(axis=1)
            cols[:, 0] = first
            z[self._arange_f, first] = np.inf
            cols[:, 1] = z.argmin(axis=1)
        else:
            cols = self._select(z, self._cols)
        v = self._Vpad_f[self._rows_f, cols].reshape(-1, 4)  # (m, 4), joint frame
        p = np.einsum("mij,mj->mi", T[g, :3], v)  # (m, 3) world
        # with C = [0, 0, 1, p_y, −p_x, 0] per point: the z row of J_p = J_v + ω × p is C·J
        # (the support joints' columns only: mask)
        C[:, 3] = p[:, 1]
        np.negative(p[:, 0], out=C[:, 4])
        grad = C @ J
        grad *= mask
        mv = mask * vm
        tw = mv @ np.concatenate((J, dJ)).T  # (m, 12): v_O, ω and a_O, α (q̈ = 0) per point
        # three "base + l·r − l'·r'" columns at once, from one gather of [tw | p] (m, 15):
        # (a_O + α × p)_z = a_z + α_x p_y − α_y p_x and v_p = v_O + ω × p (y, then x):
        # v_y + ω_z p_x − ω_x p_z, v_x + ω_y p_z − ω_z p_y (same operations, same order)
        o = np.concatenate((tw, p), axis=1).take(_CURV_IDX, axis=1)  # (m, 5, 3)
        s = o[:, 0] + o[:, 1] * o[:, 2] - o[:, 3] * o[:, 4]  # [(a + α × p)_z, v_py, v_px]
        wv = tw[:, 3:5] * s[:, 1:3]  # [ω_x v_py, ω_y v_px]
        curv = s[:, 0] + (wv[:, 0] - wv[:, 1])  # + (ω × v_p)_z
        h = p[:, 2] - self._offset
        if table:
            ht, gt, ct = self._table_rows(T, J, vm, dJ)
            h, grad, curv = (np.concatenate((h, ht)), np.concatenate((grad, gt)),
                             np.concatenate((curv, ct)))
        if self._P is not None:
            grad = grad @ self._P
        return BarrierValue(h, grad, curv)

    def _table_rows(self, T: np.ndarray, J: np.ndarray, vm: np.ndarray, dJ: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The table box rows: the k hull vertices of each body nearest the box."""
        assert self.table is not None
        lo, hi = self.table
        allb = np.arange(len(self.bodies))
        world = self._Vpad @ np.swapaxes(T[:, :3, :], 1, 2)  # (B, max count, 3)
        sd = _box_signed_distance(world.reshape(-1, 3), lo, hi).reshape(world.shape[:2])
        cols = self._select(sd + self._inf)
        g = np.repeat(allb, self._k)
        p = world[allb[:, None], cols].reshape(-1, 3)
        mask = self._mask[g]
        mv = mask * vm
        vo_w = mv @ J.T
        ao_al = mv @ dJ.T
        JG = mask[:, None, :] * J[None]  # (m, 6, nv)
        Jp = JG[:, :3] - skew(p) @ JG[:, 3:]  # (m, 3, nv): v_p = v_O + ω × p
        w = vo_w[:, 3:]
        vp = vo_w[:, :3] + _cross(w, p)
        ap = ao_al[:, :3] + _cross(ao_al[:, 3:], p) + _cross(w, vp)
        u, dist, hess = _box_distance_terms(p, lo, hi)
        grad = np.einsum("ma,man->mn", u, Jp)
        curv = np.einsum("ma,ma->m", u, ap) + np.einsum("ma,mab,mb->m", vp, hess, vp)
        return dist - self.margin, grad, curv


#: columns of [tw (12: v_O, ω, a_O, α) | p (3)] for the floor curvature: base, l, r, l', r' of
#: [(a_O + α × p)_z, (v_p)_y, (v_p)_x] = base + l·r − l'·r'
_CURV_IDX = np.array([[8, 1, 0], [9, 5, 4], [13, 12, 14], [10, 3, 5], [12, 14, 13]])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a × b of (m, 3) arrays (without ``np.cross``'s per-call overhead)."""
    return a[:, _C1] * b[:, _C2] - a[:, _C2] * b[:, _C1]


_C1 = np.array([1, 2, 0])
_C2 = np.array([2, 0, 1])


def _box_signed_distance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(N,) signed distance (m) of points (N, 3) to the box [lo, hi]: > 0 outside."""
    out = np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=1)
    inside = np.minimum(p - lo, hi - p).min(axis=1)
    return np.where(out > 0.0, out, -np.maximum(inside, 0.0))


def _box_distance_terms(p: np.ndarray, lo: np.ndarray, hi: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For points (m, 3): ∇d (m, 3), d (m,) and ∇²d (m, 3, 3) of the signed box distance."""
    c = np.clip(p, lo, hi)
    r = p - c
    dist = np.linalg.norm(r, axis=1)
    out = dist > 1e-12
    u = np.zeros_like(p)
    hess = np.zeros((p.shape[0], 3, 3))
    if out.any():
        uo = r[out] / dist[out, None]
        u[out] = uo
        axes = (np.abs(r[out]) > 0.0).astype(float)
        hess[out] = (axes[:, :, None] * np.eye(3)[None] - uo[:, :, None] * uo[:, None, :]) \
            / dist[out, None, None]
    if (~out).any():  # inside (or on) the box: the nearest face's outward normal
        pi = p[~out]
        gaps = np.concatenate((pi - lo, hi - pi), axis=1)  # (k, 6): to the −x…−z, +x…+z faces
        face = np.argmin(gaps, axis=1)
        ui = np.zeros_like(pi)
        ui[np.arange(pi.shape[0]), face % 3] = np.where(face < 3, -1.0, 1.0)
        u[~out] = ui
        dist = dist.copy()
        dist[~out] = -gaps[np.arange(pi.shape[0]), face]
    return u, dist, hess


def merge_floor_config(profile: Any, given: Mapping[str, Any] | ConstraintConfig | None
                       ) -> Mapping[str, Any] | ConstraintConfig:
    """The ``floor`` constraint's config for ``profile``: ``given`` when it is a
    :class:`FloorConfig`, else the profile's workspace (:func:`workspace_config_fields`)
    updated with ``given``'s fields."""
    if isinstance(given, ConstraintConfig):
        return given
    return {**workspace_config_fields(profile), **dict(given or {})}
