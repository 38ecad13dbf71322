"""Torch-free forward kinematics of a URDF kinematic tree (numpy, float64, batched).

A :class:`KinematicTree` is a plain-array description of the URDF's joints: for each link (in
topological order, root first) its parent, the fixed joint-origin transform, the joint type and
axis, and how the joint value is obtained (an actuated coordinate, a locked value, or a mimic of
another joint). It is what the exported models store so that a controller machine can evaluate
link poses without torch or a URDF parser.

Conventions: metres and radians; transforms are 4×4 homogeneous matrices mapping link-frame
coordinates to world (root-link) coordinates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

FIXED, REVOLUTE, PRISMATIC = 0, 1, 2
_EYE4 = np.eye(4)


@dataclass(frozen=True)
class KinematicTree:
    """Array form of a kinematic tree.

    Attributes:
        link_names: all links, topological order (``link_names[0]`` is the root).
        parent: (L,) index of each link's parent link, -1 for the root.
        joint_names: (L,) name of the joint whose child is that link ("" for the root).
        joint_type: (L,) ``FIXED``/``REVOLUTE``/``PRISMATIC`` (continuous joints are revolute).
        origin: (L, 4, 4) parent-link → joint-frame transform (URDF ``<origin>``).
        axis: (L, 3) unit joint axis in the joint frame.
        q_index: (L,) index into the actuated vector q, or -1 if the joint is not actuated.
        offset: (L,) constant joint value added: locked value, or the mimic offset.
        mimic_index: (L,) index into q of the mimicked actuated joint, or -1.
        mimic_multiplier: (L,) mimic multiplier (joint = multiplier · q[mimic_index] + offset).
    """

    link_names: tuple[str, ...]
    parent: np.ndarray
    joint_names: tuple[str, ...]
    joint_type: np.ndarray
    origin: np.ndarray
    axis: np.ndarray
    q_index: np.ndarray
    offset: np.ndarray
    mimic_index: np.ndarray
    mimic_multiplier: np.ndarray

    @cached_property
    def motion_basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(L,4,4) K₁, (L,4,4) K₂ and (L,) revolute / prismatic masks: the joint motion of link
        i is M(θ) = I + a(θ)K₁ + b(θ)K₂ (revolute a = sin θ, b = 1 − cos θ; prismatic a = θ,
        K₂ = 0; fixed K₁ = K₂ = 0)."""
        n = self.n_links
        k1, k2 = np.zeros((n, 4, 4)), np.zeros((n, 4, 4))
        for i, (ax, jt) in enumerate(zip(self.axis, self.joint_type, strict=True)):
            x, y, z = ax
            if jt == REVOLUTE:
                k1[i, :3, :3] = [[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]
                k2[i] = k1[i] @ k1[i]
            elif jt == PRISMATIC:
                k1[i, :3, 3] = ax
        return k1, k2, self.joint_type == REVOLUTE, self.joint_type == PRISMATIC

    @property
    def n_links(self) -> int:
        return len(self.link_names)

    def link_index(self, name: str) -> int:
        return self.link_names.index(name)

    def joint_values(self, q: np.ndarray) -> np.ndarray:
        """Per-link joint value (B, L) from actuated q (B, n)."""
        b = q.shape[0]
        vals = np.broadcast_to(self.offset, (b, self.n_links)).copy()
        act = self.q_index >= 0
        vals[:, act] += q[:, self.q_index[act]]
        mim = self.mimic_index >= 0
        vals[:, mim] += q[:, self.mimic_index[mim]] * self.mimic_multiplier[mim]
        return vals

    def forward(self, q: np.ndarray, links: list[int] | None = None) -> np.ndarray:
        """World poses of links.

        Args:
            q: (B, n) or (n,) actuated joint values (rad / m).
            links: link indices to return (default: all).

        Returns:
            (B, len(links), 4, 4) float64 (or (len(links), 4, 4) for a single q).
        """
        q = np.asarray(q, dtype=np.float64)
        single = q.ndim == 1
        qb = q[None] if single else q
        b = qb.shape[0]
        vals = self.joint_values(qb)
        # Joint motion of every link at once: M = I + a·K₁ + b·K₂ — revolute (Rodrigues):
        # a = sin θ, b = 1 − cos θ, K₁ = [axis]×, K₂ = K₁²; prismatic: a = d, K₁ = axis
        # translation; fixed: M = I. Then A = origin · M, and FK is one product per link.
        k1, k2, rev, pri = self.motion_basis
        a = np.where(rev, np.sin(vals), np.where(pri, vals, 0.0))
        bb = np.where(rev, 1.0 - np.cos(vals), 0.0)
        motion = _EYE4 + a[:, :, None, None] * k1 + bb[:, :, None, None] * k2
        local = self.origin @ motion  # (B, L, 4, 4)
        world = np.empty((b, self.n_links, 4, 4))
        world[:, 0] = local[:, 0]
        parent = self.parent
        for i in range(1, self.n_links):
            np.matmul(world[:, parent[i]], local[:, i], out=world[:, i])
        out = world if links is None else world[:, links]
        return out[0] if single else out

    def to_arrays(self, prefix: str = "kin_") -> dict[str, np.ndarray]:
        """Plain arrays (for model files); names go into metadata separately."""
        return {
            f"{prefix}parent": self.parent,
            f"{prefix}joint_type": self.joint_type,
            f"{prefix}origin": self.origin,
            f"{prefix}axis": self.axis,
            f"{prefix}q_index": self.q_index,
            f"{prefix}offset": self.offset,
            f"{prefix}mimic_index": self.mimic_index,
            f"{prefix}mimic_multiplier": self.mimic_multiplier,
        }


def anchor_frames(tree: KinematicTree, link_pos: dict[int, int], n: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fixed and locked joints collapsed into constants: per tree link its anchor (the FK
    position of its nearest actuated ancestor-or-self, −1: world) and the constant frame from
    the anchor's moved frame to it; per actuated joint (FK position ``link_pos``) the frame from
    its parent anchor to the joint before its motion, and that parent anchor."""
    k1, k2 = tree.motion_basis[:2]
    eye = np.eye(4)
    n_t = tree.n_links
    anchor = np.full(n_t, -1, dtype=np.int64)
    const = np.empty((n_t, 4, 4))
    pre = np.empty((n, 4, 4))
    par = np.full(n, -1, dtype=np.int64)
    for li in range(n_t):
        pl = int(tree.parent[li])
        if pl >= li:
            raise ValueError("kinematic tree links are not in topological order")
        ba, bt = (-1, eye) if pl < 0 else (int(anchor[pl]), const[pl])
        a = bt @ tree.origin[li]
        if li in link_pos:
            p = link_pos[li]
            pre[p], par[p], anchor[li], const[li] = a, ba, p, eye
        else:  # fixed or locked joint: its motion at the constant offset
            th = float(tree.offset[li])
            kind = int(tree.joint_type[li])
            sa = math.sin(th) if kind == REVOLUTE else (th if kind == PRISMATIC else 0.0)
            sb = 1.0 - math.cos(th) if kind == REVOLUTE else 0.0
            anchor[li], const[li] = ba, a @ (eye + sa * k1[li] + sb * k2[li])
    return anchor, const, pre, par
