"""Exact, batched signed distance from 3-D points to a static triangle mesh (numpy + scipy only).

Units are those of the vertices (metres throughout ``boundary_learn``). The sign convention is
**negative inside**, positive outside, zero on the surface.

Math
----
*Point-triangle distance.* The closest point of a triangle ``(a, b, c)`` to ``p`` is found with
the Voronoi-region tests of Ericson, *Real-Time Collision Detection* (2005), §5.1.5. With
``ab = b - a``, ``ac = c - a``, ``ap = p - a`` and the per-triangle constants ``bb = ab·ab``,
``cc = ac·ac``, ``bc = ab·ac``, everything follows from two dot products per (point, triangle)
pair, ``d1 = ab·ap`` and ``d2 = ac·ap``::

    d3 = d1 - bb  (= ab·bp)    d4 = d2 - bc  (= ac·bp)    d5 = d1 - bc  (= ab·cp)
    d6 = d2 - cc  (= ac·cp)    vc = d1·d4 - d3·d2    vb = d5·d2 - d1·d6    va = d3·d6 - d5·d4

    region (tested in this order)           closest point q
    vertex a   d1 ≤ 0 and d2 ≤ 0             a
    vertex b   d3 ≥ 0 and d4 ≤ d3            b
    edge ab    vc ≤ 0, d1 ≥ 0, d3 ≤ 0        a + (d1 / bb)·ab
    vertex c   d6 ≥ 0 and d5 ≤ d6            c
    edge ac    vb ≤ 0, d2 ≥ 0, d6 ≤ 0        a + (d2 / cc)·ac
    edge bc    va ≤ 0, d4 ≥ d3, d5 ≥ d6      b + ((d4 - d3) / |c - b|²)·(c - b)
    face       otherwise                     a + (vb·ab + vc·ac) / |ab × ac|²

The distance is the norm of the residual ``p - q`` (not an expanded quadratic form), so it is
accurate to rounding even for points on the surface. The mesh distance is the minimum over
triangles, found exactly with pruning:

1. *Upper bound.* The nearest surface sample (vertices and face centroids, ``scipy`` KD-tree) names
   a triangle; the exact distance to it is an upper bound ``d_up ≥ d``.
2. *Candidates.* A balanced binary AABB tree over the triangles is traversed breadth-first for all
   points at once (vectorised over ``(point, node)`` pairs); a node is dropped when its box is
   farther than ``d_up``. Triangles of surviving leaves are dropped when a lower bound on their
   distance exceeds ``d_up``: ``|h|`` with ``h = n·(p - a)`` the plane distance, then
   ``sqrt(h² + max(0, s_ab, s_bc, s_ca, ρ - r)²)`` with ``s_e`` the signed distances to the edge
   planes (containing an edge and ``n``) and ``ρ - r`` the in-plane distance to the triangle's
   enclosing circle. These bounds run in float32 with a rounding slack that keeps them
   conservative, so a possibly-nearest triangle is never dropped.
3. *Exact minimum* over the remaining candidates in float64, in two rounds: the candidate with
   the smallest bound first, then only those whose bound does not exceed that distance.

*Sign.* Angle-weighted pseudo-normals (Bærentzen & Aanæs, IEEE TVCG 11(3), 2005): with ``q`` the
closest point and ``n`` the pseudo-normal of the feature containing it (the face normal for a face
interior, the sum of the two adjacent face normals for an edge, the sum of incident face normals
weighted by their interior angle at the vertex for a vertex), ``p`` is inside iff
``(p - q)·n < 0``. This is exact for closed, consistently oriented, manifold meshes, convex or not,
including points whose closest point lies on an edge or vertex. The pseudo-normal of an edge or
vertex does not depend on which of its faces reported it, so ties between faces are harmless.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from boundary_learn.errors import RobotModelError

__all__ = ["MeshNotWatertightError", "MeshSDF", "signed_distance", "signed_distance_problem"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# Region codes of the closest-point kernel; also the column of the pseudo-normal table.
_FACE, _VA, _VB, _VC, _EAB, _EBC, _ECA = range(7)

# Tuning (measured on a 2-core Xeon with the Panda collision meshes, 200-300 triangles):
# most triangles per BVH leaf, first BVH level tested, points per vectorised chunk.
# 2048-point chunks keep most temporaries at 10^4-10^5 elements: large enough to amortise
# numpy's per-call cost, small enough to stay in L2 (about 3 MB working set per chunk).
_LEAF_SIZE = 4
_START_LEVEL = 3
_CHUNK = 2048
_BLOCK = 64 * _CHUNK  # points per KD-tree query (bounds its index/distance arrays)
_MAX_PAIRS = 1 << 17  # (point, triangle) pairs per exact-kernel call: <= ~50 MB of temporaries
_MAX_FRONTIER = 1 << 19  # (point, node) pairs in the traversal before a chunk is split

_EPS32 = 2.0**-24  # unit roundoff of float32
_HUGE = 1e18  # m; farther points skip the float32 pruning (its squares would overflow)


class MeshNotWatertightError(RobotModelError, ValueError):
    """A signed distance was requested for a mesh that is not closed and consistently oriented,
    so inside/outside is undefined. Use ``signed=False`` (unsigned) or repair the mesh."""


def _as_points(points: ArrayLike) -> tuple[FloatArray, bool]:
    """Validate ``points`` as a C-contiguous ``(N, 3)`` float64 array (or one ``(3,)`` point)."""
    p = np.asarray(points, dtype=np.float64)
    single = p.ndim == 1
    if single:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3) or (3,), got {np.shape(points)}")
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        raise ValueError(
            f"{int(bad.sum())} of {len(p)} point rows contain NaN or inf "
            f"(first bad row: {int(np.flatnonzero(bad)[0])})"
        )
    return np.ascontiguousarray(p), single


def _default_threads() -> int:
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - non-Linux
        n = os.cpu_count() or 1
    return max(1, min(2, n))


class MeshSDF:
    """Exact signed distance (metres) from points to one static triangle mesh. Negative inside.

    Parameters
    ----------
    vertices:
        ``(V, 3)`` float array, metres.
    faces:
        ``(T, 3)`` int array of vertex indices, counter-clockwise seen from outside. A closed mesh
        that is consistently oriented but inside-out (negative enclosed volume) is flipped
        automatically (``self.flipped`` is then True).
    signed:
        True (default): the mesh must be watertight - every edge shared by exactly two faces that
        traverse it in opposite directions - else :class:`MeshNotWatertightError`.
        False: any mesh (open, triangle soup) is accepted and ``|d|`` is returned.
    n_threads:
        Threads for large batches (numpy and the KD-tree release the GIL). Default 1: callers
        usually parallelise with processes already. ``None``: as many as the CPUs available to
        this process, at most 2 (gains are modest, as the Python-level overhead holds the GIL).

    Calling the object maps ``(N, 3)`` points to ``(N,)`` float64 distances (a ``(3,)`` point to a
    ``float``); :meth:`closest` also returns the closest surface points and their face indices.
    Results are exact up to float64 rounding: no sampling, no grid, no iteration tolerance.
    The object is read-only after construction and safe to share between threads.
    """

    def __init__(
        self,
        vertices: ArrayLike,
        faces: ArrayLike,
        *,
        signed: bool = True,
        n_threads: int | None = 1,
    ) -> None:
        v = np.asarray(vertices, dtype=np.float64)
        f_in = np.asarray(faces)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
            raise ValueError(f"vertices must have shape (V, 3) with V > 0, got {v.shape}")
        if not np.isfinite(v).all():
            n_bad = int((~np.isfinite(v).all(axis=1)).sum())
            raise ValueError(f"{n_bad} vertex rows contain NaN or inf")
        if f_in.ndim != 2 or f_in.shape[1] != 3 or len(f_in) == 0:
            raise ValueError(f"faces must have shape (T, 3) with T > 0, got {f_in.shape}")
        if not np.issubdtype(f_in.dtype, np.integer) and not np.array_equal(f_in, np.round(f_in)):
            raise ValueError("faces must contain integer vertex indices")
        f = f_in.astype(np.int64)
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(
                f"face indices must lie in [0, {len(v) - 1}], got [{f.min()}, {f.max()}]"
            )
        if n_threads is not None and n_threads < 1:
            raise ValueError(f"n_threads must be >= 1 or None, got {n_threads}")
        _check_degenerate(v, f)
        self.signed = bool(signed)
        self.flipped = False
        if self.signed:
            _check_watertight(f)
            if _signed_volume(v, f) < 0.0:
                f = np.ascontiguousarray(f[:, ::-1])
                self.flipped = True
        self.n_threads = _default_threads() if n_threads is None else int(n_threads)
        self.vertices: FloatArray = np.array(v, dtype=np.float64, order="C")  # own copies
        self.faces: IntArray = np.array(f, dtype=np.int64, order="C")
        self.vertices.setflags(write=False)
        self.faces.setflags(write=False)
        self._build_triangle_table()
        self._build_bvh()
        self._build_samples()
        if self.signed:
            self._build_pseudo_normals()

    @classmethod
    def from_trimesh(cls, mesh: Any, *, signed: bool = True, n_threads: int | None = 1) -> MeshSDF:
        """Build from a ``trimesh.Trimesh`` (its ``vertices`` and ``faces`` as they are)."""
        return cls(
            np.asarray(mesh.vertices), np.asarray(mesh.faces), signed=signed, n_threads=n_threads
        )

    def __repr__(self) -> str:
        kind = "signed" if self.signed else "unsigned"
        return f"MeshSDF({len(self.vertices)} vertices, {len(self.faces)} faces, {kind})"

    # ------------------------------------------------------------------ precomputation
    def _build_triangle_table(self) -> None:
        """Per-triangle constants of the Ericson kernel, one contiguous row per quantity."""
        v, f = self.vertices, self.faces
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        ab, ac, bcv = b - a, c - a, c - b
        bb = (ab * ab).sum(1)
        cc = (ac * ac).sum(1)
        bc = (ab * ac).sum(1)
        cross = np.cross(ab, ac)
        det = (cross * cross).sum(1)  # = bb·cc - bc², without the cancellation
        self._normals = cross / np.sqrt(det)[:, None]
        rows = [*a.T, *ab.T, *ac.T, bb, cc, bc, 1.0 / bb, 1.0 / cc, 1.0 / (bcv * bcv).sum(1)]
        rows.append(1.0 / det)
        self._tri = np.ascontiguousarray(np.stack(rows))  # (16, T)

    def _build_bvh(self) -> None:
        """Balanced binary AABB tree in heap layout (children of node ``i``: ``2i+1``, ``2i+2``).

        Median splits (by centroid, along the axis whose two halves have the smallest total box
        surface area); all leaves at depth ``self._depth``, each with at most ``_LEAF_SIZE``
        triangles, padded with empty slots to equal size so that the leaf -> triangle expansion is
        a reshape.
        """
        v, f = self.vertices, self.faces
        tri_v = v[f]  # (T, 3, 3)
        cen = tri_v.mean(axis=1)
        tri_lo, tri_hi = tri_v.min(axis=1), tri_v.max(axis=1)
        n_tri = len(f)
        depth = int(np.ceil(np.log2(n_tri / _LEAF_SIZE))) if n_tri > _LEAF_SIZE else 0
        groups = _median_split(cen, tri_lo, tri_hi, depth)
        leaf_size = max(len(g) for g in groups)
        n_leaves = len(groups)
        # (n_leaves, leaf_size) triangle ids; short leaves padded with -1 (an empty slot).
        leaf_tris = np.full((n_leaves, leaf_size), -1, dtype=np.int64)
        for i, g in enumerate(groups):
            leaf_tris[i, : len(g)] = g
        pad = leaf_tris < 0
        first_leaf = n_leaves - 1
        lo = np.empty((2 * n_leaves - 1, 3))
        hi = np.empty((2 * n_leaves - 1, 3))
        lo[first_leaf:] = np.stack([tri_lo[g].min(axis=0) for g in groups])
        hi[first_leaf:] = np.stack([tri_hi[g].max(axis=0) for g in groups])
        for i in range(first_leaf - 1, -1, -1):
            lo[i] = np.minimum(lo[2 * i + 1], lo[2 * i + 2])
            hi[i] = np.maximum(hi[2 * i + 1], hi[2 * i + 2])
        # float32 tables, boxes rounded outwards so each contains its float64 box.
        box = np.concatenate(
            [
                np.nextafter(lo.astype(np.float32), np.float32(-np.inf)),
                np.nextafter(hi.astype(np.float32), np.float32(np.inf)),
            ],
            axis=1,
        )
        # Boxes of both children of each internal node, (6, 2, n_internal); the long axis is the
        # inner one so numpy's broadcast loops run contiguously.
        internal = np.arange(first_leaf)
        kids = np.stack([2 * internal + 1, 2 * internal + 2])
        self._child_box = np.ascontiguousarray(np.moveaxis(box[kids], 2, 0))
        # Plane (unit normal, offset n·a) of each leaf slot, (4, leaf_size, n_leaves).
        n = self._normals
        off = (n * v[f[:, 0]]).sum(1)
        plane = np.stack([n[:, 0], n[:, 1], n[:, 2], off])[:, leaf_tris.T].astype(np.float32)
        plane[:3, pad.T] = 0.0  # empty slot: h = 0·p + inf = inf fails every finite threshold
        plane[3, pad.T] = -np.inf
        self._leaf_plane = np.ascontiguousarray(plane)
        # Outward in-plane edge normals m_e = (Q - P) × n / |.| and offsets m_e·P of the edges
        # ab, bc, ca: with h = n·p - n·a and s_e = m_e·p - m_e·P, the triangle lies in the prism
        # {h = 0, s_e ≤ 0}, so dist² ≥ h² + max(0, s_ab, s_bc, s_ca)² (exact in the face and edge
        # regions). Table (12, T) float32.
        corners = v[f]
        rows = _edge_planes(corners, n)
        self._edge_planes = np.ascontiguousarray(np.stack(rows).astype(np.float32))
        # Smallest enclosing circle of each triangle (circumcircle, or for an obtuse triangle the
        # circle on its longest edge): the in-plane distance to the triangle is at least the
        # distance to the circle. Table (7, T) float32: centre, radius (rounded up), unit normal.
        self._disc = np.ascontiguousarray(_enclosing_discs(corners, n))
        self._table_scale = float(
            max(np.abs(box).max(), np.abs(off).max(), np.abs(rows[3::4]).max())
        )
        self._depth = depth
        self._first_leaf = first_leaf
        self._leaf_size = leaf_size
        self._leaf_tris_flat = np.ascontiguousarray(np.where(pad, 0, leaf_tris).ravel())

    def _build_samples(self) -> None:
        """KD-tree of surface samples (used vertices and face centroids), each tagged with a face
        that contains it, for the upper bound ``d_up``."""
        v, f = self.vertices, self.faces
        owner = np.full(len(v), -1, dtype=np.int64)
        owner[f.ravel()] = np.repeat(np.arange(len(f)), 3)
        used = owner >= 0
        self._sample_owner = np.concatenate([owner[used], np.arange(len(f))])
        self._kdtree = cKDTree(np.concatenate([v[used], v[f].mean(axis=1)]))

    def _build_pseudo_normals(self) -> None:
        """Table ``(T, 7, 3)``: for each face and region code, the pseudo-normal of that feature."""
        v, f, n = self.vertices, self.faces, self._normals
        tri_v = v[f]
        e_next = tri_v[:, [1, 2, 0]] - tri_v  # corner k -> k+1
        e_prev = tri_v[:, [2, 0, 1]] - tri_v  # corner k -> k-1
        angle = np.arctan2(
            np.linalg.norm(np.cross(e_next, e_prev), axis=2), (e_next * e_prev).sum(2)
        )  # (T, 3) interior angles
        vn = np.zeros_like(v)
        np.add.at(vn, f.ravel(), (angle[:, :, None] * n[:, None, :]).reshape(-1, 3))
        # Edge k -> k+1 of face t is traversed k+1 -> k by exactly one other face (watertight).
        nv = len(v)
        src, dst = f.ravel(), f[:, [1, 2, 0]].ravel()
        key = src * nv + dst
        order = np.argsort(key)
        twin = order[np.searchsorted(key[order], dst * nv + src)]
        face_of = np.repeat(np.arange(len(f)), 3)
        en = (n[face_of] + n[face_of[twin]]).reshape(-1, 3, 3)  # edges ab, bc, ca
        table = np.empty((len(f), 7, 3))
        table[:, _FACE] = n
        table[:, _VA : _VC + 1] = vn[f]
        table[:, _EAB] = en[:, 0]
        table[:, _EBC] = en[:, 1]
        table[:, _ECA] = en[:, 2]
        self._pn_table = table

    # ------------------------------------------------------------------ kernels
    def _pair_kernel(
        self, x: FloatArray, y: FloatArray, z: FloatArray, tri: IntArray, *, full: bool
    ) -> tuple[FloatArray, tuple[FloatArray, FloatArray, IntArray] | None]:
        """Exact closest points of points ``(x, y, z)`` (each ``(M,)``) on triangles ``tri``.

        Returns ``dist²`` and, when ``full``, ``(residual p - q, closest point q, region code)``
        with the vectors as ``(3, M)`` (else ``None``). See the module docstring for the math.
        """
        t = self._tri
        ax, ay, az, abx, aby, abz, acx, acy, acz, bb, cc, bc, ibb, icc, ibc, idet = (
            np.take(t[k], tri) for k in range(16)
        )
        apx = x - ax
        apy = y - ay
        apz = z - az
        d1 = abx * apx + aby * apy + abz * apz
        d2 = acx * apx + acy * apy + acz * apz
        d3 = d1 - bb
        d4 = d2 - bc
        d5 = d1 - bc
        d6 = d2 - cc
        vc = d1 * d4 - d3 * d2
        vb = d5 * d2 - d1 * d6
        va = d3 * d6 - d5 * d4
        # Face interior first, then overwritten by the regions in reverse test order so that the
        # first matching region of Ericson's sequence wins.
        v = vb * idet
        w = vc * idet
        region = np.full(len(tri), _FACE, dtype=np.int64) if full else None
        d43 = d4 - d3
        s = d43 * ibc
        tests = (
            ((va <= 0) & (d43 >= 0) & (d5 >= d6), 1.0 - s, s, _EBC),
            ((vb <= 0) & (d2 >= 0) & (d6 <= 0), 0.0, d2 * icc, _ECA),
            ((d6 >= 0) & (d5 <= d6), 0.0, 1.0, _VC),
            ((vc <= 0) & (d1 >= 0) & (d3 <= 0), d1 * ibb, 0.0, _EAB),
            ((d3 >= 0) & (d4 <= d3), 1.0, 0.0, _VB),
            ((d1 <= 0) & (d2 <= 0), 0.0, 0.0, _VA),
        )
        for mask, v_r, w_r, code in tests:
            v = np.where(mask, v_r, v)
            w = np.where(mask, w_r, w)
            if region is not None:
                region[mask] = code
        rx = apx - v * abx - w * acx
        ry = apy - v * aby - w * acy
        rz = apz - v * abz - w * acz
        d2 = rx * rx + ry * ry + rz * rz
        if region is None:
            return d2, None
        q = np.stack([ax + v * abx + w * acx, ay + v * aby + w * acy, az + v * abz + w * acz])
        return d2, (np.stack([rx, ry, rz]), q, region)

    def _candidates(
        self, p32: NDArray[np.float32], thr: NDArray[np.float32]
    ) -> tuple[IntArray, IntArray, NDArray[np.float32]] | None:
        """(point, triangle) pairs whose lower bound is within ``thr`` (a squared distance per
        point), grouped by point in ascending order, and that squared lower bound; ``None`` if
        the pair list would exceed ``_MAX_FRONTIER`` (the caller then halves the chunk).

        Both children of every frontier ``(point, node)`` pair are tested against the squared
        point-box distance ``Σ_k max(lo_k - p_k, p_k - hi_k, 0)²``; triangles of surviving leaves
        against the plane bound ``h² = (n·p - n·a)²``, then against
        ``h² + max(0, s_ab, s_bc, s_ca, |w| - r)²`` (edge planes and enclosing circle, see
        ``_build_bvh``). All in float32; ``thr`` carries the rounding slack.
        """
        n = len(p32)
        px, py, pz = p32[:, 0], p32[:, 1], p32[:, 2]
        front = self._descend(px, py, pz, thr)
        if front is None:
            return None
        pts, nodes, too_many = front
        if n > 1 and (too_many or len(pts) * self._leaf_size > _MAX_FRONTIER):
            return None
        # Leaf slots, (leaf_size, M): plane bound.
        leaf = nodes - self._first_leaf
        lp = self._leaf_plane
        h = np.take(px, pts) * np.take(lp[0], leaf, axis=1)
        h += np.take(py, pts) * np.take(lp[1], leaf, axis=1)
        h += np.take(pz, pts) * np.take(lp[2], leaf, axis=1)
        h -= np.take(lp[3], leaf, axis=1)
        h2 = h * h
        m = len(pts)
        hit = np.flatnonzero((h2 <= np.take(thr, pts)).T)
        pair, slot = np.divmod(hit, self._leaf_size)
        tris = np.take(self._leaf_tris_flat, np.take(leaf, pair) * self._leaf_size + slot)
        pts = np.take(pts, pair)
        flat = slot * m + pair
        hs = np.take(h, flat)
        h2 = np.take(h2, flat)
        # Prism bound on the survivors (flat).
        x = np.take(px, pts)
        y = np.take(py, pts)
        z = np.take(pz, pts)
        out = self._prism_bound(x, y, z, tris, hs)
        np.maximum(out, 0.0, out=out)
        out *= out
        out += h2
        keep = np.flatnonzero(out <= np.take(thr, pts))
        return np.take(pts, keep), np.take(tris, keep), np.take(out, keep)

    def _descend(self, px: NDArray[np.float32], py: NDArray[np.float32],
                 pz: NDArray[np.float32], thr: NDArray[np.float32]
                 ) -> tuple[IntArray, IntArray, bool] | None:
        """The frontier (point, leaf node) pairs whose point-box bound is within ``thr``, from
        level ``_START_LEVEL`` down to the leaves, and whether the frontier grew too large (None
        when the start level alone would exceed ``_MAX_FRONTIER``)."""
        n = len(px)
        too_many = n > 1 and n * (1 << min(_START_LEVEL, self._depth)) > _MAX_FRONTIER
        if self._depth == 0:
            pts = np.arange(n)
            nodes = np.zeros(n, dtype=np.int64)
        else:
            level = min(_START_LEVEL, self._depth) - 1  # level of the first parents
            width = 1 << level
            if too_many:
                return None
            pts = np.repeat(np.arange(n), width)
            nodes = np.tile(np.arange(width - 1, 2 * width - 1), n)
            cb = self._child_box
            while True:
                x = np.take(px, pts)
                y = np.take(py, pts)
                z = np.take(pz, pts)
                dx = np.take(cb[0], nodes, axis=1) - x
                dy = np.take(cb[1], nodes, axis=1) - y
                dz = np.take(cb[2], nodes, axis=1) - z
                np.maximum(dx, x - np.take(cb[3], nodes, axis=1), out=dx)
                np.maximum(dy, y - np.take(cb[4], nodes, axis=1), out=dy)
                np.maximum(dz, z - np.take(cb[5], nodes, axis=1), out=dz)
                np.maximum(dx, 0.0, out=dx)
                np.maximum(dy, 0.0, out=dy)
                np.maximum(dz, 0.0, out=dz)
                dx *= dx
                dy *= dy
                dz *= dz
                dx += dy
                dx += dz
                # (2, M) mask, read transposed: hits come out sorted by frontier pair (= point).
                hit = np.flatnonzero((dx <= np.take(thr, pts)).T)
                parent = hit >> 1
                pts = np.take(pts, parent)
                nodes = 2 * np.take(nodes, parent) + 1 + (hit & 1)
                level += 1
                too_many = n > 1 and 2 * len(pts) > _MAX_FRONTIER
                if level == self._depth or too_many:
                    break
        return pts, nodes, too_many

    def _prism_bound(self, x: NDArray[np.float32], y: NDArray[np.float32],
                     z: NDArray[np.float32], tris: IntArray, hs: NDArray[np.float32]
                     ) -> NDArray[np.float32]:
        """max(s_ab, s_bc, s_ca, |w| − r) per (point, triangle) pair: the edge-plane offsets
        and the in-plane distance to the enclosing circle (``hs``: the signed plane offsets)."""
        ep = self._edge_planes
        out = None
        for k in range(0, 12, 4):
            s = np.take(ep[k], tris) * x
            s += np.take(ep[k + 1], tris) * y
            s += np.take(ep[k + 2], tris) * z
            s -= np.take(ep[k + 3], tris)
            out = s if out is None else np.maximum(out, s, out=out)
        assert out is not None
        # In-plane disc bound: |w| - r, w = (p - c) - h n the in-plane offset from the centre.
        dc = self._disc
        wx = x - np.take(dc[0], tris)
        wy = y - np.take(dc[1], tris)
        wz = z - np.take(dc[2], tris)
        wx -= hs * np.take(dc[4], tris)
        wy -= hs * np.take(dc[5], tris)
        wz -= hs * np.take(dc[6], tris)
        wx *= wx
        wy *= wy
        wz *= wz
        wx += wy
        wx += wz
        np.sqrt(wx, out=wx)
        wx -= np.take(dc[3], tris)
        np.maximum(out, wx, out=out)
        return out

    @staticmethod
    def _thresholds(d2: FloatArray, slack: FloatArray) -> NDArray[np.float32]:
        """float32 squared pruning thresholds ``(sqrt(d2) + slack)²``, rounded up (inf beyond the
        float32 range, where every bound then passes)."""
        with np.errstate(over="ignore"):
            return ((np.sqrt(d2) + slack) ** 2 * (1.0 + 1e-6)).astype(np.float32)

    @staticmethod
    def _first_argmin(values: NDArray[Any], pts: IntArray, starts: IntArray) -> IntArray:
        """Index of the first minimum of ``values`` within each run of equal ``pts``."""
        seg_min = np.minimum.reduceat(values, starts)
        hit = np.flatnonzero(values == np.repeat(seg_min, np.diff(np.r_[starts, len(pts)])))
        return hit[np.r_[True, pts[hit[1:]] != pts[hit[:-1]]]]

    def _closest_chunk(
        self, p: FloatArray, guess: IntArray
    ) -> tuple[FloatArray, FloatArray, IntArray]:
        """Distance (signed if ``self.signed``), closest point and face for one chunk of points;
        ``guess`` is a face per point (from the sample KD-tree) giving the upper bound.

        Two exact rounds after the pruning: first each point's candidate with the smallest lower
        bound (usually the answer), then only the candidates whose bound does not exceed the
        improved distance (mostly exact ties, e.g. the faces around a nearest vertex).

        The float32 lower bounds err by at most ``c·2⁻²⁴·(|p|∞ + S)`` with ``c < 40`` (``S``
        bounds the table entries; unit normals; three-term dot products), so widening every
        threshold by ``64·2⁻²⁴·(|p|∞ + S)`` never drops a triangle that could be nearest.
        """
        x = np.ascontiguousarray(p[:, 0])
        y = np.ascontiguousarray(p[:, 1])
        z = np.ascontiguousarray(p[:, 2])
        slack = (64.0 * _EPS32) * (np.abs(p).max(axis=1) + self._table_scale)
        best = guess.copy()
        best_d2 = self._pair_kernel(x, y, z, best, full=False)[0]
        with np.errstate(over="ignore", invalid="ignore"):  # float32 overflow beyond ~1e19 m
            cand = self._candidates(p.astype(np.float32), self._thresholds(best_d2, slack))
        if cand is None:  # huge candidate list (many near-ties): split the chunk
            h = len(p) // 2
            lo, hi = self._closest_chunk(p[:h], guess[:h]), self._closest_chunk(p[h:], guess[h:])
            return (
                np.concatenate([lo[0], hi[0]]),
                np.concatenate([lo[1], hi[1]]),
                np.concatenate([lo[2], hi[2]]),
            )
        pts, tris, lb2 = cand
        if len(pts):
            # Round 1: each point's candidate with the smallest lower bound (usually the answer:
            # the prism bound is exact in face and edge regions).
            starts = np.flatnonzero(np.r_[True, pts[1:] != pts[:-1]])
            seg_pt = pts[starts]
            first = self._first_argmin(lb2, pts, starts)
            d2 = self._pair_kernel(x[seg_pt], y[seg_pt], z[seg_pt], tris[first], full=False)[0]
            better = d2 < best_d2[seg_pt]
            best[seg_pt[better]] = tris[first[better]]
            best_d2[seg_pt[better]] = d2[better]
            # Round 2: the other candidates that can still beat (or tie) the new bound.
            keep = lb2 <= self._thresholds(best_d2, slack)[pts]
            keep[first] = False
            pts, tris = pts[keep], tris[keep]
        if len(pts):
            d2 = np.empty(len(pts))
            for s in range(0, len(pts), _MAX_PAIRS):  # bounds the kernel's temporaries
                i, t = pts[s : s + _MAX_PAIRS], tris[s : s + _MAX_PAIRS]
                d2[s : s + _MAX_PAIRS] = self._pair_kernel(x[i], y[i], z[i], t, full=False)[0]
            starts = np.flatnonzero(np.r_[True, pts[1:] != pts[:-1]])
            seg_pt = pts[starts]
            first = self._first_argmin(d2, pts, starts)
            better = d2[first] < best_d2[seg_pt]
            best[seg_pt[better]] = tris[first[better]]
        return self._finish(p, x, y, z, best)

    def _closest_brute(self, p: FloatArray) -> tuple[FloatArray, FloatArray, IntArray]:
        """Like ``_closest_chunk`` but testing every triangle (for coordinates beyond the float32
        range of the pruning, |p|∞ > 1e18 m)."""
        n_tri = len(self.faces)
        best = np.empty(len(p), dtype=np.int64)
        step = max(1, 65536 // n_tri)
        for s in range(0, len(p), step):
            q = p[s : s + step]
            pts = np.repeat(np.arange(len(q)), n_tri)
            tris = np.tile(np.arange(n_tri), len(q))
            d2 = self._pair_kernel(q[pts, 0], q[pts, 1], q[pts, 2], tris, full=False)[0]
            best[s : s + step] = np.argmin(d2.reshape(len(q), n_tri), axis=1)
        x, y, z = (np.ascontiguousarray(p[:, k]) for k in range(3))
        return self._finish(p, x, y, z, best)

    def _finish(
        self, p: FloatArray, x: FloatArray, y: FloatArray, z: FloatArray, best: IntArray
    ) -> tuple[FloatArray, FloatArray, IntArray]:
        """Exact distance, closest point and sign for the chosen face of each point."""
        d2, extra = self._pair_kernel(x, y, z, best, full=True)
        assert extra is not None
        r, q, region = extra
        dist = np.sqrt(d2)
        if self.signed:
            pn = self._pn_table[best, region]  # (n, 3)
            side = r[0] * pn[:, 0] + r[1] * pn[:, 1] + r[2] * pn[:, 2]
            dist = np.where(side < 0.0, -dist, dist)
        return dist, q.T, best

    def _fill(
        self,
        p: FloatArray,
        guess: IntArray,
        offset: int,
        out: tuple[FloatArray, FloatArray, IntArray],
        s: int,
    ) -> None:
        """Write the results for points ``p[s : s + _CHUNK]`` into ``out`` (``guess`` is indexed
        from ``offset``)."""
        e = min(len(p), s + _CHUNK)
        d, q, f = self._closest_chunk(p[s:e], guess[s - offset : e - offset])
        out[0][s:e], out[1][s:e], out[2][s:e] = d, q, f

    # ------------------------------------------------------------------ public API
    def closest(self, points: ArrayLike) -> tuple[Any, Any, Any]:
        """Signed distance ``(N,)``, closest surface point ``(N, 3)`` and its face index ``(N,)``.

        Distances in metres, negative inside (``|d|`` when ``signed=False``). For a single
        ``(3,)`` point the shapes are ``()``, ``(3,)`` and ``()``. Raises ``ValueError`` for
        points containing NaN/inf (the message counts the bad rows).
        """
        p, single = _as_points(points)
        n = len(p)
        dist = np.empty(n)
        q = np.empty((n, 3))
        face = np.empty(n, dtype=np.int64)
        workers = self.n_threads if n >= 4 * _CHUNK else 1
        # A fresh pool per call: a pool cached across calls would hang in forked children.
        pool = ThreadPoolExecutor(workers) if workers > 1 else None
        try:
            for b in range(0, n, _BLOCK):
                e = min(n, b + _BLOCK)
                _, sample = self._kdtree.query(p[b:e], workers=workers)
                fill = partial(self._fill, p, self._sample_owner[sample], b, (dist, q, face))
                starts = range(b, e, _CHUNK)
                for _ in pool.map(fill, starts) if pool is not None else map(fill, starts):
                    pass
        finally:
            if pool is not None:
                pool.shutdown()
        if n:
            huge = np.flatnonzero(np.abs(p).max(axis=1) > _HUGE)
            if len(huge):
                dist[huge], q[huge], face[huge] = self._closest_brute(p[huge])
        if single:
            return dist[0], q[0], face[0]
        return dist, q, face

    def __call__(self, points: ArrayLike) -> Any:
        """Signed distance in metres, negative inside: ``(N, 3) -> (N,)``, ``(3,) -> float``."""
        d, _, _ = self.closest(points)
        return float(d) if np.ndim(d) == 0 else d


def signed_distance(vertices: ArrayLike, faces: ArrayLike, points: ArrayLike) -> Any:
    """Exact signed distance (metres, negative inside) from ``points`` to a watertight mesh.

    Builds a :class:`MeshSDF` on every call; keep the object to query one mesh repeatedly.
    """
    return MeshSDF(vertices, faces, signed=True)(points)


def signed_distance_problem(vertices: ArrayLike, faces: ArrayLike) -> str | None:
    """Why :class:`MeshSDF` would refuse ``signed=True`` for this mesh (one line), or None.

    The same checks as the constructor (degenerate faces, watertight and consistently oriented)
    without building the distance structures, so a caller can choose a substitute first.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        return f"not a triangle mesh (vertices {v.shape}, faces {f.shape})"
    try:
        _check_degenerate(v, f)
        _check_watertight(f)
    except ValueError as e:
        return str(e).split(" Pass signed=False")[0].split("; remove them first")[0]
    return None


