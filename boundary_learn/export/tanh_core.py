"""The one numpy core for Tanh-MLP values and derivatives (torch-free).

Every closed-form Tanh-MLP evaluation in the package goes through this module: the exported SCA
and JSDF evaluators (:mod:`~boundary_learn.export.evaluators`, :mod:`~boundary_learn.export.jsdf`),
the analytic stand-in :class:`~boundary_learn.control.analytic.TanhMLPSCA`, and the level-set
sampler of :mod:`~boundary_learn.certify.levelset`. Arrays are float64 unless the weights are
another float type (the level-set sampler's float32 twin), in which case that type is kept.

Network
-------
``z_k = W_k a_{k-1} + b_k``, ``a_k = tanh(z_k)`` for the hidden layers k = 1..L,
``y = W_o a_L + b_o`` (linear output, ``n_out`` outputs), ``a_0 = u`` the input. Tanh is C^∞,
so y is the C² boundary function an exponential CBF needs.

Chain rule through one layer a = tanh(W x + b), for an input moving as x(t):

* tanh' = 1 − a² =: s and tanh'' = −2 a s, so
* first order:  ``ȧ = s ⊙ (W ẋ)``
* second order: ``ä = −2 a s ⊙ (W ẋ)² + s ⊙ (W ẍ)``
  (d²/dt² tanh(z) = tanh''(z) ż² + tanh'(z) z̈, z = W x + b affine, so z̈ = W ẍ).

Applied layer by layer from (a_0, ȧ_0, ä_0) = (u, u̇, 0) this is second-order forward mode: the
output's ``ẏ = W_o ȧ_L = ∇y · u̇`` and ``ÿ = W_o ä_L = u̇ᵀ ∇²y u̇`` (the curvature along u̇),
exactly — no n×n Hessian is formed. Carrying the I unit vectors e_i as further first-order rows
gives the gradient in the same pass (:func:`forward_directional`, :class:`DirectionalMLP`).

Reverse (adjoint) form, used for full gradients and Hessians: with the slopes ``s_k = 1 − a_k²``,
``t_k = −2 a_k s_k``, the pre-activation Jacobians ``P_k = ∂z_k/∂u = W_k diag(s_{k-1}) P_{k-1}``
(``P_1 = W_1``) and the adjoints ``g_k = ∂y/∂a_k`` (``g_L = W_o``, ``g_{k-1} = (g_k ⊙ s_k) W_k``):

* gradient  ``∂y/∂u = g_0``
* Hessian   ``∂²y/∂u² = Σ_k P_kᵀ diag(g_k ⊙ t_k) P_k``

The Hessian is exact because every ``z_k`` is affine in ``a_{k-1}``: second derivatives enter only
through the activations.

Entry points (B = batch, I = inputs, O = outputs):

=============================  ===============================================================
:func:`mlp_value`              y (B, O)
:func:`mlp_value_grad`         one output: y (B,), ∇y (B, I) — two 2-D GEMMs per layer
:func:`mlp_evaluate`           y (B, O), ∇y (B, O, I), ∇²y (B, O, I, I), orders 0–2
:func:`mlp_evaluate_single`    one output, one input u (I,): y, ∇y (I,), ∇²y (I, I)
:func:`mlp_directional`        y (B, O), ∇y (B, O, I), u̇ᵀ∇²y u̇ (B, O) along u̇ (B, I)
:func:`forward_directional`    the forward-mode pass over caller-built tangent rows
:class:`DirectionalMLP`        one output, one input: (y, ∇y, u̇ᵀ∇²y u̇) — the control-loop
                               kernel (scratch buffers per thread, no allocation but results)
:class:`StackedMLP`,           L same-width one-output networks on their own inputs at once
:func:`stacked_evaluate`
:class:`StackedDirectionalMLP` L same-width networks, one pass for value, input gradient and
                               curvature along per-network directions (the JSDF control kernel)
=============================  ===============================================================
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

__all__ = [
    "DirectionalMLP",
    "MLPWeights",
    "StackedDirectionalMLP",
    "StackedMLP",
    "forward_directional",
    "mlp_directional",
    "mlp_evaluate",
    "mlp_evaluate_single",
    "mlp_value",
    "mlp_value_grad",
    "stacked_evaluate",
]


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


# --------------------------------------------------------------------------- batched, reverse mode


def _hidden(net: MLPWeights, u: np.ndarray) -> list[np.ndarray]:
    """Hidden activations a_1 … a_L (each (B, m_k)) for inputs u (B, I)."""
    acts = []
    a = u
    for w, b in zip(net.weights[:-1], net.biases[:-1], strict=True):
        a = np.tanh(a @ w.T + b)
        acts.append(a)
    return acts


def mlp_value(net: MLPWeights, u: np.ndarray) -> np.ndarray:
    """(B, O) outputs for inputs u (B, I)."""
    a = u
    for w, b in zip(net.weights[:-1], net.biases[:-1], strict=True):
        a = np.tanh(a @ w.T + b)
    return a @ net.weights[-1].T + net.biases[-1]


def mlp_value_grad(net: MLPWeights, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Value y (B,) and input gradient ∇y (B, I) of a one-output network at u (B, I).

    One forward and one reverse pass, ``g ← (g ⊙ s_k) W_k`` from ``g = w_o``, with 2-D GEMMs only
    (no (B, O, m) adjoints): what the level-set projection and order-1 evaluations spend their
    time in.
    """
    if net.n_out != 1:
        raise ValueError(f"mlp_value_grad needs a one-output network, got {net.n_out}")
    acts = _hidden(net, u)
    a = acts[-1] if acts else u
    w_o = net.weights[-1]
    y = a @ w_o[0] + net.biases[-1][0]
    g: np.ndarray = np.broadcast_to(w_o, (u.shape[0], w_o.shape[1]))
    for k in range(len(acts) - 1, -1, -1):
        g = (g * (1.0 - acts[k] * acts[k])) @ net.weights[k]
    return y, np.ascontiguousarray(g)


