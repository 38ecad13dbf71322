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

from dataclasses import dataclass, field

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
    ``du @ hess @ du`` of :func:`mlp_evaluate` to round-off. Weights are stored transposed and
    contiguous once, at construction.

    Args:
        net: a one-output network.
        forward_gradient: carry the Jacobian forward (default: when every layer is ≤ 128 wide).
    """

    __slots__ = ("_b", "_b_out", "_fwd", "_rows", "_w_out", "_wt", "n_in")

    def __init__(self, net: MLPWeights, forward_gradient: bool | None = None) -> None:
        if net.n_out != 1:
            raise ValueError(f"DirectionalMLP needs a one-output network, got {net.n_out}")
        self._wt = tuple(np.ascontiguousarray(w.T) for w in net.weights[:-1])
        self._b = tuple(np.ascontiguousarray(b) for b in net.biases[:-1])
        self._w_out = np.ascontiguousarray(net.weights[-1][0])
        self._b_out = float(net.biases[-1][0])
        n = self.n_in = net.n_in
        self._fwd = (max(net.widths[1:-1]) <= 128) if forward_gradient is None else forward_gradient
        # input rows of the forward pass: [u; ∂u/∂u = I; u̇; ü = 0] or [u; u̇; 0]
        self._rows = np.zeros((n + 3, n)) if self._fwd else np.zeros((3, n))
        if self._fwd:
            self._rows[1 : n + 1] = np.eye(n)

    def __call__(self, u: np.ndarray, du: np.ndarray) -> tuple[float, np.ndarray, float]:
        """(y, ∂y/∂u (I,), u̇ᵀ(∂²y/∂u²)u̇) at the input ``u`` (I,) along ``du`` (I,)."""
        x = self._rows.copy()
        last = x.shape[0] - 1  # row of ä; row last − 1 is ȧ
        x[0] = u
        x[last - 1] = du
        if self._fwd:
            for wt, b in zip(self._wt, self._b, strict=True):
                z = x @ wt  # rows: z, ∂z/∂u (I rows), ż, z̈
                a = np.tanh(z[0] + b)
                zd = z[last - 1]
                z[last] -= (2.0 * a) * (zd * zd)  # z̈ + (t/s)ż²,  t = −2as
                z[1:] *= 1.0 - a * a
                z[0] = a
                x = z
            y = x @ self._w_out
            return float(y[0]) + self._b_out, y[1:last - 1], float(y[last])
        slopes = []
        for wt, b in zip(self._wt, self._b, strict=True):
            z = x @ wt  # rows: z, ż, z̈
            a = np.tanh(z[0] + b)
            s = 1.0 - a * a
            zd = z[1]
            z[2] -= (2.0 * a) * (zd * zd)
            z[1:] *= s
            z[0] = a
            slopes.append(s)
            x = z
        y = x @ self._w_out
        g = self._w_out
        for k in range(len(self._wt) - 1, -1, -1):
            g = self._wt[k] @ (g * slopes[k])
        return float(y[0]) + self._b_out, g, float(y[2])
