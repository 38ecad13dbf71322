"""Exact self-collision labels with python-fcl over the URDF collision geometry.

Two geometry modes:

* ``"mesh"`` — one FCL BVH (OBBRSS) per link over the URDF collision meshes: a configuration is
  collided when any allowed pair's triangles intersect. This is the reference labelling.
* ``"convex"`` — the convex hull of every URDF ``<collision>`` element (GJK/EPA). Also gives the
  **signed** minimum distance over the allowed pairs (metres; negative = penetration depth).
  For the Panda's effectively convex meshes the two modes agree on > 99.9 % of pair labels.

Speed comes from (1) one batched numpy FK per batch, (2) an OBB separating-axis pre-filter (and a
distance lower bound, for branch-and-bound over pairs) so FCL only sees pairs that can touch,
(3) FCL objects built once and only re-posed, and (4) worker processes (see
:mod:`boundary_learn.sampling.parallel`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import fcl
import numpy as np

from boundary_learn.geometry.fcl_shapes import fcl_bvh, fcl_convex
from boundary_learn.robot.model import RobotModel
from boundary_learn.sampling.bounding import LinkBounds, obb_distance_lower_bound, obb_overlap

Geometry = Literal["mesh", "convex"]


class SelfCollisionLabeler:
    """Self-collision labels and signed distances for batches of configurations.

    Args:
        robot: the robot model.
        geometry: ``"mesh"`` (BVH) or ``"convex"`` (hulls, signed distances).
        pairs: link pairs to check (default: ``robot.allowed_pairs``).
        prefilter: use the OBB pre-filter (turn off only to measure what it buys).
    """

    def __init__(
        self,
        robot: RobotModel,
        geometry: Geometry = "mesh",
        pairs: Sequence[tuple[str, str]] | None = None,
        prefilter: bool = True,
    ) -> None:
        if geometry not in ("mesh", "convex"):
            raise ValueError(f"geometry must be 'mesh' or 'convex', got {geometry!r}")
        self.robot = robot
        self.geometry: Geometry = geometry
        self.prefilter = prefilter
        self.links = robot.collision_links
        li = {n: i for i, n in enumerate(self.links)}
        self.pairs = list(robot.allowed_pairs if pairs is None else pairs)
        self.ia = np.array([li[a] for a, _ in self.pairs], dtype=np.int64)
        self.ib = np.array([li[b] for _, b in self.pairs], dtype=np.int64)
        self._link_idx = [robot.tree.link_index(n) for n in self.links]
        geoms = [robot.geometry[n] for n in self.links]
        self.bounds = LinkBounds.from_meshes([g.mesh for g in geoms])
        # FCL objects: one list of pieces per link (a single BVH in mesh mode).
        self._objs: list[list[fcl.CollisionObject]] = []
        for g in geoms:
            if geometry == "mesh":
                self._objs.append([fcl.CollisionObject(fcl_bvh(g.mesh))])
            else:
                self._objs.append([fcl.CollisionObject(fcl_convex(p)) for p in g.pieces])
        # convex mode: where two hulls touch or overlap the meshes may still be apart (the hull
        # of a non-convex link fills its concavities: the UR10's forearm around the wrist), so
        # the signed distance of such a pair is checked on the meshes and, when they do not
        # touch, is their exact (positive) mesh distance. The sign of the distance then equals
        # the mesh collision label for every pair (a hull contains its mesh: hulls apart ⇒
        # meshes apart); the hull depth is kept where the meshes do intersect.
        # (built on first use: a BVH of a detailed mesh takes a while, most links never need it)
        self._mesh_objs: dict[int, fcl.CollisionObject] = {}
        self._mesh_check = geometry == "convex"
        self._poses_now: dict[int, np.ndarray] = {}
        self._creq = fcl.CollisionRequest()
        self._dreq = fcl.DistanceRequest(enable_signed_distance=True)
        self.stats = {"configs": 0, "pair_checks": 0, "fcl_calls": 0}

    # ------------------------------------------------------------------ helpers
    def poses(self, q: np.ndarray) -> np.ndarray:
        """(B, L, 4, 4) world poses of the collision links."""
        return self.robot.tree.forward(self.robot.check_q(q), self._link_idx)

    def _pose(self, link: int, tf: np.ndarray) -> None:
        t = fcl.Transform(tf[:3, :3], tf[:3, 3])
        for o in self._objs[link]:
            o.setTransform(t)
        if self._mesh_check:
            self._poses_now[link] = tf

    def _mesh_obj(self, link: int) -> fcl.CollisionObject:
        if link not in self._mesh_objs:
            self._mesh_objs[link] = fcl.CollisionObject(
                fcl_bvh(self.robot.geometry[self.links[link]].mesh))
        return self._mesh_objs[link]

    def _collide_pair(self, a: int, b: int) -> bool:
        for oa in self._objs[a]:
            for ob in self._objs[b]:
                self.stats["fcl_calls"] += 1
                if fcl.collide(oa, ob, self._creq, fcl.CollisionResult()) > 0:
                    return True
        return False

    def _distance_pair(self, a: int, b: int) -> float:
        best = np.inf
        for oa in self._objs[a]:
            for ob in self._objs[b]:
                self.stats["fcl_calls"] += 1
                d = fcl.distance(oa, ob, self._dreq, fcl.DistanceResult())
                best = min(best, d)
        if best <= 0 and self._mesh_check:
            ma, mb = self._mesh_obj(a), self._mesh_obj(b)
            ta, tb = self._poses_now[a], self._poses_now[b]
            ma.setTransform(fcl.Transform(ta[:3, :3], ta[:3, 3]))
            mb.setTransform(fcl.Transform(tb[:3, :3], tb[:3, 3]))
            self.stats["fcl_calls"] += 1
            if fcl.collide(ma, mb, self._creq, fcl.CollisionResult()) == 0:
                self.stats["fcl_calls"] += 1
                best = float(fcl.distance(ma, mb, fcl.DistanceRequest(), fcl.DistanceResult()))
                best = max(best, 1e-9)  # apart: positive, however close
        return float(best)

    # ------------------------------------------------------------------ public API
    def collided_pairs(self, q: np.ndarray) -> np.ndarray:
        """(B, P) bool: which allowed pairs are in contact."""
        poses = self.poses(q)
        b = poses.shape[0]
        cand = (
            obb_overlap(self.bounds, poses, self.ia, self.ib)
            if self.prefilter
            else np.ones((b, len(self.pairs)), dtype=bool)
        )
        out = np.zeros_like(cand)
        for k in range(b):
            ps = np.flatnonzero(cand[k])
            if ps.size == 0:
                continue
            posed: set[int] = set()
            for p in ps:
                a, c = int(self.ia[p]), int(self.ib[p])
                for li in (a, c):
                    if li not in posed:
                        self._pose(li, poses[k, li])
                        posed.add(li)
                out[k, p] = self._collide_pair(a, c)
        self.stats["configs"] += b
        self.stats["pair_checks"] += int(cand.sum())
        return out

    def collided(self, q: np.ndarray) -> np.ndarray:
        """(B,) bool: True where any allowed pair is in contact (stops at the first one)."""
        poses = self.poses(q)
        b = poses.shape[0]
        if self.prefilter:
            cand = obb_overlap(self.bounds, poses, self.ia, self.ib)
        else:
            cand = np.ones((b, len(self.pairs)), dtype=bool)
        out = np.zeros(b, dtype=bool)
        for k in np.flatnonzero(cand.any(axis=1)):
            posed: set[int] = set()
            for p in np.flatnonzero(cand[k]):
                a, c = int(self.ia[p]), int(self.ib[p])
                for li in (a, c):
                    if li not in posed:
                        self._pose(li, poses[k, li])
                        posed.add(li)
                self.stats["pair_checks"] += 1
                if self._collide_pair(a, c):
                    out[k] = True
                    break
        self.stats["configs"] += b
        return out

    def min_distance(self, q: np.ndarray, *, return_pair: bool = False) -> Any:
        """(B,) signed minimum distance (m) over the allowed pairs; negative = penetration.

        Convex mode only (BVH meshes give no penetration depth). Branch and bound: pairs are
        visited in order of their OBB/sphere lower bound and the search stops as soon as the
        next bound exceeds the best exact distance found. With ``return_pair`` also returns the
        (B,) index into ``self.pairs`` of the closest pair.
        """
        if self.geometry != "convex":
            raise ValueError("signed distances need geometry='convex' (GJK/EPA on convex hulls)")
        poses = self.poses(q)
        b = poses.shape[0]
        if self.prefilter:
            lb = obb_distance_lower_bound(self.bounds, poses, self.ia, self.ib)
        else:
            lb = np.full((b, len(self.pairs)), -np.inf)
        order = np.argsort(lb, axis=1)
        out = np.empty(b)
        arg = np.empty(b, dtype=np.int64)
        for k in range(b):
            best, best_p = np.inf, -1
            posed: set[int] = set()
            for p in order[k]:
                if lb[k, p] >= best:
                    break
                a, c = int(self.ia[p]), int(self.ib[p])
                for li in (a, c):
                    if li not in posed:
                        self._pose(li, poses[k, li])
                        posed.add(li)
                self.stats["pair_checks"] += 1
                d = self._distance_pair(a, c)
                if d < best:
                    best, best_p = d, int(p)
            out[k], arg[k] = best, best_p
        self.stats["configs"] += b
        return (out, arg) if return_pair else out

    def pair_distance(self, q: np.ndarray, pair: int = 0) -> np.ndarray:
        """(B,) signed distance (m) of the one pair ``self.pairs[pair]`` (convex mode; the mesh
        distance where the hulls touch but the meshes are apart, as in :meth:`pair_distances`).
        Only that pair's two links are posed: the fast path for one pair in many
        configurations (:mod:`boundary_learn.robot.never_pairs`)."""
        if self.geometry != "convex":
            raise ValueError("signed distances need geometry='convex'")
        a, c = int(self.ia[pair]), int(self.ib[pair])
        qb = self.robot.check_q(q)
        poses = self.robot.tree.forward(qb, [self._link_idx[a], self._link_idx[c]])
        out = np.empty(poses.shape[0])
        for k in range(poses.shape[0]):
            self._pose(a, poses[k, 0])
            self._pose(c, poses[k, 1])
            out[k] = self._distance_pair(a, c)
        self.stats["configs"] += poses.shape[0]
        self.stats["pair_checks"] += poses.shape[0]
        return out

    def pair_distances(self, q: np.ndarray) -> np.ndarray:
        """(B, P) signed distance of every allowed pair (convex mode; no pruning)."""
        if self.geometry != "convex":
            raise ValueError("signed distances need geometry='convex'")
        poses = self.poses(q)
        out = np.empty((poses.shape[0], len(self.pairs)))
        for k in range(poses.shape[0]):
            for li in range(len(self.links)):
                self._pose(li, poses[k, li])
            for p in range(len(self.pairs)):
                out[k, p] = self._distance_pair(int(self.ia[p]), int(self.ib[p]))
        return out
