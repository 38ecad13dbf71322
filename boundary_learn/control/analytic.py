"""Analytic boundary evaluators with exact derivatives, conforming to the controller's interfaces.

For tests, benchmarks and demos before (or without) trained models; torch-free.

* :class:`TanhMLPSCA` — Γ(q) = γ₁ − γ₂ of a Tanh MLP (the paper's SCA architecture,
  7-80-50-30-10-2 by default) with closed-form gradient and Hessian. With random weights it is a
  smooth stand-in of the right cost, not a model of the robot's geometry.
* :class:`SphereJSDF` (:mod:`boundary_learn.control.sphere_jsdf`, re-exported here) —
  Γᵢ(q, x) = ‖x − pᵢ(q)‖ − ρᵢ: distance from x to a sphere (centre pᵢ fixed in link i's frame,
  radius ρᵢ) on each of a profile's ``sphere_links``, exact ∂/∂q, ∂²/∂q² and q̇ᵀ∂²/∂q²q̇.

Hessian of a Tanh MLP (closed form, no autodiff; computed by the package's one Tanh-MLP core,
:mod:`boundary_learn.export.tanh_core`): with pre-activations a_k = W_k z_{k−1} + b_k,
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
from boundary_learn.export.tanh_core import (
    DirectionalMLP,
    MLPWeights,
    mlp_evaluate,
    mlp_evaluate_single,
)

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
        self._net: tuple[float, MLPWeights, DirectionalMLP] | None = None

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
        return m

    @property
    def net(self) -> MLPWeights:
        """The network as one-output :class:`~boundary_learn.export.tanh_core.MLPWeights`
        (output row w_out = row 0 − row 1 of the two-logit layer). Rebuilt when ``b_out`` has
        been shifted (as :meth:`random` does)."""
        return self._kernels()[0]

    def _kernels(self) -> tuple[MLPWeights, DirectionalMLP]:
        cached = self._net
        if cached is None or cached[0] != self.b_out:
            net = MLPWeights((*self.W, self.w_out[None]), (*self.b, np.array([self.b_out])))
            cached = self._net = (self.b_out, net, DirectionalMLP(net))
        return cached[1], cached[2]

    def evaluate(self, q: np.ndarray) -> tuple[Any, np.ndarray, np.ndarray]:
        """q (n,) → (Γ, ∇Γ (n,), ∇²Γ (n, n)); Q (B, n) → (B,), (B, n), (B, n, n).

        Closed form by :mod:`boundary_learn.export.tanh_core` (single q:
        :func:`~boundary_learn.export.tanh_core.mlp_evaluate_single`; batch: the adjoint form of
        :func:`~boundary_learn.export.tanh_core.mlp_evaluate`).
        """
        q = np.asarray(q, dtype=np.float64)
        net = self._kernels()[0]
        if q.ndim == 1:
            return mlp_evaluate_single(net, q)
        v, g, h = mlp_evaluate(net, q, order=2)
        assert g is not None and h is not None
        return v[:, 0], g[:, 0], h[:, 0]

    def evaluate_directional(
        self, q: np.ndarray, dq: np.ndarray
    ) -> tuple[float, np.ndarray, float]:
        """(Γ, ∇Γ (n,), q̇ᵀ∇²Γq̇) at q (n,) along q̇ (n,), without forming the Hessian
        (:class:`~boundary_learn.export.tanh_core.DirectionalMLP`)."""
        return self._kernels()[1](np.asarray(q, dtype=np.float64),
                                  np.asarray(dq, dtype=np.float64))