# ---------------------------------------------------------------------- validation helpers
def _check_degenerate(v: FloatArray, f: IntArray) -> None:
    """Reject faces whose height is at most 1e-12 of their longest edge (numerically a segment or
    a point): their normal and barycentric coordinates are undefined."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    twice_area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    longest2 = np.max([((b - a) ** 2).sum(1), ((c - b) ** 2).sum(1), ((a - c) ** 2).sum(1)], axis=0)
    bad = (twice_area <= 1e-12 * longest2) | (longest2 == 0.0)
    if bad.any():
        raise ValueError(
            f"{int(bad.sum())} of {len(f)} faces are degenerate (zero area or collinear vertices; "
            f"first: face {int(np.flatnonzero(bad)[0])}); remove them first, e.g. with trimesh: "
            "mesh.update_faces(mesh.nondegenerate_faces()); mesh.remove_unreferenced_vertices()"
        )


def _check_watertight(f: IntArray) -> None:
    """Every directed edge ``i -> j`` must occur exactly once, and ``j -> i`` exactly once."""
    n = int(f.max()) + 1
    src, dst = f.ravel(), f[:, [1, 2, 0]].ravel()
    key = np.sort(src * n + dst)
    hint = (
        " Pass signed=False to get the unsigned distance |d|, or repair the mesh (e.g. trimesh: "
        "mesh.merge_vertices(); mesh.fill_holes(); mesh.fix_normals())."
    )
    n_dup = int(np.count_nonzero(key[1:] == key[:-1]))
    if n_dup:
        raise MeshNotWatertightError(
            f"mesh is not watertight: {n_dup} directed edge(s) occur twice (adjacent faces with "
            "inconsistent orientation, or an edge shared by more than two faces); inside/outside "
            "is undefined." + hint
        )
    rev = np.sort(dst * n + src)
    n_open = int(np.count_nonzero(~np.isin(key, rev, assume_unique=True)))
    if n_open:
        raise MeshNotWatertightError(
            f"mesh is not watertight: {n_open} edge(s) belong to only one face (holes or an open "
            "boundary); inside/outside is undefined." + hint
        )


def _signed_volume(v: FloatArray, f: IntArray) -> float:
    """Enclosed volume (divergence theorem); negative for an inside-out closed mesh."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0)


