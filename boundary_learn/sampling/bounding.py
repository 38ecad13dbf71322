"""Cheap bounding-volume tests used to skip exact (FCL) checks.

Each collision link gets an oriented bounding box (OBB, in its own frame) and a bounding sphere.
For a batch of configurations and a list of link pairs, :func:`obb_overlap` says which pairs'
OBBs overlap (separating-axis theorem, 15 axes) and :func:`obb_distance_lower_bound` gives a
valid lower bound on the distance between the two links (max of the sphere gap and the six
face-axis gaps). A pair whose OBBs are separated cannot be in contact; a pair whose lower bound
exceeds the best distance found so far cannot be the closest pair.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh


@dataclass(frozen=True)
class LinkBounds:
    """Bounding volumes of the collision links, in each link's frame (metres).

    Attributes:
        obb_rotation: (L, 3, 3) OBB axes (columns) in the link frame.
        obb_center: (L, 3) OBB centre in the link frame.
        obb_half: (L, 3) OBB half extents, padded by ``pad``.
        sphere_center: (L, 3) bounding-sphere centre (= OBB centre).
        sphere_radius: (L,) bounding-sphere radius, padded by ``pad``.
    """

    obb_rotation: np.ndarray
    obb_center: np.ndarray
    obb_half: np.ndarray
    sphere_center: np.ndarray
    sphere_radius: np.ndarray

    @classmethod
    def from_meshes(cls, meshes: list[trimesh.Trimesh], pad: float = 1e-6) -> LinkBounds:
        rot, cen, half, rad = [], [], [], []
        for m in meshes:
            box = m.bounding_box_oriented
            tf = np.asarray(box.primitive.transform, dtype=np.float64)
            ext = np.asarray(box.primitive.extents, dtype=np.float64)
            rot.append(tf[:3, :3])
            cen.append(tf[:3, 3])
            half.append(ext / 2 + pad)
            rad.append(np.linalg.norm(m.vertices - tf[:3, 3], axis=1).max() + pad)
        c = np.array(cen)
        return cls(np.array(rot), c, np.array(half), c.copy(), np.array(rad))

    def world(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World OBB axes (B, L, 3, 3) and centres (B, L, 3) from link poses (B, L, 4, 4)."""
        r = poses[..., :3, :3]
        rot = r @ self.obb_rotation
        cen = np.einsum("blij,lj->bli", r, self.obb_center) + poses[..., :3, 3]
        return rot, cen


def _relative(
    rot: np.ndarray, cen: np.ndarray, ia: np.ndarray, ib: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    ra, rb = rot[:, ia], rot[:, ib]  # (B, P, 3, 3)
    r = np.swapaxes(ra, -1, -2) @ rb  # B's axes in A's frame
    t = np.einsum("bpji,bpj->bpi", ra, cen[:, ib] - cen[:, ia])  # centre offset in A's frame
    return r, t


def obb_overlap(
    bounds: LinkBounds, poses: np.ndarray, ia: np.ndarray, ib: np.ndarray
) -> np.ndarray:
    """(B, P) True where the OBBs of links ia[p] and ib[p] overlap (15-axis SAT)."""
    rot, cen = bounds.world(poses)
    r, t = _relative(rot, cen, ia, ib)
    ar = np.abs(r) + 1e-12
    ea, eb = bounds.obb_half[ia], bounds.obb_half[ib]  # (P, 3)
    sep = np.zeros(t.shape[:2], dtype=bool)
    # A's face axes
    sep |= np.any(np.abs(t) > ea + np.einsum("bpij,pj->bpi", ar, eb), axis=-1)
    # B's face axes
    tb = np.einsum("bpij,bpi->bpj", r, t)
    sep |= np.any(np.abs(tb) > np.einsum("bpij,pi->bpj", ar, ea) + eb, axis=-1)
    # Edge-edge axes A_i × B_j
    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            ra_ = ea[:, i1] * ar[..., i2, j] + ea[:, i2] * ar[..., i1, j]
            rb_ = eb[:, j1] * ar[..., i, j2] + eb[:, j2] * ar[..., i, j1]
            d = np.abs(t[..., i2] * r[..., i1, j] - t[..., i1] * r[..., i2, j])
            sep |= d > ra_ + rb_
    return ~sep


def obb_distance_lower_bound(
    bounds: LinkBounds, poses: np.ndarray, ia: np.ndarray, ib: np.ndarray
) -> np.ndarray:
    """(B, P) lower bound (m) on the distance between links ia[p] and ib[p] (≤ 0 if unsure).

    Uses the sphere gap |c_a − c_b| − r_a − r_b and, for each of the six OBB face axes (unit
    vectors), the projected gap |t·u| − (projected half widths); projection onto a unit vector is
    1-Lipschitz, so every gap bounds the true distance from below.
    """
    rot, cen = bounds.world(poses)
    r, t = _relative(rot, cen, ia, ib)
    ar = np.abs(r)
    ea, eb = bounds.obb_half[ia], bounds.obb_half[ib]
    gap_a = np.abs(t) - (ea + np.einsum("bpij,pj->bpi", ar, eb))
    tb = np.einsum("bpij,bpi->bpj", r, t)
    gap_b = np.abs(tb) - (np.einsum("bpij,pi->bpj", ar, ea) + eb)
    sphere = (
        np.linalg.norm(cen[:, ib] - cen[:, ia], axis=-1)
        - bounds.sphere_radius[ia]
        - bounds.sphere_radius[ib]
    )
    return np.maximum(np.maximum(gap_a.max(-1), gap_b.max(-1)), sphere)