_CHUNK = 2048  # rows per pass: keeps the (B, I, m) intermediates in cache


def mlp_evaluate(
    net: MLPWeights, u: np.ndarray, order: int = 2
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Value (B, O), gradient (B, O, I) and Hessian (B, O, I, I) w.r.t. the input u (B, I).

    ``order`` 0, 1 or 2 selects how many derivatives are computed (None for the others).
    Large batches are processed in chunks of ``_CHUNK`` rows (same result, less memory traffic);
    one-output order-1 calls take :func:`mlp_value_grad`'s 2-D path, one-row one-output order-2
    calls :func:`mlp_evaluate_single`'s.
    """
    if order == 1 and net.n_out == 1:
        y1, g1 = mlp_value_grad(net, u)
        return y1[:, None], g1[:, None, :], None
    if order == 2 and net.n_out == 1 and u.shape[0] == 1:
        v, g, h = mlp_evaluate_single(net, u[0])
        return np.array([[v]]), g[None, None], h[None, None]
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
    if order == 2 and net.n_out == 1 and len(net.weights) > 1:
        return _mlp_hessian_one_output(net, u)
    hidden_w = net.weights[:-1]
    w_o, b_o = net.weights[-1], net.biases[-1]
    acts = _hidden(net, u)
    y = (acts[-1] if acts else u) @ w_o.T + b_o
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


def _mlp_hessian_one_output(
    net: MLPWeights, u: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Order-2 :func:`mlp_evaluate` of a one-output network with at least one hidden layer.

    The same adjoint form with the pre-activation Jacobians kept per row, ``P_k = W_k ∂a_{k-1}/∂u``
    (B, m_k, I), and the adjoint a vector per row: no (B, O, …) broadcasting, one batched
    ``P_kᵀ (c_k ⊙ P_k)`` product per layer (``c_k = g_k ⊙ t_k``) — 1–14 % faster than the
    general path on the shipped SCA networks (B = 64 … 2000).
    """
    hidden_w, hidden_b = net.weights[:-1], net.biases[:-1]
    bsz, n_in = u.shape
    a = u
    jac: np.ndarray | None = None  # ∂a_{k-1}/∂u (B, m_{k-1}, I)
    acts, slopes, pre = [], [], []
    for w, b in zip(hidden_w, hidden_b, strict=True):
        pre.append(np.broadcast_to(w, (bsz, *w.shape)) if jac is None else w @ jac)
        a = np.tanh(a @ w.T + b)
        s = 1.0 - a * a
        acts.append(a)
        slopes.append(s)
        jac = s[..., None] * pre[-1]
    w_o = net.weights[-1][0]
    g: np.ndarray = np.broadcast_to(w_o, a.shape)
    hess = np.zeros((bsz, n_in, n_in))
    for k in range(len(acts) - 1, -1, -1):
        mu = g * slopes[k]  # ∂y/∂z_k
        hess += np.swapaxes(pre[k], -1, -2) @ ((-2.0 * acts[k] * mu)[..., None] * pre[k])
        g = mu @ hidden_w[k]
    y = a @ w_o + net.biases[-1][0]
    return y[:, None], np.ascontiguousarray(g)[:, None, :], hess[:, None]


def mlp_evaluate_single(net: MLPWeights, u: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(y, ∇y (I,), ∇²y (I, I)) of a one-output network at one input u (I,).

    The adjoint Hessian with all layers in one product: stacking ``P = [P_1; …; P_L]``
    (Σm_k, I) and ``c = [g_1 ⊙ a_1 ⊙ s_1; …]`` gives ``∇²y = −2 Pᵀ diag(c) P``
    (``g_k ⊙ t_k = −2 g_k ⊙ a_k ⊙ s_k``). Matrix–vector products per layer and one (I, Σm)
    GEMM: several times faster than the batched path for a single configuration.
    """
    if net.n_out != 1:
        raise ValueError(f"mlp_evaluate_single needs a one-output network, got {net.n_out}")
    hidden_w, hidden_b = net.weights[:-1], net.biases[:-1]
    w_o = net.weights[-1][0]
    if not hidden_w:  # linear network
        return float(u @ w_o + net.biases[-1][0]), w_o.copy(), np.zeros((u.shape[0],) * 2)
    a = u
    jac: np.ndarray | None = None  # ∂a_{k-1}/∂u
    acts, slopes, pre = [], [], []
    for w, b in zip(hidden_w, hidden_b, strict=True):
        pre.append(w if jac is None else w @ jac)  # P_k = ∂z_k/∂u (m_k, I)
        a = np.tanh(w @ a + b)
        s = 1.0 - a * a
        acts.append(a)
        slopes.append(s)
        jac = s[:, None] * pre[-1]
    coefs: list[np.ndarray] = [None] * len(acts)  # type: ignore[list-item]
    g = w_o  # adjoint ∂y/∂a_k
    for k in range(len(acts) - 1, -1, -1):
        mu = g * slopes[k]  # ∂y/∂z_k
        coefs[k] = acts[k] * mu
        g = mu @ hidden_w[k]
    p_all = np.concatenate(pre)
    c_all = np.concatenate(coefs)
    hess = (p_all.T @ (c_all[:, None] * p_all)) * -2.0
    return float(a @ w_o + net.biases[-1][0]), g, hess


# --------------------------------------------------------------------------- forward mode


def forward_directional(net: MLPWeights, rows: np.ndarray, idot: int) -> np.ndarray:
    """Second-order forward mode over stacked input rows (..., R, I) → (..., R, O).

    Row 0 is the input u, rows 1 … R−2 first-order tangents u̇ (row ``idot`` the direction of
    the second derivative), row R−1 the second-order tangent ü. Per hidden layer z = Wa + b,
    ż = Wȧ, z̈ = Wä; a = tanh z, ȧ = s ż, ä = s z̈ − 2 a s ż² (s = 1 − a²); the output is
    linear, so output row r is the derivative of y that input row r carries (row R−1:
    u̇ᵀ∇²y u̇ + ∇y·ü).
    """
    a = rows
    for w, b in zip(net.weights[:-1], net.biases[:-1], strict=True):
        z = a @ w.T
        z[..., 0, :] += b
        av = np.tanh(z[..., 0, :])
        s = 1.0 - av * av
        a = np.empty_like(z)
        a[..., 0, :] = av
        a[..., 1:-1, :] = z[..., 1:-1, :] * s[..., None, :]
        zd = z[..., idot, :]
        a[..., -1, :] = s * (z[..., -1, :] - 2.0 * av * zd * zd)
    y = a @ net.weights[-1].T
    y[..., 0, :] += net.biases[-1]
    return y


def mlp_directional(
    net: MLPWeights, u: np.ndarray, du: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched (y (B, O), ∇y (B, O, I), u̇ᵀ∇²y u̇ (B, O)) at inputs u (B, I) along du (B, I).

    One :func:`forward_directional` pass over the rows [u, e_1 … e_I, u̇, 0]; equals
    ``einsum("boij,bi,bj->bo", mlp_evaluate(net, u)[2], du, du)`` up to round-off.
    """
    bsz, n = u.shape
    rows = np.zeros((bsz, n + 3, n), dtype=np.result_type(u, du, net.weights[0]))
    rows[:, 0] = u
    rows[:, 1 : n + 1] = np.eye(n)
    rows[:, n + 1] = du
    out = forward_directional(net, rows, n + 1)
    return out[:, 0], np.ascontiguousarray(np.swapaxes(out[:, 1 : n + 1], 1, 2)), out[:, -1]


_SQRT2 = math.sqrt(2.0)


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


# --------------------------------------------------------------------------- stacked networks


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


class StackedDirectionalMLP:
    """Lg same-width Tanh MLPs (output 0 used), each on its own K points, in one forward-mode
    pass: value, input gradient and curvature along a per-(point, network) direction.

    The networks' inputs are given in an outer frame: network i sees ``uᵢ = Rᵢᵀ xᵢ`` for the
    caller's ``xᵢ`` (e.g. a point relative to a link origin, in world axes) and a rotation
    ``Rᵢ``, folded into the first layer once per call (``W₁Rᵢᵀ``), so the gradient comes out in
    the outer frame (∇ₓy = Rᵢ∇ᵤy) and the direction ζ is an outer-frame velocity.

    Per call (:meth:`run`): forward rows [a, ȧ′] per layer (z = Wa + b, ż′ = Wȧ′, a = tanh z,
    s = 1 − a², ȧ′ = s ż′), with the direction scaled by √2 (ż′ = √2 ż, so the factor 2 of
    tanh'' = −2as disappears). Backward: the adjoints gₖ = ∂y/∂aₖ (g_H = w_o,
    gₖ₋₁ = (gₖ ⊙ sₖ) Wₖ), ∇ₓy = (g₁ ⊙ s₁) W₁Rᵢᵀ, and the adjoint form of the Hessian contracted
    with ẋ: ẋᵀ∇²y ẋ = Σₖ (gₖ ⊙ tanh''(zₖ)) · żₖ² = −Σₖ (gₖ ⊙ sₖ) · (aₖ ż′ₖ²), left per hidden
    layer in ``b.yq`` so the caller can sum it with its own terms in one product.

    Buffers (:meth:`scratch`) are made once per K by the caller (per thread); the caller writes
    the points into ``b.xt`` (K, Lg, I) and the √2-scaled directions into ``b.zeta`` (K, Lg, I).
    """

    def __init__(self, nets: list[MLPWeights]) -> None:
        if len({tuple(n.widths) for n in nets}) != 1:
            raise ValueError("stacked networks must share their widths")
        self.n = len(nets)
        self.n_in = nets[0].n_in
        self.widths = nets[0].widths[1:-1]  # hidden widths m₁ … m_H (may be empty)
        nk = len(nets[0].weights)
        ws = [np.stack([nt.weights[k] for nt in nets]) for k in range(nk)]
        bs = [np.stack([nt.biases[k] for nt in nets]) for k in range(nk)]
        # First layer as Wᵀ (Lg, I, m₁), rotated into the outer frame per call; for a linear
        # network it is the output layer (output 0).
        w1t = np.swapaxes(ws[0], 1, 2)
        self.w1t = np.ascontiguousarray(w1t if self.widths else w1t[:, :, :1])
        self.b1 = bs[0]
        self.wt = [np.ascontiguousarray(np.swapaxes(w, 1, 2)) for w in ws[1:-1]]  # (Lg, m, m')
        self.bh = bs[1:-1]
        self.w = [np.ascontiguousarray(w) for w in ws[1:-1]]  # (Lg, m', m) for the adjoints
        self.wo = np.ascontiguousarray(ws[-1][:, 0, :])  # (Lg, m_H): output 0
        self.bo = bs[-1][:, 0]  # (Lg,)

    def scratch(self, k: int, yq: np.ndarray | None = None) -> SimpleNamespace:
        """Buffers for K points and the views the layer loops of :meth:`run` use; ``yq``
        (H, K, Lg) may be rows of the caller's buffer."""
        b = SimpleNamespace()
        ln, d = self.n, self.n_in
        # Layer-1 input rows [xᵢ, 1] and [ζ, 0]: the bias rides in the matmul.
        x0 = np.zeros((2, k, ln, d + 1))
        x0[0, ..., d] = 1.0
        b.xt, b.zeta = x0[0, ..., :d], x0[1, ..., :d]
        b.x0_t = x0.reshape(2 * k, ln, d + 1).transpose(1, 0, 2)  # (Lg, 2K, I + 1) for matmul
        w1 = np.empty((d + 1, ln, self.w1t.shape[2]))  # rows Rᵢ W₁ᵀ (∂z₁/∂x) and b₁
        w1[d] = self.b1 if self.widths else 0.0
        b.w1 = w1[:d]
        b.w1_t = b.w1.transpose(1, 0, 2)  # (Lg, I, m₁) view for the rotation matmul
        b.w1a_t = w1.transpose(1, 0, 2)  # (Lg, I + 1, m₁)
        # Σₘ (∂y/∂z)ₘ aₘ ż′ₘ² per hidden layer (H, K, Lg).
        b.yq = np.empty((len(self.widths), k, ln)) if yq is None else yq
        if not self.widths:
            return b
        hw = self.widths
        n_h = len(hw)
        z = [np.empty((2, k, ln, m)) for m in hw]  # pre-activations [z, ż′]
        act = [np.empty((2, k, ln, m)) for m in hw]  # [a, ȧ′]
        sl = [np.empty((k, ln, m)) for m in hw]  # s = 1 − a²
        qa = [np.empty((k, ln, m)) for m in hw]  # a ż′²
        wk = [np.empty((k, ln, m)) for m in hw]  # adjoint ⊙ slope: (∂y/∂a) ⊙ s = ∂y/∂z
        gk = [np.empty((k, ln, m)) for m in hw[:-1]]  # adjoints ∂y/∂a of the lower layers
        b.z1_t = z[0].reshape(2 * k, ln, -1).transpose(1, 0, 2)
        b.fwd = []
        for li in range(n_h):
            inp = (None if li == 0 else act[li - 1].reshape(2 * k, ln, -1).transpose(1, 0, 2))
            zf, af = z[li].reshape(2, -1), act[li].reshape(2, -1)  # flat: cheaper ufunc calls
            bias = None if li == 0 else np.tile(self.bh[li - 1].reshape(-1), k)
            b.fwd.append((
                inp, None if li == 0 else self.wt[li - 1],
                None if li == 0 else z[li].reshape(2 * k, ln, -1).transpose(1, 0, 2),
                zf[0], bias, af[0], zf[1], af[1] if li < n_h - 1 else None,
                sl[li].reshape(-1), qa[li].reshape(-1)))
        b.a_last = act[-1][0]
        b.bwd = []
        for li in range(n_h - 1, -1, -1):
            g_in = np.tile(self.wo, (k, 1, 1)) if li == n_h - 1 else gk[li]  # ∂y/∂a_H = w_o
            b.bwd.append((
                g_in.reshape(-1), sl[li].reshape(-1), wk[li].reshape(-1), wk[li], qa[li],
                b.yq[li],
                wk[li].transpose(1, 0, 2) if li else None, self.w[li - 1] if li else None,
                gk[li - 1].transpose(1, 0, 2) if li else None))
        b.w_first = wk[0][:, None]  # (K, 1, Lg, m₁) against the (I, Lg, m₁) rows of Rᵢ W₁ᵀ
        return b

    def run(self, b: SimpleNamespace, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Value y − b_o (K, Lg) and outer-frame gradient ∇ₓy (K, Lg, I) at the points in
        ``b.xt`` with the rotations ``rot`` (Lg, I, I); the curvature along ``b.zeta`` is left
        per hidden layer in ``b.yq`` (H, K, Lg), with ẋᵀ∇²ₓy ẋ = −Σₖ b.yq[k]."""
        mm, mul, vd = np.matmul, np.multiply, np.vecdot
        mm(rot, self.w1t, out=b.w1_t)  # ∂z₁/∂x = Rᵢ W₁ᵀ: the pass runs in the outer frame
        if not self.widths:  # linear network
            gw = b.w1[:, :, 0].T
            return vd(b.xt, gw), np.broadcast_to(gw, b.xt.shape)
        mm(b.x0_t, b.w1a_t, out=b.z1_t)  # layer 1: z = W₁Rᵀx + b₁, ż′ = W₁Rᵀζ
        for inp, wt, z_t, zv, bias, av, zd, ad, sl, qa in b.fwd:
            if inp is not None:
                mm(inp, wt, out=z_t)
                np.add(zv, bias, out=zv)
            np.tanh(zv, out=av)
            mul(av, av, out=sl)
            np.subtract(1.0, sl, out=sl)
            if ad is not None:  # ȧ′ is not needed after the last hidden layer
                mul(zd, sl, out=ad)
            mul(zd, zd, out=qa)
            mul(qa, av, out=qa)  # a ż′²
        val = vd(b.a_last, self.wo)  # linear output layer (bias added by the caller)
        for g_in, sl, wkf, wk, qa, yq, wk_t, w, g_out_t in b.bwd:
            mul(g_in, sl, out=wkf)  # ∂y/∂z = g ⊙ s
            vd(wk, qa, out=yq)
            if w is not None:
                mm(wk_t, w, out=g_out_t)  # ∂y/∂a of the layer below
        return val, vd(b.w_first, b.w1).transpose(0, 2, 1)
