"""Exact-geometry checks of a simulated trajectory (never the learned models).

* self distance: signed minimum distance (m) over the SRDF-allowed link pairs, GJK/EPA on the
  convex collision meshes (:class:`~boundary_learn.sampling.labeler.SelfCollisionLabeler`);
* obstacle clearance: per JSDF body (links 0–7, hand with fingers) and sphere (c, r),
  sdf_body(T⁻¹c) − r (m), with the exact mesh SDF;
* joint-limit margins min(q − q⁻, q⁺ − q) (rad).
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

    def joint_margins(self, Q: np.ndarray) -> np.ndarray:
        """(B, n) margin to the nearest joint limit (rad); negative = violated."""
        Q = np.atleast_2d(Q)
        lo = np.asarray(self.robot.lower, dtype=float)
        hi = np.asarray(self.robot.upper, dtype=float)
        return np.minimum(Q - lo, hi - Q)
