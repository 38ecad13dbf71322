"""Joint-space signed distance evaluators Γᵢ(q, x) (metres; negative inside link i), numpy only.

Two forms, both C² in q and x:

``structured``
    Γᵢ(q, x) = sdfᵢ(pᵢ),  pᵢ = Tᵢ(q)⁻¹ x  — a Tanh MLP SDF per link in its own frame, composed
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
from boundary_learn.export.mlp import MLPWeights, mlp_evaluate, mlp_value
from boundary_learn.export.modelfile import ModelFileError
from boundary_learn.robot.kinematics import PRISMATIC, REVOLUTE, KinematicTree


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

    def value(self, q: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(B, L) signed distances (m) — (L,) for a single q and x."""
        qb, xb, single = self._qx(q, x)
        v = self._all(qb, xb, 0)[0]
        return v[0] if single else v

    def gradient(self, q: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(B, L, n) ∂Γ/∂q."""
        qb, xb, single = self._qx(q, x)
        g = self._all(qb, xb, 1)[1]
        return g[0] if single else g

    def gradient_x(self, q: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(B, L, 3) ∂Γ/∂x."""
        qb, xb, single = self._qx(q, x)
        gx = self._all(qb, xb, 1)[3]
        return gx[0] if single else gx

    def hessian(self, q: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(B, L, n, n) ∂²Γ/∂q²."""
        return self.evaluate(q, x)[2]

    def evaluate(self, q: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Γ, ∂Γ/∂q, ∂²Γ/∂q²): (B, L), (B, L, n), (B, L, n, n) — unbatched for q (n,), x (3,)."""
        qb, xb, single = self._qx(q, x)
        v, g, h, _ = self._all(qb, xb, 2)
        return (v[0], g[0], h[0]) if single else (v, g, h)


class StructuredJSDF(JSDFModel):
    """Per-link SDF networks composed with analytic FK (see module docstring)."""

    form = "structured"

    def __init__(self, meta: dict[str, Any], tree: KinematicTree, nets: list[MLPWeights],
                 path: Path | None = None) -> None:
        super().__init__(meta, path)
        self.tree = tree
        self.nets = nets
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

    def _all(self, qb: np.ndarray, xb: np.ndarray, order: int) -> tuple[np.ndarray, ...]:
        bsz, n = qb.shape
        tf = self.tree.forward(qb)  # (B, Lt, 4, 4)
        L = self.n_links
        val = np.empty((bsz, L))
        grad = np.zeros((bsz, L, n)) if order >= 1 else None
        gx = np.zeros((bsz, L, 3)) if order >= 1 else None
        hess = np.zeros((bsz, L, n, n)) if order >= 2 else None
        if order >= 1:
            jt = tf[:, self.joint_link]  # (B, n, 4, 4) child-link poses of the joints
            ax_local = self.tree.axis[self.joint_link]  # (n, 3)
            w = np.einsum("bjik,jk->bji", jt[..., :3, :3], ax_local)  # world axes (B, n, 3)
            r = xb[:, None, :] - jt[..., :3, 3]
            u = np.where(self.revolute[None, :, None], np.cross(w, r), w)  # (B, n, 3)
        for i, li in enumerate(self.link_idx):
            rot = tf[:, li, :3, :3]
            p = np.einsum("bki,bk->bi", rot, xb - tf[:, li, :3, 3])
            y, gp, hp = mlp_evaluate(self.nets[i], p, order=order)
            val[:, i] = y[:, 0]
            if order == 0:
                continue
            assert gp is not None and grad is not None and gx is not None
            gwv = np.einsum("bij,bj->bi", rot, gp[:, 0])  # world gradient (B, 3)
            gx[:, i] = gwv
            m = self.mask[i]
            grad[:, i] = -np.einsum("bi,bji->bj", gwv, u) * m
            if order >= 2:
                assert hp is not None and hess is not None
                jp = -np.einsum("bki,bjk->bij", rot, u) * m  # ∂p/∂q (B, 3, n)
                h1 = np.swapaxes(jp, 1, 2) @ hp[:, 0] @ jp
                a_vec = np.cross(gwv[:, None, :], w) * self.revolute[None, :, None]  # gw × ω_a
                mx = np.einsum("bai,bci->bac", a_vec, u)  # A_a · U_b
                s = np.where(self.later[None], mx, np.swapaxes(mx, 1, 2))
                hess[:, i] = h1 + s * (m[:, None] * m[None, :])
        return val, grad, hess, gx  # type: ignore[return-value]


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


def structured_arrays(tree: KinematicTree, nets: list[MLPWeights]) -> dict[str, np.ndarray]:
    arrays = dict(tree.to_arrays())
    for i, net in enumerate(nets):
        arrays.update(mlp_to_arrays(net, prefix=f"link{i}/"))
    return arrays


def jsdf_from_file(meta: dict[str, Any], arrays: dict[str, np.ndarray],
                   path: Path | None) -> JSDFModel:
    form = meta.get("form")
    if form == "structured":
        tree = tree_from_arrays(arrays, meta)
        nets = [mlp_from_arrays(arrays, prefix=f"link{i}/") for i in range(len(meta["link_names"]))]
        return StructuredJSDF(meta, tree, nets, path)
    if form == "monolithic":
        return MonolithicJSDF(meta, mlp_from_arrays(arrays), path)
    raise ModelFileError(f"{path}: unknown JSDF form {form!r}")