def _median_split(cen: np.ndarray, tri_lo: np.ndarray, tri_hi: np.ndarray, depth: int
                  ) -> list[IntArray]:
    """The triangles' leaf groups after ``depth`` median splits: each group is halved by
    centroid along the axis whose two halves have the smallest total box surface area."""
    groups: list[IntArray] = [np.arange(len(cen))]
    for _ in range(depth):
        nxt: list[IntArray] = []
        for g in groups:
            half = (len(g) + 1) // 2
            best_cost, best_order = np.inf, g
            for axis in range(3):
                order = g[np.argsort(cen[g, axis], kind="stable")]
                cost = 0.0
                for part in (order[:half], order[half:]):
                    ext = tri_hi[part].max(axis=0) - tri_lo[part].min(axis=0)
                    cost += ext[0] * ext[1] + ext[1] * ext[2] + ext[2] * ext[0]
                if cost < best_cost:
                    best_cost, best_order = cost, order
            nxt.extend([best_order[:half], best_order[half:]])
        groups = nxt
    return groups


def _edge_planes(corners: np.ndarray, n: np.ndarray) -> list[np.ndarray]:
    """Rows (m_x, m_y, m_z, m·P) per edge ab, bc, ca of each triangle: the outward in-plane
    edge normals m_e = (Q − P) × n / |.| and their offsets (12 rows of (T,))."""
    rows = []
    for k in range(3):
        start, end = corners[:, k], corners[:, (k + 1) % 3]
        m = np.cross(end - start, n)
        m /= np.linalg.norm(m, axis=1, keepdims=True)
        rows += [m[:, 0], m[:, 1], m[:, 2], (m * start).sum(1)]
    return rows


