"""Analytic boundary evaluators with exact derivatives, conforming to the controller's interfaces.

For tests, benchmarks and demos before (or without) trained models; torch-free.

* :class:`TanhMLPSCA` — Γ(q) = γ₁ − γ₂ of a Tanh MLP (the paper's SCA architecture,
  7-80-50-30-10-2 by default) with closed-form gradient and Hessian. With random weights it is a
  smooth stand-in of the right cost, not a model of the robot's geometry.
* :class:`SphereJSDF` — Γᵢ(q, x) = ‖x − pᵢ(q)‖ − ρᵢ: distance from x to a sphere (centre pᵢ fixed
  in link i's frame, radius ρᵢ) for every link, with pᵢ from Pinocchio forward kinematics. C^∞
  away from the centre; exact ∂/∂q and ∂²/∂q².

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

from boundary_learn.control.kinematics import skew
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


class SphereJSDF:
    """Γᵢ(q, x) = ‖x − pᵢ(q)‖ − ρᵢ for one sphere per link (m), exact derivatives in q.

    With u = (pᵢ − x)/‖pᵢ − x‖, Jᵢ = ∂pᵢ/∂q (Pinocchio) and ∂²pᵢ/∂q² (the kinematic Hessian of
    :mod:`~boundary_learn.control.kinematics`, contracted with u in closed form):
    ∇_q Γᵢ = Jᵢᵀu and ∇²_q Γᵢ = (JᵢᵀJᵢ − ∇Γᵢ∇Γᵢᵀ)/‖pᵢ − x‖ + Σ_a u_a ∂²pᵢ,a/∂q².

    Args:
        model: Pinocchio model (q order = the controller's).
        link_names: frames the spheres are attached to (default: Panda link0–7 and hand).
        radii: ρᵢ (m), scalar or per link.
        offsets: (L, 3) sphere centres in the link frames (m); default the frame origins.
    """

    PANDA_LINKS = (
        "panda_link0",
        "panda_link1",
        "panda_link2",
        "panda_link3",
        "panda_link4",
        "panda_link5",
        "panda_link6",
        "panda_link7",
        "panda_hand",
    )

    def __init__(
        self,
        model: Any,
        link_names: Sequence[str] = PANDA_LINKS,
        radii: float | Sequence[float] = 0.06,
        offsets: np.ndarray | None = None,
    ) -> None:
        import pinocchio as pin

        self._pin = pin
        self.model = model.copy() if hasattr(model, "copy") else model
        self._link_names = tuple(link_names)
        L = len(self._link_names)
        off = np.zeros((L, 3)) if offsets is None else np.asarray(offsets, dtype=float)
        self.radii = np.broadcast_to(np.asarray(radii, dtype=float), (L,)).copy()
        self.fids = []
        for name, o in zip(self._link_names, off, strict=True):
            if not self.model.existFrame(name):
                raise ValueError(f"frame {name!r} not in the model")
            f = self.model.frames[self.model.getFrameId(name)]
            placement = f.placement * pin.SE3(np.eye(3), o)
            fr = pin.Frame(f"jsdf_{name}", f.parentJoint, placement, pin.FrameType.OP_FRAME)
            self.fids.append(self.model.addFrame(fr, False))
        self.data = self.model.createData()
        self.joint_names = tuple(self.model.names[i] for i in range(1, self.model.njoints))
        # support mask: joint column k moves frame l iff joint k is an ancestor of its parent joint
        n = self.model.nv
        idx = np.arange(n)
        self._upper = idx[:, None] <= idx[None, :]
        self._mask = np.zeros((L, 1, n))
        for li, fid in enumerate(self.fids):
            for jid in self.model.supports[self.model.frames[fid].parentJoint]:
                if jid > 0:
                    iv = self.model.joints[jid].idx_v
                    self._mask[li, 0, iv : iv + self.model.joints[jid].nv] = 1.0

    @property
    def link_names(self) -> tuple[str, ...]:
        return self._link_names

    def centres(self, q: np.ndarray) -> np.ndarray:
        """(L, 3) sphere centres pᵢ(q) (m)."""
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return np.array([self.data.oMf[f].translation for f in self.fids])

    def _one(self, q: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pin, m, d = self._pin, self.model, self.data
        pin.computeJointJacobians(m, d, q)  # world-frame spatial Jacobian [v_O; ω] of all joints
        pin.updateFramePlacements(m, d)
        p = np.array([d.oMf[f].translation for f in self.fids])  # (L, 3)
        js = d.J
        w = self._mask * js[3:]  # (L, 3, n) joint axes that move each centre
        # velocity of the point p: v_O + ω × p = v_O − [p]× ω
        jv = self._mask * js[:3] - skew(p) @ w
        r = p - x
        dist = np.maximum(np.sqrt(np.einsum("la,la->l", r, r)), 1e-9)
        u = r / dist[:, None]  # ∂‖p − x‖/∂p
        g = (u[:, None, :] @ jv)[:, 0, :]
        H = (np.swapaxes(jv, 1, 2) @ jv - g[:, :, None] * g[:, None, :]) / dist[:, None, None]
        # Σ_a u_a ∂²p_a/∂q_i∂q_j = u·(w_min × v_max) = (u × w_min)·v_max  (kinematic Hessian)
        c = np.swapaxes(skew(u) @ w, 1, 2) @ jv  # c[l, i, j] = (u × w_i)·v_j
        H += np.where(self._upper, c, np.swapaxes(c, 1, 2))
        return dist - self.radii, g, H

    def evaluate(
        self, q: np.ndarray, x: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q (n,), x (3,) → (L,), (L, n), (L, n, n); Q (B, n), X (B, 3) → (B, L), … ."""
        q = np.asarray(q, dtype=np.float64)
        x = np.asarray(x, dtype=np.float64)
        if q.ndim == 1:
            return self._one(q, x)
        outs = [self._one(qi, xi) for qi, xi in zip(q, x, strict=True)]
        return (
            np.stack([o[0] for o in outs]),
            np.stack([o[1] for o in outs]),
            np.stack([o[2] for o in outs]),
        )
