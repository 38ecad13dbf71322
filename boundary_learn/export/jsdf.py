"""Joint-space signed distance evaluators Γᵢ(q, x) (metres; negative inside link i), numpy only.

Two forms, both C² in q and x:

``structured``
    Γᵢ(q, x) = sdfᵢ(pᵢ),  pᵢ = Tᵢ(q)⁻¹ x  — per link, sdfᵢ(p) = b(p) + MLPᵢ(p) with an analytic
    C^∞ far-field base b(p) = √(|p − c|² + δ²) − r and a Tanh MLP residual, composed
    with the analytic forward kinematics stored in the model file (a
    :class:`~boundary_learn.robot.KinematicTree`). With ξⱼ the world twist of joint j (revolute:
    axis ωⱼ through oⱼ; Uⱼ = ωⱼ × (x − oⱼ)) and ∇ₚ, ∇²ₚ the SDF derivatives, gw = Rᵢ∇ₚ:

    * ∂pᵢ/∂qⱼ = −Rᵢᵀ Uⱼ, so ∂Γᵢ/∂qⱼ = −gw·Uⱼ
    * ∂²Γᵢ/∂qⱼ∂qₖ = (∂p/∂qⱼ)ᵀ ∇²ₚ (∂p/∂qₖ) + gw·(ω_a × U_b), a = the later of j, k in the chain,
      b = the earlier (from ∂²p̃/∂qⱼ∂qₖ = Tᵢ⁻¹ Ξ_a Ξ_b x̃ for product-of-exponentials kinematics)
    * ∇ₓΓᵢ = gw.

    Only joints on link i's chain contribute.
``monolithic``
    One Tanh MLP on e = [sin q, cos q, x] → all links (Neural-JSDF's form, made smooth). The chain
    rule through the C^∞ encoding gives ∇_q and ∇²_q in closed form.

Directional curvature (:meth:`JSDFModel.evaluate_directional`): for one q, a joint velocity q̇ and
one or a few points x, the controller needs only cᵢ = q̇ᵀ (∂²Γᵢ/∂q²) q̇ = d²/dt² Γᵢ(q + t q̇, x)|₀,
not the n×n Hessian. For the structured form, with Vⱼ = q̇ⱼUⱼ and the world velocity of x in
link i's frame ṗʷᵢ = Rᵢṗᵢ = −Σⱼ Mᵢⱼ Vⱼ (M the chain mask), the double sum over joint pairs
collapses by prefix sums over ancestors:

    cᵢ = ṗʷᵢᵀ ∇²ₓsdfᵢ ṗʷᵢ + gwᵢ · Σ_a Mᵢₐ q̇ₐ ωₐ × (Vₐ + 2 Σ_{b strict ancestor of a} V_b)

(prismatic a contribute no second-order term; for prismatic b, U_b = ω_b). Per network, with the
link pose folded into the first layer (z₁ = W₁Rᵢᵀ(x − tᵢ) + b₁, so the pass runs in world
coordinates), the value y, gw = ∇ₓy and ṗʷᵀ∇²ₓy ṗʷ come from a forward pass carrying [a, ȧ]
(z = Wa + b, ż = Wȧ, a = tanh z, s = 1 − a², ȧ = s ż) and one adjoint pass (g_H = w_o,
gₖ₋₁ = (gₖ ⊙ sₖ) Wₖ, gw = (g₁ ⊙ s₁) W₁Rᵢᵀ), using the adjoint form of the Hessian
(:mod:`~boundary_learn.export.tanh_core`): ṗʷᵀ∇²ₓy ṗʷ = Σₖ (gₖ ⊙ tanh''(zₖ)) · żₖ², tanh'' = −2as.
The far-field base adds ∇ₓb = u = (x − cʷ)/s_b and ṗʷᵀ(I − uuᵀ)ṗʷ/s_b (cʷ = tᵢ + Rᵢc).
Cost O(L·n + network) per point instead of O(L·n²).
"""

from __future__ import annotations

import math
import threading
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from boundary_learn.export.base import BoundaryModel, mlp_from_arrays, mlp_to_arrays
from boundary_learn.export.modelfile import ModelFileError
from boundary_learn.export.tanh_core import (
    MLPWeights,
    StackedDirectionalMLP,
    StackedMLP,
    forward_directional,
    mlp_evaluate,
    mlp_value,
    stacked_evaluate,
)
from boundary_learn.robot.kinematics import PRISMATIC, REVOLUTE, KinematicTree, anchor_frames


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (broadcasting); cheaper than np.cross for small arrays."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def tree_from_arrays(arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> KinematicTree:
    k = meta["kinematics"]
    return KinematicTree(
        link_names=tuple(k["link_names"]),
        parent=np.asarray(arrays["kin_parent"], dtype=np.int64),
        joint_names=tuple(k["joint_names"]),
        joint_type=np.asarray(arrays["kin_joint_type"], dtype=np.int64),
        origin=np.asarray(arrays["kin_origin"], dtype=np.float64),
        axis=np.asarray(arrays["kin_axis"], dtype=np.float64),
        q_index=np.asarray(arrays["kin_q_index"], dtype=np.int64),
        offset=np.asarray(arrays["kin_offset"], dtype=np.float64),
        mimic_index=np.asarray(arrays["kin_mimic_index"], dtype=np.int64),
        mimic_multiplier=np.asarray(arrays["kin_mimic_multiplier"], dtype=np.float64),
    )


