"""The pairwise SCA form: one Tanh head per link pair on the pair's relative pose (torch-free).

A pair's signed distance d_p(q) is a function of the relative pose of its two links alone,
T_ab(q) = T_a(q)⁻¹ T_b(q) (:mod:`boundary_learn.export.pair_kinematics`). Each checked pair p
has a small Tanh MLP head ĥ_p on the 12 pose features (the top 3×4 block of T_ab), trained on
exact per-pair signed distances (m) with a conservative loss, and a **certified margin** ε_p
(m; :mod:`boundary_learn.certify.pairwise`): on the sampled superlevel and level sets of
{ĥ_p ≥ ε_p} the pair never collides. The scalar boundary the controller sees is

    Γ(q) = smin_τ(ĥ_p(q) − ε_p) = m − τ log Σ_p exp(−(ĥ_p − ε_p − m)/τ),   m = min_p(ĥ_p − ε_p)

a C^∞ smooth minimum with temperature τ (m). It never exceeds the true minimum and is at most
τ·log P below it (P pairs): Γ ≥ 0 ⇒ ĥ_p ≥ ε_p for every pair, so the per-pair certificates carry
over to the aggregate, and the free space given away by the smoothing is bounded by τ·log P.

Derivatives are exact: ∇Γ = Σ_p w_p ∇ĥ_p with the softmin weights w_p, and
∇²Γ = Σ_p w_p ∇²ĥ_p − (1/τ)(Σ_p w_p ∇ĥ_p ∇ĥ_pᵀ − ∇Γ ∇Γᵀ); each head's ∇ĥ_p = J_pᵀ ∇_f ĥ_p and
∇²ĥ_p = J_pᵀ ∇²_f ĥ_p J_p + Σ_m ∂ĥ_p/∂f_m ∇²f_m through the closed-form relative-pose
derivatives. A head's gradient is exactly zero for the joints outside its pair's chain.

The model is kind ``"sca"`` with form ``"pairwise"`` and output in metres, so ``certify``,
``evaluate`` and level-set code treat it like any other SCA model; ``margin`` is the certified
aggregate margin on Γ (0 when only the per-pair margins were certified).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn.export.base import BoundaryModel, mlp_from_arrays, mlp_to_arrays
from boundary_learn.export.modelfile import ModelFileError
from boundary_learn.export.pair_kinematics import (
    N_FEATURES,
    DirectionalPairKernel,
    PairKinematics,
)
from boundary_learn.export.tanh_core import MLPWeights, StackedMLP, stacked_evaluate
from boundary_learn.robot.kinematics import KinematicTree

__all__ = ["PairwiseSCAModel", "pairwise_arrays", "pairwise_from_file", "smooth_min"]


def smooth_min(x: np.ndarray, tau: float, axis: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """(smin_τ over ``axis``, softmin weights) — stable log-sum-exp; smin ≤ min ≤ smin + τ log P."""
    m = np.min(x, axis=axis, keepdims=True)
    e = np.exp(-(x - m) / tau)
    s = np.sum(e, axis=axis, keepdims=True)
    val = (m - tau * np.log(s)).squeeze(axis)
    return val, e / s


class PairwiseSCAModel(BoundaryModel):
    """Γ(q) = smooth minimum over pairs of (head distance − certified pair margin), metres."""

    kind = "sca"
    form = "pairwise"

    def __init__(self, meta: dict[str, Any], tree: KinematicTree, heads: list[MLPWeights],
                 pair_margin: np.ndarray, path: Path | None = None) -> None:
        super().__init__(meta, path)
        pw = meta["pairwise"]
        self.pair_links: list[tuple[str, str]] = [(str(a), str(b)) for a, b in pw["pairs"]]
        if len(heads) != len(self.pair_links) or len(pair_margin) != len(self.pair_links):
            raise ModelFileError(f"pairwise model: {len(self.pair_links)} pairs but "
                                 f"{len(heads)} heads and {len(pair_margin)} margins")
        for h in heads:
            if h.n_in != N_FEATURES or h.n_out != 1:
                raise ModelFileError(f"pairwise head maps {h.n_in}→{h.n_out}, expected "
                                     f"{N_FEATURES}→1")
        try:
            idx = [(tree.link_index(a), tree.link_index(b)) for a, b in self.pair_links]
        except ValueError as e:
            raise ModelFileError(f"pairwise model names a link its tree lacks: {e}") from None
        self.tree = tree
        self.heads = heads
        self.stack = StackedMLP.stack(heads)
        self.kin = PairKinematics(tree, idx, self.n_joints)
        self.pair_margin = np.asarray(pair_margin, dtype=np.float64)
        self.tau = float(pw["smooth_min_tau_m"])
        self.units = "m"
        cert = (meta.get("certification") or {}).get("margin")
        self.margin: float = float(cert) if cert is not None else 0.0
        self.input_map = None
        self._kernel: _HeadsKernel | None = None

    @property
    def n_pairs(self) -> int:
        return len(self.pair_links)

    @property
    def smooth_min_gap_bound(self) -> float:
        """Largest gap (m) between Γ and min_p(ĥ_p − ε_p): τ log P."""
        return self.tau * float(np.log(self.n_pairs))

    # ------------------------------------------------------------------ per pair
    def _heads(self, f: np.ndarray, order: int) -> tuple[np.ndarray, Any, Any]:
        """Heads on features f (B, P, 12): value (B, P), ∇_f (B, P, 12), ∇²_f (B, P, 12, 12)."""
        u = np.ascontiguousarray(np.swapaxes(f, 0, 1))  # (P, B, 12)
        v, g, h = stacked_evaluate(self.stack, u, order=order)
        return (v.T, None if g is None else np.swapaxes(g, 0, 1),
                None if h is None else np.swapaxes(h, 0, 1))

    def pair_distances(self, q: np.ndarray) -> np.ndarray:
        """Head distances ĥ_p(q) (B, P) in metres (before the pair margins)."""
        qb, single = self._q(q)
        v = self._heads(self.kin.features(qb), 0)[0]
        return v[0] if single else v

    def pair_value_and_gradient(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ĥ (B, P), ∇ĥ (B, P, n)) — each head's distance and q-gradient."""
        qb, _ = self._q(q)
        f, jq = self.kin.jacobian(qb)
        v, gf, _ = self._heads(f, 1)
        return v, np.einsum("bpf,bpfn->bpn", gf, jq)

    # ------------------------------------------------------------------ scalar boundary
    def value(self, q: np.ndarray) -> Any:
        qb, single = self._q(q)
        out = np.empty(len(qb))
        for s in range(0, len(qb), 4096):
            v = self._heads(self.kin.features(qb[s:s + 4096]), 0)[0]
            out[s:s + 4096] = smooth_min(v - self.pair_margin, self.tau)[0]
        return float(out[0]) if single else out

    def value_and_gradient(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Γ (B,), ∇Γ (B, n)) for q (B, n) — the level-set samplers' entry point."""
        qb, _ = self._q(q)
        vs, gs = [], []
        for s in range(0, len(qb), 2048):
            qc = qb[s:s + 2048]
            f, dth = self.kin.joint_derivatives(qc)
            v, gf, _ = self._heads(f, 1)
            gam, w = smooth_min(v - self.pair_margin, self.tau)
            gth = (dth @ (gf * w[:, :, None])[..., None])[..., 0]  # (B, P, nj)
            g = (gth[:, :, None, :] @ self.kin.jact)[:, :, 0].sum(axis=1)
            vs.append(gam)
            gs.append(g)
        return np.concatenate(vs), np.concatenate(gs)

    def gradient(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        g = self.value_and_gradient(np.atleast_2d(q))[1]
        return g[0] if q.ndim == 1 else g

    def evaluate(self, q: np.ndarray) -> tuple[Any, np.ndarray, np.ndarray]:
        """(Γ, ∇Γ, ∇²Γ): (B,), (B, n), (B, n, n) — or unbatched for q (n,)."""
        qb, single = self._q(q)
        vs, gs, hs = [], [], []
        for s in range(0, len(qb), 256):
            qc = qb[s:s + 256]
            f, jq, hq = self.kin.hessian(qc)
            v, gf, hf = self._heads(f, 2)
            gam, w = smooth_min(v - self.pair_margin, self.tau)
            gp = np.einsum("bpf,bpfn->bpn", gf, jq)  # per-pair ∇ĥ_p
            hp = (np.einsum("bpfn,bpfg,bpgm->bpnm", jq, hf, jq)
                  + np.einsum("bpf,bpfnm->bpnm", gf, hq))
            g = np.einsum("bp,bpn->bn", w, gp)
            h = (np.einsum("bp,bpnm->bnm", w, hp)
                 - (np.einsum("bp,bpn,bpm->bnm", w, gp, gp) - g[:, :, None] * g[:, None, :])
                 / self.tau)
            vs.append(gam)
            gs.append(g)
            hs.append(h)
        v_, g_, h_ = np.concatenate(vs), np.concatenate(gs), np.concatenate(hs)
        if single:
            return float(v_[0]), g_[0], h_[0]
        return v_, g_, h_

    def hessian(self, q: np.ndarray) -> np.ndarray:
        return self.evaluate(q)[2]

    def evaluate_directional(self, q: np.ndarray, dq: np.ndarray, *, checked: bool = True
                             ) -> tuple[float, np.ndarray, float]:
        """(Γ, ∇Γ (n,), q̇ᵀ∇²Γ q̇) at one q (n,) along q̇ (n,): second-order forward mode through
        the relative-pose features and every head at once, then the smooth minimum."""
        if checked:
            q, dq = self._q_dq(q, dq)
        kern = self._kernel
        if kern is None:
            kern = self._kernel = _HeadsKernel(self)
        return kern(q, dq)

    def predict_free(self, q: np.ndarray, margin: float | None = None) -> np.ndarray:
        m = self.margin if margin is None else margin
        return np.asarray(self.value(q)) > m


class _HeadsKernel:
    """(Γ, ∇Γ, q̇ᵀ∇²Γq̇) at one q: relative-pose features and their first and second directional
    derivatives (:class:`DirectionalPairKernel`), every head in second-order forward mode at
    once (value, tangent and curvature stacked as three columns of one batched matmul per layer),
    the heads' feature gradients by one adjoint pass, then the smooth minimum."""

    def __init__(self, model: PairwiseSCAModel) -> None:
        self.kin = DirectionalPairKernel(model.kin)
        st = model.stack
        self.w = st.weights[:-1]  # (P, out, in)
        self.b = [b[:, :, None] for b in st.biases[:-1]]
        self.wo = st.weights[-1][:, 0, :]  # (P, m)
        self.wo3 = st.weights[-1]  # (P, 1, m)
        self.bo = st.biases[-1][:, 0]
        self.margin = model.pair_margin
        self.tau = model.tau
        self.pick = np.array([1.0, 0.0, 0.0])[None, None, :]

    def __call__(self, q: np.ndarray, dq: np.ndarray) -> tuple[float, np.ndarray, float]:
        f, fd, fdd, dth = self.kin(q, dq)
        u = np.stack([f, fd, fdd], axis=2)  # (P, I, 3): value, tangent, second derivative
        slopes = []
        for w, b in zip(self.w, self.b, strict=True):
            z = w @ u + b * self.pick
            a = np.tanh(z[:, :, 0])
            s = 1.0 - a * a
            zd, zdd = z[:, :, 1], z[:, :, 2]
            u = np.stack([a, s * zd, s * zdd - 2.0 * a * s * zd * zd], axis=2)
            slopes.append(s)
        y = np.einsum("pm,pm->p", self.wo, u[:, :, 0]) + self.bo
        ydd = np.einsum("pm,pm->p", self.wo, u[:, :, 2])
        g = self.wo3
        for k in range(len(self.w) - 1, -1, -1):
            g = (g * slopes[k][:, None, :]) @ self.w[k]
        gf = g[:, 0]  # (P, I) feature gradients of every head
        yd = np.einsum("pf,pf->p", gf, fd)
        x = y - self.margin
        m = float(x.min())
        e = np.exp(-(x - m) / self.tau)
        se = float(e.sum())
        wt = e / se
        gq = self.kin.grad_q(gf, dth)  # (P, n)
        grad = wt @ gq
        gd = float(wt @ yd)
        curv = float(wt @ ydd) - (float(wt @ (yd * yd)) - gd * gd) / self.tau
        return m - self.tau * float(np.log(se)), grad, curv


def pairwise_arrays(tree: KinematicTree, heads: list[MLPWeights],
                    pair_margin: np.ndarray) -> dict[str, np.ndarray]:
    """Model-file arrays: the tree (``kin_*``), heads (``pair{k}/W…``) and ``pair_margin_m``."""
    out = dict(tree.to_arrays())
    for k, h in enumerate(heads):
        out.update(mlp_to_arrays(h, prefix=f"pair{k}/"))
    out["pair_margin_m"] = np.asarray(pair_margin, dtype=np.float64)
    return out


def pairwise_meta(tree: KinematicTree, pairs: list[tuple[str, str]], tau: float
                  ) -> dict[str, Any]:
    """The ``pairwise`` and ``kinematics`` metadata blocks of a pairwise model file."""
    return {
        "pairwise": {"pairs": [list(p) for p in pairs], "smooth_min_tau_m": float(tau),
                     "features": "top 3x4 block of T_a^-1 T_b, row-major (m for translations)",
                     "aggregate": "smooth minimum (log-sum-exp) of head - pair_margin_m"},
        "kinematics": {"link_names": list(tree.link_names),
                       "joint_names": list(tree.joint_names)},
    }


def pairwise_from_file(meta: dict[str, Any], arrays: dict[str, np.ndarray],
                       path: Path | None = None) -> PairwiseSCAModel:
    """The evaluator of a pairwise model file (already read and verified)."""
    from boundary_learn.export.jsdf import tree_from_arrays

    if "pairwise" not in meta or "kinematics" not in meta or "pair_margin_m" not in arrays:
        raise ModelFileError(f"{path}: pairwise SCA file lacks its pairs, tree or margins")
    tree = tree_from_arrays(arrays, meta)
    heads = [mlp_from_arrays(arrays, prefix=f"pair{k}/")
             for k in range(len(meta["pairwise"]["pairs"]))]
    return PairwiseSCAModel(meta, tree, heads, arrays["pair_margin_m"], path)
