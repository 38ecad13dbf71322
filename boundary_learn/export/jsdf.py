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
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn.export.evaluators import BoundaryModel, mlp_from_arrays, mlp_to_arrays
from boundary_learn.export.mlp import (
    MLPWeights,
    StackedMLP,
    mlp_evaluate,
    mlp_value,
    stacked_evaluate,
)
from boundary_learn.export.modelfile import ModelFileError
from boundary_learn.robot.kinematics import PRISMATIC, REVOLUTE, KinematicTree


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


class JSDFModel(BoundaryModel):
    """Base of the JSDF evaluators. ``Q`` (B, n) with ``X`` (B, 3), or q (n,) with x (3,)."""

    kind = "jsdf"
    form = ""

    def __init__(self, meta: dict[str, Any], path: Path | None = None) -> None:
        super().__init__(meta, path)
        self.link_names: list[str] = list(meta["link_names"])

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
            raise ModelFileError("structured JSDF does not support mimic joints in q")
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
