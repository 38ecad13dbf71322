"""Periodic input features of joint-space networks, with their exact derivatives (numpy only).

A joint whose range spans a full turn (±2π on the UR arms) or that is continuous makes a
boundary repeat along it: a network on raw q must learn every copy (the UR5's five ±2π joints:
2⁴ of them). Fed u = φ(q) instead, with (sin q_j, cos q_j) in place of such a joint, the
network is periodic in it by construction, exactly — Γ(q_j + 2π) = Γ(q_j) — and smooth (C^∞).

Layout of u (m = n + p inputs for p periodic joints; the other joints stay raw, rad)::

    u = [q_linear (n − p, in joint order), sin q_periodic (p), cos q_periodic (p)]

Derivatives by the chain rule, with J = ∂u/∂q (m, n) — 1 at (row of linear joint j, j),
cos q_j at (sin row, j), −sin q_j at (cos row, j):

* ∇_q Γ = Jᵀ ∇_u Γ;
* ∇²_q Γ = Jᵀ ∇²_u Γ J + diag_j(−sin q_j ∂Γ/∂(sin q_j) − cos q_j ∂Γ/∂(cos q_j));
* q̇ᵀ∇²_q Γ q̇ = u̇ᵀ∇²_u Γ u̇ + ∇_u Γ · ü with u̇ = J q̇ and ü = (0, −sin q_p q̇_p², −cos q_p q̇_p²).

:func:`periodic_joints` picks the joints (range ≥ 2π, or not finite); a model file records the
map under ``input_map`` (:meth:`PeriodicInputMap.to_meta`), read back by :func:`from_meta`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["PeriodicInputMap", "from_meta", "periodic_joints"]

#: A joint is periodic when its range is at least a full turn less this (rad).
FULL_TURN_TOL = 1e-6


def periodic_joints(lower: ArrayLike, upper: ArrayLike) -> tuple[int, ...]:
    """Indices of the joints whose range spans a full turn (≥ 2π) or is not finite."""
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    span = hi - lo
    return tuple(int(j) for j in np.flatnonzero(~np.isfinite(span)
                                                | (span >= 2 * math.pi - FULL_TURN_TOL)))


class PeriodicInputMap:
    """u = φ(q) for ``n`` joints of which ``periodic`` (indices) enter as (sin, cos).

    Args:
        n: number of joints (the model's joint order).
        periodic: indices of the periodic joints (sorted, unique, in range).
    """

    def __init__(self, n: int, periodic: Sequence[int]) -> None:
        p = sorted({int(j) for j in periodic})
        if p and (p[0] < 0 or p[-1] >= n):
            raise ValueError(f"periodic joint indices {p} outside 0..{n - 1}")
        self.n = int(n)
        self.periodic = np.asarray(p, dtype=np.intp)
        self.linear = np.asarray([j for j in range(n) if j not in set(p)], dtype=np.intp)
        self.m = self.n + len(p)

    @property
    def n_periodic(self) -> int:
        return int(self.periodic.size)

    def to_meta(self) -> dict[str, Any]:
        """The model file's ``input_map`` entry."""
        return {"kind": "periodic", "joints": [int(j) for j in self.periodic],
                "layout": "[q_linear, sin q_periodic, cos q_periodic]"}

    # ----------------------------------------------------------------------------- forward
    def features(self, q: np.ndarray) -> np.ndarray:
        """u (B, m) for q (B, n) rad."""
        qp = q[:, self.periodic]
        return np.concatenate([q[:, self.linear], np.sin(qp), np.cos(qp)], axis=1)

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """J = ∂u/∂q (B, m, n)."""
        b, nl, p = q.shape[0], self.linear.size, self.n_periodic
        jac = np.zeros((b, self.m, self.n))
        jac[:, np.arange(nl), self.linear] = 1.0
        qp = q[:, self.periodic]
        jac[:, nl + np.arange(p), self.periodic] = np.cos(qp)
        jac[:, nl + p + np.arange(p), self.periodic] = -np.sin(qp)
        return jac

    # ---------------------------------------------------------------------------- pullback
    def gradient(self, q: np.ndarray, gu: np.ndarray) -> np.ndarray:
        """∇_q (…, n) from ∇_u ``gu`` (B, …, m) at q (B, n)."""
        nl, p = self.linear.size, self.n_periodic
        g = np.zeros((*gu.shape[:-1], self.n))
        g[..., self.linear] = gu[..., :nl]
        qp = q[:, self.periodic].reshape((q.shape[0],) + (1,) * (gu.ndim - 2) + (p,))
        g[..., self.periodic] = gu[..., nl : nl + p] * np.cos(qp) - gu[..., nl + p :] * np.sin(qp)
        return g

    def hessian(self, q: np.ndarray, gu: np.ndarray, hu: np.ndarray) -> np.ndarray:
        """∇²_q (B, …, n, n) from ∇_u ``gu`` (B, …, m) and ∇²_u ``hu`` (B, …, m, m)."""
        jac = self.jacobian(q)  # (B, m, n)
        jb = jac.reshape((q.shape[0],) + (1,) * (gu.ndim - 2) + jac.shape[1:])
        h = np.einsum("...ai,...ab,...bj->...ij", jb, hu, jb)
        nl, p = self.linear.size, self.n_periodic
        if p:
            qp = q[:, self.periodic].reshape((q.shape[0],) + (1,) * (gu.ndim - 2) + (p,))
            diag = -np.sin(qp) * gu[..., nl : nl + p] - np.cos(qp) * gu[..., nl + p :]
            h[..., self.periodic, self.periodic] += diag
        return h

    # --------------------------------------------------------------------------- one state
    def directional(self, q: np.ndarray, dq: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, u̇, ü) (m,) each at one q (n,) along q̇ (n,): u̇ = J q̇, ü = (0, −sin q_p q̇_p²,
        −cos q_p q̇_p²)."""
        qp, dp = q[self.periodic], dq[self.periodic]
        s, c = np.sin(qp), np.cos(qp)
        u = np.concatenate([q[self.linear], s, c])
        du = np.concatenate([dq[self.linear], c * dp, -s * dp])
        d2 = dp * dp
        ddu = np.concatenate([np.zeros(self.linear.size), -s * d2, -c * d2])
        return u, du, ddu

    def gradient_one(self, q: np.ndarray, gu: np.ndarray) -> np.ndarray:
        """∇_q (n,) from ∇_u (m,) at one q (n,)."""
        nl, p = self.linear.size, self.n_periodic
        g = np.empty(self.n)
        g[self.linear] = gu[:nl]
        qp = q[self.periodic]
        g[self.periodic] = gu[nl : nl + p] * np.cos(qp) - gu[nl + p :] * np.sin(qp)
        return g


def from_meta(meta: dict[str, Any], n: int) -> PeriodicInputMap | None:
    """The map a model file records (``input_map``), or None for raw joint inputs."""
    im = meta.get("input_map")
    if not im:
        return None
    if not isinstance(im, dict) or im.get("kind") != "periodic":
        from boundary_learn.export.modelfile import ModelFileError

        raise ModelFileError(f"unknown input_map {im!r} (this toolkit knows 'periodic')")
    return PeriodicInputMap(n, im.get("joints", []))