def _arrays_digest(meta: dict[str, Any]) -> str:
    """SHA-256 over a model file's array digests (= boundary_learn.certify.model_digest)."""
    import hashlib
    import json

    return hashlib.sha256(
        json.dumps(meta.get("array_sha256", {}), sort_keys=True).encode()).hexdigest()


class JSDFModel(BoundaryModel):
    """Base of the JSDF evaluators. ``Q`` (B, n) with ``X`` (B, 3), or q (n,) with x (3,)."""

    kind = "jsdf"
    form = ""

    def __init__(self, meta: dict[str, Any], path: Path | None = None) -> None:
        super().__init__(meta, path)
        self.link_names: list[str] = list(meta["link_names"])
        # The certified C3 margin ε* (m; boundary_learn.certify.jsdf) when the file carries
        # one: the largest over-estimation of distance near the links, the controller's ε_ECA.
        # A certification of other weights (a file edited after certify) does not count.
        cert = meta.get("certification") or {}
        cm = cert.get("margin") if cert.get("kind") == "jsdf" else None
        certified = (cert.get("model") or {}).get("arrays_sha256")
        if cm is not None and certified is not None and certified != _arrays_digest(meta):
            cm = None
        self.certified_margin: float | None = None if cm is None else float(cm)

    @property
    def n_links(self) -> int:
        return len(self.link_names)

    def _qx(self, q: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        qb, single = self._q(q)
        xa = np.asarray(x, dtype=np.float64)
        xb = xa[None] if xa.ndim == 1 else xa
        if xb.ndim != 2 or xb.shape[1] != 3:
            raise ValueError(f"x must have shape (3,) or (B, 3), got {xa.shape}")
        if xb.shape[0] != qb.shape[0]:
            if xb.shape[0] == 1:
                xb = np.broadcast_to(xb, (qb.shape[0], 3))
            elif qb.shape[0] == 1:
                qb = np.broadcast_to(qb, (xb.shape[0], qb.shape[1]))
                single = False
            else:
                raise ValueError(f"batch sizes differ: q {qb.shape[0]} vs x {xb.shape[0]}")
        if not np.all(np.isfinite(xb)):
            raise ValueError("x contains NaN or inf")
        return qb, np.ascontiguousarray(xb), single and xa.ndim == 1

    def _all(self, qb: np.ndarray, xb: np.ndarray, order: int) -> tuple[np.ndarray, ...]:
        raise NotImplementedError

    _CHUNK = 4096  # rows per pass (bounds the FK and Hessian intermediates)

    def _chunked(self, qb: np.ndarray, xb: np.ndarray, order: int) -> tuple[Any, ...]:
        if qb.shape[0] <= self._CHUNK:
            out = self._all(qb, xb, order)
            return tuple(out) + (None,) * (4 - len(out))
        parts = [self._all(qb[s : s + self._CHUNK], xb[s : s + self._CHUNK], order)
                 for s in range(0, qb.shape[0], self._CHUNK)]
        res: list[Any] = []
        for k in range(4):
            vals: list[Any] = [p[k] if k < len(p) else None for p in parts]
            res.append(None if vals[0] is None else np.concatenate(vals))
        return tuple(res)

    def value(self, q: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(B, L) signed distances (m) — (L,) for a single q and x."""
        qb, xb, single = self._qx(q, x)
        v = self._chunked(qb, xb, 0)[0]
        return v[0] if single else v

    def gradient(self, q: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(B, L, n) ∂Γ/∂q."""
        qb, xb, single = self._qx(q, x)
        g = self._chunked(qb, xb, 1)[1]
        return g[0] if single else g

    def gradient_x(self, q: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(B, L, 3) ∂Γ/∂x."""
        qb, xb, single = self._qx(q, x)
        gx = self._chunked(qb, xb, 1)[3]
        return gx[0] if single else gx

    def hessian(self, q: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(B, L, n, n) ∂²Γ/∂q²."""
        return self.evaluate(q, x)[2]

    def evaluate(self, q: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Γ, ∂Γ/∂q, ∂²Γ/∂q²): (B, L), (B, L, n), (B, L, n, n) — unbatched for q (n,), x (3,)."""
        qb, xb, single = self._qx(q, x)
        v, g, h, _ = self._chunked(qb, xb, 2)
        return (v[0], g[0], h[0]) if single else (v, g, h)

    def _qdx(self, q: np.ndarray, dq: np.ndarray,
             x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """Validated float64 q (n,), dq (n,), x (K, 3) and whether x was a single point (3,)."""
        n = self.n_joints
        qa = np.asarray(q, dtype=np.float64)
        da = np.asarray(dq, dtype=np.float64)
        xa = np.asarray(x, dtype=np.float64)
        if qa.shape != (n,):
            raise ValueError(f"q must have shape ({n},) (one configuration), got {qa.shape}")
        if da.shape != (n,):
            raise ValueError(f"dq must have shape ({n},) (one joint velocity), got {da.shape}")
        single = xa.ndim == 1
        if xa.shape == (3,):
            xa = xa[None]
        elif xa.ndim != 2 or xa.shape[1] != 3:
            raise ValueError(f"x must have shape (3,) or (K, 3), got {xa.shape}")
        # One cheap test: q·dq + Σx is non-finite iff an entry is NaN/inf (or on overflow).
        if not math.isfinite(qa @ da + xa.sum()):
            for name, arr in (("q", qa), ("dq", da), ("x", xa)):
                if not np.isfinite(arr).all():
                    raise ValueError(f"{name} contains NaN or inf")
        if self.check_limits != "ignore":
            self._check_limits(qa[None])
        return qa, da, xa, single

    def evaluate_directional(
        self, q: np.ndarray, dq: np.ndarray, x: np.ndarray, *, checked: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Γ, ∂Γ/∂q, c) at one configuration, with c = q̇ᵀ (∂²Γ/∂q²) q̇ the curvature along dq.

        c = d²/dt² Γ(q + t·dq, x) at t = 0, computed without forming the n×n Hessians (the same
        numbers as ``einsum("lij,i,j->l", evaluate(q, x)[2], dq, dq)`` up to rounding).

        Args:
            q: (n,) joint configuration (rad; m for prismatic joints).
            dq: (n,) joint velocity (rad/s; m/s), or any direction in joint space.
            x: (3,) point or (K, 3) points in the world (root-link) frame (m).
            checked: validate shapes, dtypes and finiteness (default). ``False`` is for a
                control loop whose inputs are already validated: q, dq must then be float64
                (n,) arrays and x a float64 (K, 3) array, K ≥ 1 (results are (K, …)).

        Returns:
            For x (3,): Γ (L,) in m, ∂Γ/∂q (L, n) in m/rad, c (L,) in m/s² (for dq in rad/s).
            For x (K, 3): (K, L), (K, L, n), (K, L).

        Raises:
            ValueError: on a wrong shape or a NaN/inf entry.
        """
        if not checked:
            return self._directional(q, dq, x)
        qa, da, xa, single = self._qdx(q, dq, x)
        n_l, n = self.n_links, self.n_joints
        if xa.shape[0] == 0:
            return np.zeros((0, n_l)), np.zeros((0, n_l, n)), np.zeros((0, n_l))
        v, g, c = self._directional(qa, da, xa)
        if single:
            return v[0], g[0], c[0]
        return v, g, c

    def _directional(self, q: np.ndarray, dq: np.ndarray,
                     x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K, L), (K, L, n), (K, L) for validated q (n,), dq (n,), x (K, 3), K ≥ 1."""
        raise NotImplementedError


class StructuredJSDF(JSDFModel):
    """Per-link SDF networks composed with analytic FK (see module docstring)."""

    form = "structured"

    def __init__(self, meta: dict[str, Any], tree: KinematicTree, nets: list[MLPWeights],
                 path: Path | None = None, base: np.ndarray | None = None) -> None:
        super().__init__(meta, path)
        self.tree = tree
        self.nets = nets
        # Analytic far-field base per link: b(p) = sqrt(|p − c|² + δ²) − r  (C^∞), row (c, δ, r).
        self.base = np.zeros((len(nets), 5)) if base is None else np.asarray(base, np.float64)
        if self.base.shape != (len(nets), 5):
            raise ModelFileError("structured JSDF: base must be (links, 5) = (c, δ, r)")
        if len(nets) != self.n_links:
            raise ModelFileError("structured JSDF: one network per link expected")
        self.link_idx = [tree.link_index(n) for n in self.link_names]
        n = self.n_joints
        if np.any(tree.mimic_index >= 0):
            names = self.meta.get("robot", {}).get("joint_names") or []
            masters = sorted({str(names[int(i)]) if int(i) < len(names) else f"q{int(i)}"
                              for i in tree.mimic_index[tree.mimic_index >= 0]})
            raise ModelFileError(
                "the structured JSDF does not support mimic joints that follow a joint of q "
                f"(masters: {', '.join(masters)}); lock them (`robot init --lock JOINT=VALUE`, "
                "or [locked_joints] in the profile), as the Panda's fingers are")
        # Child link (tree index) of every actuated joint, joint types, chain masks.
        self.joint_link = np.full(n, -1, dtype=np.int64)
        for li in range(tree.n_links):
            if tree.q_index[li] >= 0:
                self.joint_link[tree.q_index[li]] = li
        if np.any(self.joint_link < 0):
            raise ModelFileError("kinematic tree does not cover every joint")
        self.revolute = tree.joint_type[self.joint_link] == REVOLUTE
        self.prismatic = tree.joint_type[self.joint_link] == PRISMATIC
        mask = np.zeros((self.n_links, n))
        for i, li in enumerate(self.link_idx):
            a = li
            while a > 0:
                if tree.q_index[a] >= 0:
                    mask[i, tree.q_index[a]] = 1.0
                a = int(tree.parent[a])
        self.mask = mask
        o = self.joint_link
        self.later = o[:, None] >= o[None, :]  # joint j at or after joint k along the tree
        self.mask2 = mask[:, :, None] * mask[:, None, :]
        self._axes = np.ascontiguousarray(tree.axis[self.joint_link])
        self.base_on = (self.base[:, 3] > 0).astype(np.float64)
        self.has_base = bool(self.base_on.any())
        try:
            self.stacked: StackedMLP | None = StackedMLP.stack(nets)
        except ValueError:
            self.stacked = None
        self._dk = _DirectionalKernel(self)

    def _directional(self, q: np.ndarray, dq: np.ndarray,
                     x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._dk.run(q, dq, x)

    def _all(self, qb: np.ndarray, xb: np.ndarray, order: int) -> tuple[np.ndarray, ...]:
        tf = self.tree.forward(qb)  # (B, Lt, 4, 4)
        tl = tf[:, self.link_idx]  # (B, L, 4, 4)
        rot, tr = tl[..., :3, :3], tl[..., :3, 3]
        rot_t = np.swapaxes(rot, -1, -2)
        # link-frame points pᵢ = Rᵢᵀ(x − tᵢ), laid out (L, B, 3)
        p = np.swapaxes((rot_t @ (xb[:, None, :] - tr)[..., None])[..., 0], 0, 1)
        if self.stacked is not None:
            y, gp, hp = stacked_evaluate(self.stacked, p, order=order)
        else:
            outs = [mlp_evaluate(net, p[i], order=order) for i, net in enumerate(self.nets)]
            y = np.stack([o[0][:, 0] for o in outs])
            gp = np.stack([o[1][:, 0] for o in outs]) if order >= 1 else None  # type: ignore[index]
            hp = np.stack([o[2][:, 0] for o in outs]) if order >= 2 else None  # type: ignore[index]
        if self.has_base:
            bc, bd, br = self.base[:, None, :3], self.base[:, 3, None], self.base[:, 4, None]
            dp = p - bc
            sb = np.sqrt(np.einsum("lbi,lbi->lb", dp, dp) + bd * bd)
            y = y + (sb - br) * self.base_on[:, None]
            if order >= 1:
                ub = dp / sb[..., None] * self.base_on[:, None, None]
                assert gp is not None
                gp = gp + ub
                if order >= 2:
                    assert hp is not None
                    eye = np.eye(3) * self.base_on[:, None, None, None]
                    hp = hp + (eye - ub[..., :, None] * ub[..., None, :]) / sb[..., None, None]
        val = y.T  # (B, L)
        if order == 0:
            return (val,)
        assert gp is not None
        jt = tf[:, self.joint_link]  # (B, n, 4, 4) child-link poses of the joints
        w = (jt[..., :3, :3] @ self._axes[None, :, :, None])[..., 0]  # world axes (B, n, 3)
        r = xb[:, None, :] - jt[..., :3, 3]
        u = np.where(self.revolute[None, :, None], _cross(w, r), w)  # (B, n, 3)
        gw = (rot @ np.swapaxes(gp, 0, 1)[..., None])[..., 0]  # world gradient ∇ₓΓ (B, L, 3)
        u_t = np.swapaxes(u, 1, 2)[:, None]  # (B, 1, 3, n)
        grad = -(gw[:, :, None, :] @ u_t)[:, :, 0, :] * self.mask
        if order == 1:
            return val, grad, None, gw  # type: ignore[return-value]
        assert hp is not None
        jp = -(rot_t @ u_t) * self.mask[None, :, None, :]  # ∂p/∂q (B, L, 3, n)
        h1 = np.swapaxes(jp, -1, -2) @ np.swapaxes(hp, 0, 1) @ jp
        a_vec = _cross(gw[:, :, None, :], w[:, None, :, :]) * self.revolute[None, None, :, None]
        mx = a_vec @ u_t  # (gw × ω_a)·U_b  (B, L, n, n)
        s = np.where(self.later, mx, np.swapaxes(mx, -1, -2))
        hess = h1 + s * self.mask2
        return val, grad, hess, gw


class MonolithicJSDF(JSDFModel):
    """One Tanh MLP on [sin q, cos q, x] → all links (see module docstring)."""

    form = "monolithic"

    def __init__(self, meta: dict[str, Any], net: MLPWeights, path: Path | None = None):
        super().__init__(meta, path)
        if net.n_in != 2 * self.n_joints + 3 or net.n_out != self.n_links:
            raise ModelFileError("monolithic JSDF network has the wrong input/output width")
        self.net = net

    def _all(self, qb: np.ndarray, xb: np.ndarray, order: int) -> tuple[np.ndarray, ...]:
        n = qb.shape[1]
        s, c = np.sin(qb), np.cos(qb)
        e = np.concatenate([s, c, xb], axis=1)
        if order == 0:
            return (mlp_value(self.net, e),)
        y, ge, he = mlp_evaluate(self.net, e, order=order)
        assert ge is not None
        gs, gc = ge[..., :n], ge[..., n : 2 * n]
        grad = gs * c[:, None, :] - gc * s[:, None, :]
        gx = ge[..., 2 * n :]
        hess = None
        if order >= 2:
            assert he is not None
            # de/dq: sin rows → diag(cos q), cos rows → diag(−sin q), x rows → 0.
            hss = he[..., :n, :n]
            hcc = he[..., n : 2 * n, n : 2 * n]
            hsc = he[..., :n, n : 2 * n]
            cc = c[:, None, :, None] * c[:, None, None, :]
            ss = s[:, None, :, None] * s[:, None, None, :]
            cs = c[:, None, :, None] * s[:, None, None, :]
            hess = hss * cc + hcc * ss - hsc * cs - np.swapaxes(hsc * cs, -1, -2)
            diag = -gs * s[:, None, :] - gc * c[:, None, :]
            idx = np.arange(n)
            hess[..., idx, idx] += diag
        return y, grad, hess, gx  # type: ignore[return-value]

    def _directional(self, q: np.ndarray, dq: np.ndarray,
                     x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # Forward mode through e(q) = [sin q, cos q, x]: rows [e, ∂e/∂qⱼ (n rows), ė, ë] with
        # ė = [cos q ⊙ q̇, −sin q ⊙ q̇, 0], ë = [−sin q ⊙ q̇², −cos q ⊙ q̇², 0]; then
        # d²Γ/dt² = ėᵀ∇²ₑf ė + ∇ₑf·ë is the last output row.
        n, k = self.n_joints, x.shape[0]
        s, c = np.sin(q), np.cos(q)
        rows = np.zeros((k, n + 3, 2 * n + 3))
        rows[:, 0, :n], rows[:, 0, n : 2 * n], rows[:, 0, 2 * n :] = s, c, x
        idx = np.arange(n)
        rows[:, 1 + idx, idx] = c
        rows[:, 1 + idx, n + idx] = -s
        rows[:, n + 1, :n], rows[:, n + 1, n : 2 * n] = c * dq, -s * dq
        rows[:, n + 2, :n], rows[:, n + 2, n : 2 * n] = -s * dq * dq, -c * dq * dq
        out = forward_directional(self.net, rows, n + 1)  # (K, n + 3, L)
        return out[:, 0], np.ascontiguousarray(np.swapaxes(out[:, 1 : n + 1], 1, 2)), out[:, -1]


_SQRT2 = math.sqrt(2.0)
# [ω]×ᵀ (flattened, row-major) = ω @ _SKEW_T: row m of [ω]×ᵀ is ω × e_m, so r @ [ω]×ᵀ = ω × r.
_SKEW_T = np.zeros((3, 9))
for _m in range(3):
    for _c in range(3):
        if _m != _c:
            _SKEW_T[3 - _m - _c, 3 * _m + _c] = 1.0 if (_c - _m) % 3 == 1 else -1.0


class _NetGroup(StackedDirectionalMLP):
    """Links whose networks share their widths: the core's stacked forward-mode kernel
    (:class:`~boundary_learn.export.tanh_core.StackedDirectionalMLP`) and their link indices."""

    def __init__(self, links: np.ndarray, nets: list[MLPWeights]) -> None:
        super().__init__(nets)
        self.links = links


def _ancestor_weights(par: np.ndarray) -> np.ndarray:
    """(n, n): 1 on the diagonal, 2 where column b is a strict ancestor of row a (FK order)."""
    n = len(par)
    anc2 = np.eye(n)
    for p in range(n):
        a = int(par[p])
        while a >= 0:
            anc2[p, a] = 2.0
            a = int(par[a])
    return anc2


def _net_groups(nets: list[MLPWeights]) -> list[_NetGroup]:
    """The link networks grouped by their widths (each must take the 3 point coordinates)."""
    groups: dict[tuple[int, ...], list[int]] = {}
    for i, net in enumerate(nets):
        if net.n_in != 3:
            raise ModelFileError(f"structured JSDF: link {i} network must take 3 inputs")
        groups.setdefault(tuple(net.widths), []).append(i)
    return [_NetGroup(np.asarray(ix), [nets[i] for i in ix]) for ix in groups.values()]


class _DirectionalKernel:
    """Single-q value, q-gradient and directional curvature of a :class:`StructuredJSDF`.

    Everything that does not depend on (q, q̇, x) is precomputed: the forward kinematics with
    fixed (and locked) joints collapsed into constant transforms, the topological order of the
    actuated joints, the chain and ancestor masks, and the stacked network weights. Scratch arrays
    (and the views into them) are made once per thread and number of points K, so a call is a
    short, fixed sequence of small numpy calls on contiguous blocks. Joint quantities are kept in
    *FK order* (actuated joints sorted along the tree); per-point arrays are laid out (K, n, 3)
    and (K, L, 3), network activations as (K, L, width). The kernel is a snapshot of the model
    at construction (tree, networks, base); the model's arrays are not re-read per call.
    """

    def __init__(self, model: StructuredJSDF) -> None:
        tree = model.tree
        n, n_l = model.n_joints, model.n_links
        self.n, self.n_l = n, n_l
        jl = model.joint_link
        order = np.argsort(jl, kind="stable")  # FK position → joint index
        self.order = order
        self.pos = np.argsort(order)  # joint index → FK position
        self.identity = bool(np.array_equal(order, np.arange(n)))
        link_pos = {int(jl[j]): int(self.pos[j]) for j in range(n)}
        k1, k2 = tree.motion_basis[:2]
        try:
            anchor, const, pre, par = anchor_frames(tree, link_pos, n)
        except ValueError as e:
            raise ModelFileError(str(e)) from None
        jlo = jl[order]
        # local_p = pre_p · M(θ_p) = [1, a, b] · [pre, pre K₁, pre K₂]  (one batched product)
        self.basis = np.stack([pre, pre @ k1[jlo], pre @ k2[jlo]], axis=1).reshape(n, 3, 16)
        self.par = par
        self.offset = tree.offset[jlo].astype(np.float64)
        self.has_offset = bool(np.any(self.offset != 0.0))
        jt = tree.joint_type[jlo]
        self.pri = np.flatnonzero(jt == PRISMATIC)
        self.has_pri = bool(self.pri.size > 0)
        rev = (jt == REVOLUTE).astype(np.float64)
        axis = np.ascontiguousarray(tree.axis[jlo])[:, :, None]  # (n, 3, 1)
        # [ωⱼ]×ᵀ (flattened) = vec(pose_j) · G_j with ωⱼ = Rⱼaⱼ: G_j[(c, d), e] = aⱼ[d] E[c, e]
        # (E = _SKEW_T; rows of the 4×4 pose outside R are 0; prismatic joints: G = 0, no ω × r).
        skew = np.zeros((n, 4, 4, 9))
        skew[:, :3, :3, :] = (axis[:, None, :, :] * _SKEW_T[None, :, None, :]
                              * rev[:, None, None, None])
        self.skew = skew.reshape(n, 16, 9)
        self.axis_pri = axis[self.pri]
        lidx = np.asarray(model.link_idx, dtype=np.int64)
        self.link_anchor = (anchor[lidx] + 1).astype(np.intp)  # row in the pose buffer
        # Link pose and far-field base centre in one product: pose_anchor · [F | F (c, 1)].
        base = model.base
        chom = np.concatenate([base[:, :3], np.ones((n_l, 1))], axis=1)[:, :, None]
        self.link_const = np.concatenate([const[lidx], const[lidx] @ chom], axis=2)  # (L, 4, 5)
        mask = model.mask[:, order]
        self.mask = mask
        self.neg_mask = -mask
        self.neg_sqrt2_mask = -_SQRT2 * mask
        self.anc2 = _ancestor_weights(par)
        # Far-field base b(p) = √(|p − c|² + δ²) − r on the links with δ > 0.
        self.has_base = model.has_base
        self.base_all = bool(np.all(model.base_on > 0))
        self.base_on = model.base_on
        self.base_d2 = np.where(model.base_on > 0, base[:, 3] ** 2, 1.0)  # 1: no 1/0 when off
        self.base_r = base[:, 4] * model.base_on
        self.groups = _net_groups(model.nets)  # by widths (one group for the shipped models)
        self.one_group = len(self.groups) == 1
        bo = np.empty(n_l)
        for g in self.groups:
            bo[g.links] = g.bo
        self.bo_r = bo - self.base_r  # output bias and −r of the base
        self._tls = threading.local()

    # -- scratch ------------------------------------------------------------------------------

    def _fk_scratch(self) -> SimpleNamespace:
        n, n_l = self.n, self.n_l
        f = SimpleNamespace()
        f.coeff = np.zeros((n, 1, 3))
        f.coeff[:, 0, 0] = 1.0
        f.sin = f.coeff[:, 0, 1]
        f.cos = f.coeff[:, 0, 2]
        f.local = np.empty((n, 1, 16))
        loc = f.local.reshape(n, 4, 4)
        f.pose = np.empty((n + 1, 4, 4))  # row 0: world; row p + 1: moved frame of joint p
        f.pose[0] = np.eye(4)
        f.chain = [(f.pose[int(self.par[p]) + 1], loc[p], f.pose[p + 1]) for p in range(n)]
        f.rot = f.pose[1:, :3, :3]
        f.org = f.pose[1:, :3, 3]  # joint origins oⱼ (n, 3)
        f.tl = np.empty((n_l, 4, 5))  # [Rᵢ tᵢ cʷᵢ]
        f.r = f.tl[:, :3, :3]
        f.t = f.tl[:, :3, 3]
        f.cw = f.tl[:, :3, 4]  # far-field base centre in the world, cʷ = tᵢ + Rᵢcᵢ
        f.pose16 = f.pose[1:].reshape(n, 1, 16)
        f.bt = np.empty((n, 3, 3))  # [ωⱼ]×ᵀ (0 for prismatic), so that r @ [ω]×ᵀ = ω × r
        f.bt9 = f.bt.reshape(n, 1, 9)
        f.k = {}
        return f

    def _k_scratch(self, k: int) -> SimpleNamespace:
        n, n_l = self.n, self.n_l
        s = SimpleNamespace()
        for name in ("r", "u", "v", "qq", "tt"):
            setattr(s, name, np.empty((k, n, 3)))
        s.r_t, s.u_t, s.qq_t, s.tt_t = (a.transpose(1, 0, 2) for a in (s.r, s.u, s.qq, s.tt))
        s.u_tt = s.u.transpose(0, 2, 1)  # (K, 3, n)
        s.maskq = np.empty((n_l, n))
        s.tsum = np.empty((k, n_l, 3))
        s.d = np.empty((k, n_l, 3))
        s.ub = np.empty((k, n_l, 3))
        s.sb, s.inv, s.ud, s.zz = (np.empty((k, n_l)) for _ in range(4))
        s.inv3 = s.inv[..., None]
        # Curvature terms summed in one product: c = cw · [gw·Σ, per-layer network terms, base].
        if self.one_group:
            n_h = len(self.groups[0].widths)
            s.terms = np.zeros((n_h + 2, k, n_l))
            s.cw = np.array([1.0] + [-1.0] * n_h + [1.0])
            s.grp = [self.groups[0].scratch(k, s.terms[1 : n_h + 1])]
        else:
            s.terms = np.zeros((3, k, n_l))
            s.cw = np.ones(3)
            s.grp = [g.scratch(k) for g in self.groups]
        s.terms2 = s.terms.reshape(len(s.cw), -1)
        return s

    def _scratch(self, k: int) -> tuple[SimpleNamespace, SimpleNamespace]:
        f = getattr(self._tls, "fk", None)
        if f is None:
            f = self._tls.fk = self._fk_scratch()
        s = f.k.get(k)
        if s is None:
            s = f.k[k] = self._k_scratch(k)
        return f, s

    # -- evaluation ---------------------------------------------------------------------------

    def _fk(self, f: SimpleNamespace, q: np.ndarray) -> None:
        """Poses of the joints' moved frames and of the JSDF links; world axes; [ω]×ᵀ."""
        th = q if self.identity else q[self.order]
        if self.has_offset:
            th = th + self.offset
        np.sin(th, out=f.sin)
        np.cos(th, out=f.cos)
        np.subtract(1.0, f.cos, out=f.cos)
        if self.has_pri:
            f.sin[self.pri] = th[self.pri]
        mm = np.matmul
        mm(f.coeff, self.basis, out=f.local)
        for a, b, o in f.chain:
            mm(a, b, out=o)
        mm(f.pose[self.link_anchor], self.link_const, out=f.tl)
        mm(f.pose16, self.skew, out=f.bt9)

    def run(self, q: np.ndarray, dq: np.ndarray,
            x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K, L) Γ, (K, L, n) ∂Γ/∂q, (K, L) q̇ᵀ∂²Γ/∂q²q̇ for validated q, dq (n,), x (K, 3)."""
        k = x.shape[0]
        f, s = self._scratch(k)
        self._fk(f, q)
        mm, mul, sub = np.matmul, np.multiply, np.subtract
        dqp = dq if self.identity else dq[self.order]
        xk = x[:, None, :]
        # Per point: Uⱼ = ωⱼ × (x − oⱼ) (ωⱼ for prismatic), Vⱼ = q̇ⱼ Uⱼ — laid out (K, n, 3).
        sub(xk, f.org, out=s.r)
        mm(s.r_t, f.bt, out=s.u_t)
        if self.has_pri:
            s.u[:, self.pri] += (f.rot[self.pri] @ self.axis_pri)[:, :, 0]
        mul(s.u, dqp[:, None], out=s.v)
        # Second-order chain term: Σₐ Mᵢₐ q̇ₐ ωₐ × (Vₐ + 2 Σ_{b ancestor of a} V_b).
        mm(self.anc2, s.v, out=s.qq)
        mm(s.qq_t, f.bt, out=s.tt_t)
        mul(self.mask, dqp, out=s.maskq)
        mm(s.maskq, s.tt, out=s.tsum)
        if self.one_group:
            b = s.grp[0]
            sub(xk, f.t, out=b.xt)
            mm(self.neg_sqrt2_mask, s.v, out=b.zeta)  # ζ = √2 ṗʷ, ṗʷ = −Σⱼ Mᵢⱼ Vⱼ
            val, gw = self.groups[0].run(b, f.r)
            zeta = b.zeta
        else:
            xt = xk - f.t
            zeta = self.neg_sqrt2_mask @ s.v
            shape = (k, self.n_l)
            val, gw = np.empty(shape), np.empty((*shape, 3))
            for g, b in zip(self.groups, s.grp, strict=True):
                b.xt[...] = xt[:, g.links]
                b.zeta[...] = zeta[:, g.links]
                val[:, g.links], gw[:, g.links] = g.run(b, f.r[g.links])
                s.terms[1][:, g.links] = -b.yq.sum(axis=0)
        val = val + self.bo_r
        if self.has_base:
            # b = √(|x − cʷ|² + δ²) − r, cʷ = t + Rc; ∇ₓb = u = (x − cʷ)/s_b;
            # ṗʷᵀ∇²ₓb ṗʷ = (|ṗʷ|² − (u·ṗʷ)²)/s_b = (|ζ|² − (u·ζ)²)/(2 s_b).
            sb, inv, u = s.sb, s.inv, s.ub
            sub(xk, f.cw, out=s.d)
            np.vecdot(s.d, s.d, out=sb)
            np.add(sb, self.base_d2, out=sb)
            np.sqrt(sb, out=sb)
            np.divide(0.5, sb, out=inv)
            if not self.base_all:
                sb *= self.base_on
                inv *= self.base_on
            val += sb
            mul(s.d, s.inv3, out=u)
            u += u  # u = (x − cʷ)/s_b
            gw = gw + u
            ud, zz = np.vecdot(u, zeta, out=s.ud), np.vecdot(zeta, zeta, out=s.zz)
            mul(ud, ud, out=ud)
            sub(zz, ud, out=zz)
            mul(zz, inv, out=s.terms[-1])
        np.vecdot(gw, s.tsum, out=s.terms[0])
        c = (s.cw @ s.terms2).reshape(k, self.n_l)
        # ∂Γᵢ/∂qⱼ = −gwᵢ·Uⱼ Mᵢⱼ: (K, L, n).
        grad = mm(gw, s.u_tt)
        grad *= self.neg_mask
        if not self.identity:
            grad = grad[..., self.pos]
        return val, grad, c


def structured_arrays(tree: KinematicTree, nets: list[MLPWeights],
                      base: np.ndarray | None = None) -> dict[str, np.ndarray]:
    arrays = dict(tree.to_arrays())
    if base is not None:
        arrays["base"] = np.asarray(base, dtype=np.float64)
    for i, net in enumerate(nets):
        arrays.update(mlp_to_arrays(net, prefix=f"link{i}/"))
    return arrays


def jsdf_from_file(meta: dict[str, Any], arrays: dict[str, np.ndarray],
                   path: Path | None) -> JSDFModel:
    form = meta.get("form")
    if form == "structured":
        tree = tree_from_arrays(arrays, meta)
        nets = [mlp_from_arrays(arrays, prefix=f"link{i}/") for i in range(len(meta["link_names"]))]
        return StructuredJSDF(meta, tree, nets, path, base=arrays.get("base"))
    if form == "monolithic":
        return MonolithicJSDF(meta, mlp_from_arrays(arrays), path)
    raise ModelFileError(f"{path}: unknown JSDF form {form!r}")
