"""Closed-form value, gradient and Hessian of a Tanh MLP in numpy (float64, batched, torch-free).

Network: ``z_k = W_k a_{k-1} + b_k``, ``a_k = tanh(z_k)`` for the hidden layers k = 1..L,
``y = W_o a_L + b_o`` (linear output, ``n_out`` outputs), ``a_0 = u`` the input.

With ``s_k = tanh'(z_k) = 1 − a_k²``, ``t_k = tanh''(z_k) = −2 a_k s_k``, the input Jacobian of
the pre-activations ``P_k = ∂z_k/∂u = W_k diag(s_{k-1}) P_{k-1}`` (``P_1 = W_1``), and the adjoints
``g_k = ∂y/∂a_k`` (``g_L = W_o``, ``g_{k-1} = (g_k ⊙ s_k) W_k``):

* gradient  ``∂y/∂u = g_0``
* Hessian   ``∂²y/∂u² = Σ_k P_kᵀ diag(g_k ⊙ t_k) P_k``      (the adjoint form; no per-entry loops)
* curvature ``u̇ᵀ(∂²y/∂u²)u̇`` along a direction u̇ without forming the Hessian
  (:class:`DirectionalMLP`): second-order forward mode carries ``ȧ_k = ∂a_k/∂u·u̇`` and
  ``ä_k = u̇ᵀ(∂²a_k/∂u²)u̇`` with the values, ``ż_k = W_k ȧ_{k-1}``, ``z̈_k = W_k ä_{k-1}``,
  ``ȧ_k = s_k ⊙ ż_k``, ``ä_k = s_k ⊙ z̈_k + t_k ⊙ ż_k²`` (``ȧ_0 = u̇``, ``ä_0 = 0``); the output's
  ``ÿ = W_o ä_L`` is the curvature, exactly (one pass; the gradient by one reverse pass).

The Hessian is exact because every ``z_k`` is affine in ``a_{k-1}``: second derivatives enter only
through the activations. Tanh is C^∞, so the result is the C² boundary function the ECBF needs.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np


@dataclass(frozen=True)
class MLPWeights:
    """Weights of a Tanh MLP: ``weights[k]`` is (out_k, in_k); the last layer is linear."""

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]

    def __post_init__(self) -> None:
        if len(self.weights) != len(self.biases) or len(self.weights) < 1:
            raise ValueError("MLP needs matching, non-empty weight and bias lists")
        for k, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if w.ndim != 2 or b.shape != (w.shape[0],):
                raise ValueError(f"layer {k}: weight {w.shape} / bias {b.shape} mismatch")
            if k and w.shape[1] != self.weights[k - 1].shape[0]:
                raise ValueError(f"layer {k}: input width {w.shape[1]} != previous output")

    @property
    def n_in(self) -> int:
        return int(self.weights[0].shape[1])

    @property
    def n_out(self) -> int:
        return int(self.weights[-1].shape[0])

    @property
    def widths(self) -> list[int]:
        return [self.n_in] + [int(w.shape[0]) for w in self.weights]


def mlp_value(net: MLPWeights, u: np.ndarray) -> np.ndarray:
    """(B, n_out) outputs for inputs u (B, n_in)."""
    a = u
    for w, b in zip(net.weights[:-1], net.biases[:-1], strict=True):
        a = np.tanh(a @ w.T + b)
    return a @ net.weights[-1].T + net.biases[-1]


_SQRT2 = math.sqrt(2.0)
_CHUNK = 2048  # rows per pass: keeps the (B, I, m) intermediates in cache


def mlp_evaluate(
    net: MLPWeights, u: np.ndarray, order: int = 2
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Value (B, O), gradient (B, O, I) and Hessian (B, O, I, I) w.r.t. the input.

    ``order`` 0, 1 or 2 selects how many derivatives are computed (None for the others).
    Large batches are processed in chunks of ``_CHUNK`` rows (same result, less memory traffic).
    """
    if u.shape[0] > _CHUNK and order > 0:
        parts = [_mlp_evaluate(net, u[s : s + _CHUNK], order)
                 for s in range(0, u.shape[0], _CHUNK)]
        return (
            np.concatenate([p[0] for p in parts]),
            np.concatenate([p[1] for p in parts]),
            np.concatenate([p[2] for p in parts]) if order >= 2 else None,
        )
    return _mlp_evaluate(net, u, order)


