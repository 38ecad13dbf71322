"""Dynamical-system motion plans ẋ = f(x) in task space (paper section III-A).

Only conservative DS are provided: f = −∇P for a potential P, which Kronander–Billard's passivity
proof needs (Assumption 1). The linear one, f(x) = −K(x − x*), P(x) = ½(x − x*)ᵀK(x − x*), is the
paper's f = 2P(x − x*) with P = −25·I, i.e. K = 50·I.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

__all__ = ["ConservativeDS", "LinearDS"]


class ConservativeDS(Protocol):
    """A task-space DS with a potential: ``f(x) = −∇P(x)``."""

    def f(self, x: np.ndarray) -> np.ndarray: ...

    def potential(self, x: np.ndarray) -> float: ...


class LinearDS:
    """f(x) = −K(x − x*) (m/s), P(x) = ½(x − x*)ᵀK(x − x*) (m²/s), globally asymptotically stable.

    Args:
        x_star: (d,) attractor (m).
        K: gain, s⁻¹: a scalar (K·I) or a symmetric positive-definite (d, d) matrix.
    """

    def __init__(self, x_star: np.ndarray | list[float], K: float | np.ndarray = 50.0) -> None:
        self.x_star = np.asarray(x_star, dtype=np.float64).copy()
        if self.x_star.ndim != 1 or not np.isfinite(self.x_star).all():
            raise ValueError(f"x_star must be a finite 1-D vector, got {x_star!r}")
        d = self.x_star.shape[0]
        k = np.asarray(K, dtype=np.float64)
        self.K = np.eye(d) * float(k) if k.ndim == 0 else k.copy()
        if self.K.shape != (d, d) or not np.allclose(self.K, self.K.T):
            raise ValueError(f"K must be a scalar or a symmetric ({d}, {d}) matrix")
        if np.linalg.eigvalsh(self.K).min() <= 0:
            raise ValueError("K must be positive definite (the DS must converge to x*)")
        # scalar gain: f = k(x* − x) in one subtraction and one scaling
        self._k = float(self.K[0, 0]) if np.array_equal(self.K, self.K[0, 0] * np.eye(d)) else None
        self._neg_k = -self.K

    @classmethod
    def paper(cls, x_star: np.ndarray | list[float], P: float = -25.0) -> LinearDS:
        """The paper's f(x) = 2P(x − x*) with scalar P < 0 (section V-A), i.e. K = −2P."""
        return cls(x_star, -2.0 * P)

    def f(self, x: np.ndarray) -> np.ndarray:
        """Desired velocity f(x) = −K(x − x*) (m/s)."""
        if self._k is not None:
            return self._k * (self.x_star - x)
        return self._neg_k @ (x - self.x_star)

    def potential(self, x: np.ndarray) -> float:
        """P(x) = ½(x − x*)ᵀK(x − x*), with f = −∇P."""
        e = x - self.x_star
        return 0.5 * float(e @ self.K @ e)