def _enclosing_discs(corners: np.ndarray, n: np.ndarray) -> np.ndarray:
    """(7, T) float32: each triangle's smallest enclosing circle (circumcircle, or for an
    obtuse triangle the circle on its longest edge) — centre, radius rounded up — and its unit
    normal."""
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    ab, ac = b - a, c - a
    cr = np.cross(ab, ac)
    circum = a + (
        np.cross(cr, ab) * (ac * ac).sum(1, keepdims=True)
        + np.cross(ac, cr) * (ab * ab).sum(1, keepdims=True)
    ) / (2.0 * (cr * cr).sum(1, keepdims=True))
    edge2 = np.stack([(ab * ab).sum(1), ((c - b) ** 2).sum(1), (ac * ac).sum(1)], axis=1)
    mids = np.stack([(a + b) / 2, (b + c) / 2, (c + a) / 2], axis=1)
    t = np.arange(len(corners))
    k = np.argmax(edge2, axis=1)
    longest = edge2[t, k]
    obtuse = longest > edge2.sum(1) - longest
    centre = np.where(obtuse[:, None], mids[t, k], circum)
    radius = np.linalg.norm(corners - centre[:, None], axis=2).max(axis=1)
    radius = radius * (1.0 + 1e-6) + 8.0 * _EPS32 * np.abs(centre).max(axis=1)
    return np.concatenate([centre.T, radius[None], n.T]).astype(np.float32)