def _mlp_evaluate(
    net: MLPWeights, u: np.ndarray, order: int
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    hidden_w, hidden_b = net.weights[:-1], net.biases[:-1]
    w_o, b_o = net.weights[-1], net.biases[-1]
    a = u
    acts: list[np.ndarray] = []
    for w, b in zip(hidden_w, hidden_b, strict=True):
        a = np.tanh(a @ w.T + b)
        acts.append(a)
    y = a @ w_o.T + b_o
    if order == 0:
        return y, None, None
    bsz = u.shape[0]
    slopes = [1.0 - a_k * a_k for a_k in acts]
    # Adjoints g_k (B, O, m_k), from the output down.
    adj: list[np.ndarray] = [None] * len(acts)  # type: ignore[list-item]
    g = np.broadcast_to(w_o, (bsz, *w_o.shape))
    for k in range(len(acts) - 1, -1, -1):
        adj[k] = g
        g = (g * slopes[k][:, None, :]) @ hidden_w[k]
    grad = np.ascontiguousarray(g)
    if order == 1:
        return y, grad, None
    n_in = u.shape[1]
    hess = np.zeros((bsz, y.shape[1], n_in, n_in))
    pt: np.ndarray | None = None  # P_kᵀ = (∂z_k/∂u)ᵀ: (I, m) for k = 1 (shared), then (B, I, m)
    for k, (w, a_k) in enumerate(zip(hidden_w, acts, strict=True)):
        if k == 0:
            ptk = w.T
        else:
            assert pt is not None
            m_prev = w.shape[1]
            scaled = pt * slopes[k - 1][:, None, :]  # (B, I, m_prev)
            ptk = (scaled.reshape(-1, m_prev) @ w.T).reshape(bsz, n_in, -1)  # one GEMM
        coef = adj[k] * (-2.0 * a_k * slopes[k])[:, None, :]  # g_k ⊙ t_k: (B, O, m)
        ptb = ptk if ptk.ndim == 3 else np.broadcast_to(ptk, (bsz, *ptk.shape))
        # H_o += Σ_m Pᵀ[i, m] coef[o, m] Pᵀ[j, m]
        hess += (ptb[:, None] * coef[:, :, None, :]) @ np.swapaxes(ptb, -1, -2)[:, None]
        pt = ptb
    return y, grad, hess


@dataclass(frozen=True)
class StackedMLP:
    """L single-output Tanh MLPs of identical widths, evaluated together (one numpy call per
    layer instead of a Python loop over networks). ``weights[k]``: (L, out_k, in_k)."""

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    wt: tuple[np.ndarray, ...] = field(init=False, repr=False)
    wt4: tuple[np.ndarray, ...] = field(init=False, repr=False)
    b3: tuple[np.ndarray, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        # Contiguous transposes (L, in, out) and broadcast-ready biases, computed once.
        object.__setattr__(self, "wt", tuple(np.ascontiguousarray(np.swapaxes(w, 1, 2))
                                            for w in self.weights))
        object.__setattr__(self, "wt4", tuple(t[:, None] for t in self.wt))
        object.__setattr__(self, "b3", tuple(b[:, None, :] for b in self.biases))

    @classmethod
    def stack(cls, nets: list[MLPWeights]) -> StackedMLP:
        if len({tuple(n.widths) for n in nets}) != 1:
            raise ValueError("stacked networks must share their widths")
        if nets[0].n_out != 1:
            raise ValueError("stacked networks must have one output")
        nl = len(nets[0].weights)
        return cls(
            tuple(np.stack([n.weights[k] for n in nets]) for k in range(nl)),
            tuple(np.stack([n.biases[k] for n in nets]) for k in range(nl)),
        )


def stacked_evaluate(
    net: StackedMLP, u: np.ndarray, order: int = 2
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Networks l = 1..L on their own inputs u (L, B, I): value (L, B), gradient (L, B, I),
    Hessian (L, B, I, I); same math as :func:`mlp_evaluate` (adjoint form)."""
    hw = net.weights[:-1]
    wt, wt4, b3 = net.wt, net.wt4, net.b3
    w_o, b_o = net.weights[-1], net.biases[-1]  # (L, 1, m), (L, 1)
    a = u
    acts = []
    for k in range(len(hw)):
        a = np.tanh(a @ wt[k] + b3[k])
        acts.append(a)
    y = (a @ wt[-1])[..., 0] + b_o
    if order == 0:
        return y, None, None
    slopes = [1.0 - a_k * a_k for a_k in acts]
    adj: list[np.ndarray] = [None] * len(acts)  # type: ignore[list-item]
    g = np.broadcast_to(w_o, (w_o.shape[0], u.shape[1], w_o.shape[2]))  # (L, B, m_L)
    for k in range(len(acts) - 1, -1, -1):
        adj[k] = g
        g = (g * slopes[k]) @ hw[k]
    grad = g
    if order == 1:
        return y, grad, None
    n_l, bsz, n_in = u.shape
    hess = np.zeros((n_l, bsz, n_in, n_in))
    pt: np.ndarray | None = None
    for k, a_k in enumerate(acts):
        if k == 0:
            ptk = wt4[0]  # (L, 1, I, m)
        else:
            assert pt is not None
            ptk = (pt * slopes[k - 1][:, :, None, :]) @ wt4[k]
        coef = adj[k] * (-2.0 * a_k * slopes[k])  # (L, B, m)
        hess += (ptk * coef[:, :, None, :]) @ np.swapaxes(ptk, -1, -2)
        pt = ptk
    return y, grad, hess


class DirectionalMLP:
    """Single-input value, gradient and curvature u̇ᵀ∇²y u̇ of a one-output Tanh MLP.

    This is what an exponential CBF needs from a boundary network (h, ∇h and q̇ᵀ∇²h q̇) in a
    control loop, without the n×n Hessian: one second-order forward pass (see the module
    docstring). The gradient comes either from the same pass, carrying the input Jacobian
    ``∂a_k/∂u`` as I more rows (narrow networks: no reverse pass, fewer numpy calls), or from one
    reverse pass (wide networks: the forward pass then carries only 3 rows). The result equals
    ``du @ hess @ du`` of :func:`mlp_evaluate` to round-off.

    Implementation: the weights are stored transposed with the bias as an extra input row (the
    activations carry a constant column: 1 in the value row, 0 in the tangent rows), the tangent
    is carried scaled by √2 (so ä = s ⊙ (z̈ − a ⊙ ż′²) needs no factor 2), and every layer writes
    into per-thread scratch buffers through precomputed views: a forward-gradient layer is eight
    numpy calls. Returned arrays are fresh.

    Args:
        net: a one-output network.
        forward_gradient: carry the Jacobian forward (default: when every layer is ≤ 128 wide).
    """

    def __init__(self, net: MLPWeights, forward_gradient: bool | None = None) -> None:
        if net.n_out != 1:
            raise ValueError(f"DirectionalMLP needs a one-output network, got {net.n_out}")
        self.n_in = n = net.n_in
        self._widths = [int(w.shape[0]) for w in net.weights[:-1]]
        # (in + 1, out): Wᵀ with the bias as last input row
        self._wt = tuple(np.ascontiguousarray(np.vstack((w.T, b[None])))
                         for w, b in zip(net.weights, net.biases, strict=True))
        self._wt_plain = tuple(np.ascontiguousarray(w.T) for w in net.weights[:-1])
        self._w_out = np.ascontiguousarray(net.weights[-1][0])
        self._fwd = (max(self._widths, default=0) <= 128) if forward_gradient is None \
            else bool(forward_gradient)
        self._rows = n + 3 if self._fwd else 3
        self._tls = threading.local()

    def _scratch(self) -> SimpleNamespace:
        b = SimpleNamespace()
        r, n = self._rows, self.n_in
        dims = [n, *self._widths]
        # activation buffers (rows, width + 1); last column = [1, 0, …] (bias input)
        acts = [np.zeros((r, m + 1)) for m in dims]
        for a in acts:
            a[0, -1] = 1.0
        if self._fwd:
            acts[0][1 : n + 1, :n] = np.eye(n)
        b.x0 = acts[0][0, :n]
        b.dx0 = acts[0][r - 2, :n]
        b.layers = []
        for k, m in enumerate(self._widths):
            z = np.empty((r, m))
            nxt = acts[k + 1]
            b.layers.append((acts[k], self._wt[k], z, z[0], nxt[0, :m], np.empty(m), np.empty(m),
                             z[r - 2], z[r - 1], z[1:], nxt[1:, :m]))
        b.last = acts[-1]
        return b

    def __call__(self, u: np.ndarray, du: np.ndarray) -> tuple[float, np.ndarray, float]:
        """(y, ∂y/∂u (I,), u̇ᵀ(∂²y/∂u²)u̇) at the input ``u`` (I,) along ``du`` (I,)."""
        b = getattr(self._tls, "b", None)
        if b is None:
            b = self._tls.b = self._scratch()
        mm, mul = np.matmul, np.multiply
        b.x0[:] = u
        mul(du, _SQRT2, out=b.dx0)  # carried as ż′ = √2 ż
        slopes = []
        for x, wt, z, z0, a, s, t, zd, zdd, zrest, arest in b.layers:
            mm(x, wt, out=z)  # rows: z, (∂z/∂u), ż′, z̈ — bias via the constant column
            np.tanh(z0, out=a)
            mul(a, a, out=s)
            np.subtract(1.0, s, out=s)  # s = 1 − a²
            mul(zd, zd, out=t)
            mul(t, a, out=t)
            np.subtract(zdd, t, out=zdd)  # z̈ − a ż′²  (= z̈ + (t''/s) ż² with t'' = −2as)
            mul(zrest, s, out=arest)
            if not self._fwd:
                slopes.append(s.copy())
        y = b.last @ self._wt[-1][:, 0]
        r = self._rows
        if self._fwd:
            return float(y[0]), y[1 : r - 2], float(y[r - 1])
        g = self._w_out
        for k in range(len(self._widths) - 1, -1, -1):
            g = self._wt_plain[k] @ (g * slopes[k])
        return float(y[0]), g, float(y[r - 1])
