"""Exact-geometry checks of a simulated trajectory (never the learned models).

* self distance: signed minimum distance (m) over the SRDF-allowed link pairs, GJK/EPA on the
  convex collision meshes (:class:`~boundary_learn.sampling.labeler.SelfCollisionLabeler`);
* obstacle clearance: per JSDF body (links 0–7, hand with fingers) and sphere (c, r),
  sdf_body(T⁻¹c) − r (m), with the exact mesh SDF;
* joint-limit margins min(q − q⁻, q⁺ − q) (rad);
* floor clearance: per link that a joint moves, the height of its lowest collision-mesh vertex
  above the floor (m; the lowest point of a triangle mesh over a plane is one of its vertices,
  so this is exact for the mesh), with the URDF tree's FK — not the controller's Pinocchio
  model, nor the hull vertices its ``floor`` rows use;
* table clearance: per moving link, the signed distance (m) of its convex collision pieces to
  an axis-aligned box (GJK/EPA, like the self distance).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from boundary_learn.robot.model import RobotModel

__all__ = ["GroundTruth"]


class GroundTruth:
    """Batched exact checks for one robot (geometry built once)."""

    def __init__(self, robot: RobotModel) -> None:
        from boundary_learn.sampling.jsdf import body_geometry
        from boundary_learn.sampling.labeler import SelfCollisionLabeler

        self.robot = robot
        self.labeler = SelfCollisionLabeler(robot, "convex")
        self.bodies = body_geometry(robot)
        self.body_names = [b.name for b in self.bodies]
        root = robot.tree.link_names[0]
        #: collision links some joint moves (not rigidly attached to the base): the links the
        #: floor and table checks consider (the base stands on the floor by construction)
        self.floor_links = [ln for ln in robot.collision_links
                            if robot.rigid_body_of(ln) != root]
        self._floor_vertices = [np.asarray(robot.geometry[ln].mesh.vertices, dtype=float)
                                for ln in self.floor_links]
        self._table_shapes: list[list[Any]] | None = None
        self._varies: np.ndarray | None = None

    def self_distance(self, Q: np.ndarray) -> np.ndarray:
        """(B,) signed minimum self distance (m); negative = penetration."""
        return np.asarray(self.labeler.min_distance(np.atleast_2d(Q)), dtype=float)

    def obstacle_clearance(self, Q: np.ndarray,
                           obstacles: Sequence[tuple[Any, float]]) -> np.ndarray:
        """(B, K, L) clearance (m) of body l to the surface of sphere k; negative = inside."""
        Q = np.atleast_2d(Q)
        B, K, L = Q.shape[0], len(obstacles), len(self.bodies)
        out = np.zeros((B, K, L))
        if K == 0:
            return out
        T = self.robot.fk(Q, self.body_names)  # (B, L, 4, 4)
        T = T.reshape(B, L, 4, 4)
        for k, (c, r) in enumerate(obstacles):
            cc = np.asarray(c, dtype=float)
            for li, body in enumerate(self.bodies):
                R, t = T[:, li, :3, :3], T[:, li, :3, 3]
                p = np.einsum("bji,bj->bi", R, cc[None, :] - t)  # Rᵀ(c − t)
                out[:, k, li] = body.sdf(p) - float(r)
        return out

    def floor_clearance(self, Q: np.ndarray, floor_z: float = 0.0) -> np.ndarray:
        """(B, L) height (m) of the lowest mesh vertex of each of :attr:`floor_links` above
        the floor at height ``floor_z``; negative = below it."""
        Q = np.atleast_2d(Q)
        L = len(self.floor_links)
        out = np.empty((Q.shape[0], L))
        if L == 0:
            return out
        T = self.robot.fk(Q, self.floor_links).reshape(Q.shape[0], L, 4, 4)
        for li, V in enumerate(self._floor_vertices):
            z = T[:, li, 2, :3] @ V.T + T[:, li, 2, 3:4]  # (B, vertices)
            out[:, li] = z.min(axis=1) - float(floor_z)
        return out

    @property
    def floor_height_varies(self) -> np.ndarray:
        """(L,) bool per :attr:`floor_links`: whether the link's lowest point changes height
        with q (measured on 64 seeded configurations in the joint limits; a first link turning
        about the vertical axis does not, so it can never come closer to the floor)."""
        if self._varies is None:
            rng = np.random.default_rng(np.random.SeedSequence([0, 64]))
            lo, hi = np.asarray(self.robot.lower), np.asarray(self.robot.upper)
            c = self.floor_clearance(rng.uniform(lo, hi, (64, lo.size)))
            self._varies = (c.max(axis=0) - c.min(axis=0)) > 1e-6 if c.size else \
                np.zeros(0, dtype=bool)
        return self._varies

    def table_clearance(self, Q: np.ndarray, box: tuple[Any, Any]) -> np.ndarray:
        """(B, L) signed distance (m) of each of :attr:`floor_links`' convex collision pieces
        to the box ``(min corner, max corner)``; negative = inside it."""
        import fcl

        from boundary_learn.geometry.fcl_shapes import fcl_convex

        Q = np.atleast_2d(Q)
        lo, hi = (np.asarray(c, dtype=float) for c in box)
        L = len(self.floor_links)
        if self._table_shapes is None:
            self._table_shapes = [[fcl_convex(p) for p in self.robot.geometry[ln].pieces]
                                  for ln in self.floor_links]
        table = fcl.CollisionObject(fcl.Box(*(hi - lo)), fcl.Transform(0.5 * (lo + hi)))
        req = fcl.DistanceRequest(enable_signed_distance=True)
        out = np.empty((Q.shape[0], L))
        T = self.robot.fk(Q, self.floor_links).reshape(Q.shape[0], L, 4, 4)
        for b in range(Q.shape[0]):
            for li, shapes in enumerate(self._table_shapes):
                tf = fcl.Transform(T[b, li, :3, :3], T[b, li, :3, 3])
                out[b, li] = min(fcl.distance(fcl.CollisionObject(sh, tf), table, req,
                                              fcl.DistanceResult()) for sh in shapes)
        return out

    def joint_margins(self, Q: np.ndarray) -> np.ndarray:
        """(B, n) margin to the nearest joint limit (rad); negative = violated."""
        Q = np.atleast_2d(Q)
        lo = np.asarray(self.robot.lower, dtype=float)
        hi = np.asarray(self.robot.upper, dtype=float)
        return np.minimum(Q - lo, hi - Q)
