"""Analytic boundary evaluators with exact derivatives, conforming to the controller's interfaces.

For tests, benchmarks and demos before (or without) trained models; torch-free.

* :class:`TanhMLPSCA` — Γ(q) = γ₁ − γ₂ of a Tanh MLP (the paper's SCA architecture,
  7-80-50-30-10-2 by default) with closed-form gradient and Hessian. With random weights it is a
  smooth stand-in of the right cost, not a model of the robot's geometry.
* :class:`SphereJSDF` (:mod:`boundary_learn.control.sphere_jsdf`, re-exported here) —
  Γᵢ(q, x) = ‖x − pᵢ(q)‖ − ρᵢ: distance from x to a sphere (centre pᵢ fixed in link i's frame,
  radius ρᵢ) on each of a profile's ``sphere_links``, exact ∂/∂q, ∂²/∂q² and q̇ᵀ∂²/∂q²q̇.

Hessian of a Tanh MLP (closed form, no autodiff): with pre-activations a_k = W_k z_{k−1} + b_k,
z_k = tanh(a_k), A_k = ∂a_k/∂q and adjoints λ_k = ∂Γ/∂z_k,

    ∇Γ = A_1ᵀ(σ'_1 ⊙ λ_1),     ∇²Γ = Σ_k A_kᵀ diag(λ_k ⊙ σ''(a_k)) A_k,

σ' = 1 − z², σ'' = −2zσ'.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np

from boundary_learn.control.sphere_jsdf import SphereJSDF
from boundary_learn.export.mlp import DirectionalMLP, MLPWeights

__all__ = ["SphereJSDF", "TanhMLPSCA"]


class TanhMLPSCA:
    """Γ(q) = (W_L z_{L−1} + b_L)[0] − (…)[1] of a Tanh MLP; positive = free.

    Args:
        weights: [W_1 (h1, n), …, W_L (2, h_{L−1})].
        biases: [b_1 (h1,), …, b_L (2,)].
        joint_names: names of the n inputs.
    """

    def __init__(
        self,
        weights: Sequence[np.ndarray],
        biases: Sequence[np.ndarray],
        joint_names: Sequence[str],
    ) -> None:
        self.W = [np.asarray(w, dtype=np.float64) for w in weights[:-1]]
        self.b = [np.asarray(b, dtype=np.float64) for b in biases[:-1]]
        wl = np.asarray(weights[-1], dtype=np.float64)
        bl = np.asarray(biases[-1], dtype=np.float64)
        self.w_out = wl[0] - wl[1] if wl.shape[0] == 2 else wl[0]
        self.b_out = float(bl[0] - bl[1]) if bl.shape[0] == 2 else float(bl[0])
        self._joint_names = tuple(joint_names)
        if self.W[0].shape[1] != len(self._joint_names):
            raise ValueError("first layer width does not match the number of joints")
        self._directional: DirectionalMLP | None = None

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._joint_names

    @property
    def n_joints(self) -> int:
        return len(self._joint_names)

    @classmethod
    def random(
        cls,
        joint_names: Sequence[str],
        hidden: Sequence[int] = (80, 50, 30, 10),
        *,
        seed: int = 0,
        value_at: np.ndarray | None = None,
        value: float = 1.0,
    ) -> TanhMLPSCA:
        """Random Glorot-scaled weights; if ``value_at`` is given, Γ(value_at) = ``value``."""
        rng = np.random.default_rng(seed)
        sizes = [len(joint_names), *hidden, 2]
        W = [rng.standard_normal((o, i)) / np.sqrt(i) for i, o in itertools.pairwise(sizes)]
        b = [0.1 * rng.standard_normal(o) for o in sizes[1:]]
        m = cls(W, b, joint_names)
        if value_at is not None:
            v0 = float(m.evaluate(np.asarray(value_at, dtype=float))[0])
            m.b_out += value - v0
            m._directional = None
        return m

    def evaluate(self, q: np.ndarray) -> tuple[Any, np.ndarray, np.ndarray]:
        """q (n,) → (Γ, ∇Γ (n,), ∇²Γ (n, n)); Q (B, n) → (B,), (B, n), (B, n, n)."""
        q = np.asarray(q, dtype=np.float64)
        if q.ndim == 1:
            return self._single(q)
        return self._batch(q)

    def evaluate_directional(
        self, q: np.ndarray, dq: np.ndarray
    ) -> tuple[float, np.ndarray, float]:
        """(Γ, ∇Γ (n,), q̇ᵀ∇²Γq̇) at q (n,) along q̇ (n,), without forming the Hessian."""
        if self._directional is None:  # built here: b_out may be shifted after construction
            net = MLPWeights((*tuple(self.W), self.w_out[None]),
                             (*tuple(self.b), np.array([self.b_out])))
            self._directional = DirectionalMLP(net)
        return self._directional(np.asarray(q, dtype=np.float64), np.asarray(dq, dtype=np.float64))

    def _single(self, q: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        # forward: z_k, σ'_k and the pre-activation Jacobians A_k = ∂a_k/∂q
        z = q
        jac: np.ndarray | None = None
        zs, s1s, As = [], [], []
        for W, b in zip(self.W, self.b, strict=True):
            A = W if jac is None else W @ jac
            z = np.tanh(W @ z + b)
            s1 = 1.0 - z * z
            zs.append(z)
            s1s.append(s1)
            As.append(A)
            jac = s1[:, None] * A
        # reverse: μ_k = ∂Γ/∂a_k = λ_k σ'_k; σ''_k = −2 z_k σ'_k, so λ_k σ''_k = −2 z_k μ_k
        lam = self.w_out
        cs = []
        g = lam
        for k in range(len(self.W) - 1, -1, -1):
            mu = lam * s1s[k]
            cs.append(zs[k] * mu)
            lam = mu @ self.W[k]
            g = lam
        A_all = np.concatenate(As)  # rows in layer order 0..L−1
        c_all = np.concatenate(cs[::-1])
        H = (A_all.T @ (c_all[:, None] * A_all)) * -2.0
        return float(zs[-1] @ self.w_out + self.b_out), g, H

    def _batch(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        z = Q
        jac: np.ndarray | None = None
        zs, s1s, As = [], [], []
        for W, b in zip(self.W, self.b, strict=True):
            A = np.broadcast_to(W, (Q.shape[0], *W.shape)) if jac is None else W @ jac
            z = np.tanh(z @ W.T + b)
            s1 = 1.0 - z * z
            zs.append(z)
            s1s.append(s1)
            As.append(A)
            jac = s1[..., None] * A
        lam: np.ndarray = np.broadcast_to(self.w_out, z.shape)
        H = np.zeros((Q.shape[0], Q.shape[1], Q.shape[1]))
        g = lam
        for k in range(len(self.W) - 1, -1, -1):
            mu = lam * s1s[k]
            H += np.swapaxes(As[k], -1, -2) @ ((-2.0 * zs[k] * mu)[..., None] * As[k])
            lam = mu @ self.W[k]
            g = lam
        return zs[-1] @ self.w_out + self.b_out, g, H
