"""Relative poses of link pairs and their exact q-derivatives (numpy, float64, torch-free).

The signed distance of two rigid links a and b depends on q only through their **relative
pose** T_ab(q) = T_a(q)⁻¹ T_b(q) (4×4, metres). :class:`PairKinematics` evaluates T_ab for a set
of pairs with its first and second derivatives in closed form, for the pairwise SCA form
(:mod:`boundary_learn.export.pairwise`).

Math
----
Every moving joint i of the tree (a link whose joint is revolute or prismatic and whose value
depends on q) moves as T_i = F_i exp(θ_i K_i), K_i the joint's generator in its own frame
([axis]× for revolute, the axis as a translation for prismatic). Its world twist is
X_i = T_i K_i T_i⁻¹ (exp(θK) commutes with K), and θ = M q + offset with M (L, n) the
actuation matrix (1 for a joint's own coordinate, the multiplier for a mimic joint).

For a pair, J_a are the moving joints above a but not above b and J_b those above b but not above
a (joints above both move the pair rigidly and drop out exactly, so T_ab's gradient is *exactly*
zero for them). With the twists in a's frame, Y_i = T_a⁻¹ X_i T_a:

* ∂T_ab/∂θ_i = s_i Y_i T_ab, with s_i = +1 on J_b and −1 on J_a;
* ∂²T_ab/∂θ_i∂θ_j = C_ij T_ab with C_ij = Y_e Y_l (both in J_b, e the joint nearer the root),
  Y_l Y_e (both in J_a), −Y_i Y_j (i ∈ J_a, j ∈ J_b; symmetric).

Along a joint velocity θ̇ = M q̇ this gives Ṫ_ab = Ω T_ab with Ω = Σ s_i θ̇_i Y_i, and
T̈_ab = S T_ab with S = Σ_{l∈J_b} θ̇_l (2 W_l + θ̇_l Y_l) Y_l + Σ_{l∈J_a} θ̇_l Y_l (θ̇_l Y_l + 2 W_l)
− 2 Ω_a Ω_b, where W_l is the sum of θ̇_e Y_e over the joints e before l on the same side and
Ω_a, Ω_b the side sums: O(n) products, no Hessian formed.

Features: the pair's input is the top three rows of T_ab, flattened row-major (12 numbers: R_ab
then t_ab per row), so their derivatives are the same rows of the matrices above.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from boundary_learn.robot.kinematics import FIXED, PRISMATIC, KinematicTree

__all__ = ["N_FEATURES", "PairKinematics"]

#: Features per pair: the top 3×4 block of T_ab, row-major.
N_FEATURES = 12


def _ancestors(tree: KinematicTree, link: int) -> list[int]:
    """Links on the root path of ``link`` (root first), itself included."""
    out = []
    i = link
    while i >= 0:
        out.append(i)
        i = int(tree.parent[i])
    return out[::-1]


class PairKinematics:
    """Relative poses T_ab(q) of link pairs with exact first/second q-derivatives.

    Args:
        tree: the robot's :class:`~boundary_learn.robot.kinematics.KinematicTree`.
        pairs: (a, b) tree link indices per pair.
        n_q: number of actuated coordinates.

    Attributes:
        chain_q: per pair, the sorted indices of q the pair depends on.
    """

    def __init__(self, tree: KinematicTree, pairs: Sequence[tuple[int, int]], n_q: int) -> None:
        self.tree = tree
        self.pairs = [(int(a), int(b)) for a, b in pairs]
        self.n_q = int(n_q)
        nl = tree.n_links
        moving = np.array([
            tree.joint_type[i] != FIXED and (tree.q_index[i] >= 0 or tree.mimic_index[i] >= 0)
            for i in range(nl)], dtype=bool)
        act = np.zeros((nl, self.n_q))
        for i in range(nl):
            if tree.q_index[i] >= 0:
                act[i, tree.q_index[i]] += 1.0
            if tree.mimic_index[i] >= 0:
                act[i, tree.mimic_index[i]] += tree.mimic_multiplier[i]
        self.act = act  # (L, n): θ̇ = act @ q̇
        k1 = np.zeros((nl, 4, 4))
        for i in range(nl):
            x, y, z = tree.axis[i]
            if tree.joint_type[i] == PRISMATIC:
                k1[i, :3, 3] = tree.axis[i]
            elif tree.joint_type[i] != FIXED:
                k1[i, :3, :3] = [[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]
        self._k1 = k1
        ja, jb = [], []
        for a, b in self.pairs:
            an = [i for i in _ancestors(tree, a) if moving[i]]
            bn = [i for i in _ancestors(tree, b) if moving[i]]
            ja.append([i for i in an if i not in bn])
            jb.append([i for i in bn if i not in an])
        self.na = max([len(j) for j in ja] + [1])
        self.nb = max([len(j) for j in jb] + [1])
        p = len(self.pairs)
        # padded joint-link indices and masks (padding: link 0 with mask 0)
        self.ja = np.zeros((p, self.na), dtype=np.int64)
        self.jb = np.zeros((p, self.nb), dtype=np.int64)
        self.ma = np.zeros((p, self.na))
        self.mb = np.zeros((p, self.nb))
        for k in range(p):
            self.ja[k, :len(ja[k])] = ja[k]
            self.ma[k, :len(ja[k])] = 1.0
            self.jb[k, :len(jb[k])] = jb[k]
            self.mb[k, :len(jb[k])] = 1.0
        self.ia = np.array([a for a, _ in self.pairs], dtype=np.int64)
        self.ib = np.array([b for _, b in self.pairs], dtype=np.int64)
        # all joints of a pair, J_a then J_b, with signs: (P, nj)
        self.joints = np.concatenate([self.ja, self.jb], axis=1)
        self.sign = np.concatenate([-self.ma, self.mb], axis=1)
        self.chain_q = [sorted({int(c) for i in ja[k] + jb[k]
                                for c in np.flatnonzero(act[i])}) for k in range(p)]
        # (P, nj, n) pair joint → q actuation (zero rows for padding)
        self.jact = act[self.joints] * np.abs(self.sign)[:, :, None]

    @property
    def n_pairs(self) -> int:
        return len(self.pairs)

    # ------------------------------------------------------------------ building blocks
    def _poses(self, qb: np.ndarray) -> np.ndarray:
        return self.tree.forward(qb)  # (B, L, 4, 4)

    def _frames(self, qb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(T_ab (B,P,4,4), Y of J_a (B,P,na,4,4), Y of J_b (B,P,nb,4,4)) at qb (B, n)."""
        t = self._poses(qb)
        ta_inv = _inv(t[:, self.ia])  # (B, P, 4, 4)
        tab = ta_inv @ t[:, self.ib]
        return tab, self._twists(t, ta_inv, self.ja), self._twists(t, ta_inv, self.jb)

    def _twists(self, t: np.ndarray, ta_inv: np.ndarray, joints: np.ndarray) -> np.ndarray:
        g = ta_inv[:, :, None] @ t[:, joints]  # (B, P, nj, 4, 4): T_a⁻¹ T_i
        return g @ self._k1[joints] @ _inv(g)

    # ------------------------------------------------------------------ public
    def features(self, q: np.ndarray) -> np.ndarray:
        """(B, P, 12) relative-pose features at q (B, n)."""
        t = self._poses(np.atleast_2d(q))
        tab = _inv(t[:, self.ia]) @ t[:, self.ib]
        return tab[..., :3, :].reshape(tab.shape[0], self.n_pairs, N_FEATURES)

    def joint_derivatives(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(features (B, P, 12), ∂features/∂θ per pair joint (B, P, nj, 12)), from twist
        vectors: with joint i's world twist (ω, v) (revolute ω = R_i a_i, v = −ω × p_i;
        prismatic ω = 0, v = R_i a_i), its twist in a's frame is ω' = R_aᵀ ω,
        v' = R_aᵀ(ω × p_a + v), and ∂T_ab/∂θ_i = s_i [ω'× R_ab | ω' × t_ab + v']."""
        qb = np.atleast_2d(q)
        t = self._poses(qb)
        rot, pos = t[..., :3, :3], t[..., :3, 3]
        ax = np.einsum("blij,lj->bli", rot, self.tree.axis)  # world joint axes (B, L, 3)
        rev = self.tree.joint_type == 1
        w = ax * rev[None, :, None]
        v = np.where(rev[None, :, None], -_cross(w, pos), ax)
        ra, pa = rot[:, self.ia], pos[:, self.ia]  # (B, P, 3, 3), (B, P, 3)
        tab = _inv(t[:, self.ia]) @ t[:, self.ib]
        wj, vj = w[:, self.joints], v[:, self.joints]  # (B, P, nj, 3)
        wa = wj @ ra  # rows: (R_aᵀ ω)ᵀ
        va = (_cross(wj, pa[:, :, None]) + vj) @ ra
        rab, tab_t = tab[:, :, :3, :3], tab[:, :, :3, 3]
        b, p, nj = wj.shape[:3]
        d = np.empty((b, p, nj, 3, 4))
        for k in range(3):
            d[..., :, k] = _cross(wa, rab[:, :, None, :, k])
        d[..., :, 3] = _cross(wa, tab_t[:, :, None]) + va
        d *= self.sign[None, :, :, None, None]
        return tab[..., :3, :].reshape(b, p, N_FEATURES), d.reshape(b, p, nj, N_FEATURES)

    def jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(features (B, P, 12), ∂features/∂q (B, P, 12, n))."""
        f, dth = self.joint_derivatives(q)
        return f, np.swapaxes(dth, -1, -2) @ self.jact

    def hessian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(features (B,P,12), Jacobian (B,P,12,n), Hessian (B,P,12,n,n)) at q (B, n)."""
        qb = np.atleast_2d(q)
        tab, ya, yb = self._frames(qb)
        b, p = tab.shape[:2]
        na, nb = self.na, self.nb
        y = np.concatenate([ya, yb], axis=2)  # (B, P, nj, 4, 4), unsigned
        s = self.sign
        nj = na + nb
        yy = y[:, :, :, None] @ y[:, :, None, :]  # (B, P, i, j): Y_i Y_j
        c = np.empty_like(yy)
        idx = np.arange(nj)
        side_b = idx >= na
        for i in range(nj):
            for j in range(nj):
                if side_b[i] and side_b[j]:
                    c[:, :, i, j] = yy[:, :, min(i, j), max(i, j)]
                elif not side_b[i] and not side_b[j]:
                    c[:, :, i, j] = yy[:, :, max(i, j), min(i, j)]
                elif not side_b[i]:
                    c[:, :, i, j] = -yy[:, :, i, j]
                else:
                    c[:, :, i, j] = -yy[:, :, j, i]
        mask = np.abs(s)
        c = c * (mask[:, :, None] * mask[:, None, :])[None, :, :, :, None, None]
        h = (c @ tab[:, :, None, None])[..., :3, :].reshape(b, p, nj, nj, N_FEATURES)
        d = ((y * s[None, :, :, None, None]) @ tab[:, :, None])[..., :3, :]
        dfd = d.reshape(b, p, nj, N_FEATURES)
        jq = np.einsum("bpjf,pjn->bpfn", dfd, self.jact)
        hq = np.einsum("bpijf,pin,pjm->bpfnm", h, self.jact, self.jact)
        return tab[..., :3, :].reshape(b, p, N_FEATURES), jq, hq

    def directional(self, q: np.ndarray, dq: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """At one q (n,) along q̇ (n,): features f (P, 12), ∂f/∂q (P, 12, n), ḟ (P, 12) and
        f̈ = q̇ᵀ∇²f q̇ (P, 12)."""
        tab, ya, yb = self._frames(q[None])
        tab, ya, yb = tab[0], ya[0], yb[0]
        p = tab.shape[0]
        th = self.act @ dq  # (L,) joint rates
        ta = th[self.ja] * self.ma  # (P, na)
        tb = th[self.jb] * self.mb
        va = ta[:, :, None, None] * ya  # θ̇ Y per joint
        vb = tb[:, :, None, None] * yb
        om_a, om_b = va.sum(axis=1), vb.sum(axis=1)
        wa = np.cumsum(va, axis=1) - va  # exclusive prefix sums
        wb = np.cumsum(vb, axis=1) - vb
        s_b = ((2.0 * wb + vb) @ vb).sum(axis=1)
        s_a = (va @ (va + 2.0 * wa)).sum(axis=1)
        big_s = s_a + s_b - 2.0 * (om_a @ om_b)
        omega = om_b - om_a
        f = tab[:, :3, :].reshape(p, N_FEATURES)
        fd = (omega @ tab)[:, :3, :].reshape(p, N_FEATURES)
        fdd = (big_s @ tab)[:, :3, :].reshape(p, N_FEATURES)
        y = np.concatenate([ya, yb], axis=1) * self.sign[:, :, None, None]
        d = (y @ tab[:, None])[:, :, :3, :].reshape(p, -1, N_FEATURES)
        jq = np.einsum("pjf,pjn->pfn", d, self.jact)
        return f, jq, fd, fdd


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (broadcasting), without np.cross's overhead."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _inv(t: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4)."""
    out = np.zeros_like(t)
    r = t[..., :3, :3]
    rt = np.swapaxes(r, -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -(rt @ t[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


class DirectionalPairKernel:
    """The control-loop path of :meth:`PairKinematics.directional` for one q: the same math,
    with the per-call index arithmetic precomputed and fewer, larger numpy operations.

    ``__call__(q, dq)`` returns (f (P, 12), ḟ (P, 12), f̈ (P, 12), the pair twists Y (P, nj, 4,
    4)); the q-gradient of a function of f with feature gradient g_f is :meth:`grad_q`."""

    def __init__(self, kin: PairKinematics) -> None:
        t = kin.tree
        self.kin = kin
        self.na = kin.na
        k1, k2, rev, pri = t.motion_basis
        self.k1, self.k2 = k1, k2
        self.rev, self.pri = rev, pri
        self.origin = t.origin
        self.parent = [int(p) for p in t.parent]
        self.kj = kin._k1  # joint generators (L, 4, 4)
        self.joints = kin.joints
        self.sign = kin.sign
        self.absign = np.abs(kin.sign)
        self.jact = kin.jact  # (P, nj, n)
        self.act = kin.act  # (L, n)
        self.offset = t.offset
        self.ia, self.ib = kin.ia, kin.ib
        self.n_links = t.n_links
        # The twists Y = T_a⁻¹ X_j T_a depend on (a, j) only: computed once per distinct a link
        # and moving joint, then gathered per pair (Panda: 3 × 7 products instead of 18 × 9).
        self.a_links, a_of_pair = np.unique(kin.ia, return_inverse=True)
        self.moving = np.unique(kin.joints[self.absign > 0]) if self.absign.any() else \
            np.zeros(1, dtype=np.int64)
        pos = {int(j): k for k, j in enumerate(self.moving)}
        jpos = np.array([[pos.get(int(j), 0) for j in row] for row in kin.joints],
                        dtype=np.int64)
        self._ga = np.broadcast_to(a_of_pair[:, None], jpos.shape)
        self._gj = jpos
        self.kj_m = self.kj[self.moving]

    def poses(self, q: np.ndarray) -> np.ndarray:
        th = self.offset + self.act @ q
        a = np.where(self.rev, np.sin(th), np.where(self.pri, th, 0.0))
        b = np.where(self.rev, 1.0 - np.cos(th), 0.0)
        local = self.origin @ (np.eye(4) + a[:, None, None] * self.k1
                               + b[:, None, None] * self.k2)
        world = np.empty_like(local)
        world[0] = local[0]
        par = self.parent
        for i in range(1, self.n_links):
            np.matmul(world[par[i]], local[i], out=world[i])
        return world

    def __call__(self, q: np.ndarray, dq: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        t = self.poses(q)
        ti = _inv(t)
        mv = self.moving
        x = t[mv] @ self.kj_m @ ti[mv]  # world twists of the moving joints (M, 4, 4)
        al = self.a_links
        ya = ti[al][:, None] @ x[None] @ t[al][:, None]  # (A, M, 4, 4) in each a's frame
        y = ya[self._ga, self._gj]  # (P, nj, 4, 4)
        tab = ti[self.ia] @ t[self.ib]
        thd = self.act @ dq
        v = (thd[self.joints] * self.sign)[:, :, None, None] * y  # signed θ̇ Y
        na = self.na
        va, vb = -v[:, :na], v[:, na:]  # unsigned θ̇ Y per side
        om_a, om_b = va.sum(axis=1), vb.sum(axis=1)
        wa = np.cumsum(va, axis=1) - va
        wb = np.cumsum(vb, axis=1) - vb
        big_s = ((va @ (va + 2.0 * wa)).sum(axis=1) + ((2.0 * wb + vb) @ vb).sum(axis=1)
                 - 2.0 * (om_a @ om_b))
        p = tab.shape[0]
        f = tab[:, :3, :].reshape(p, N_FEATURES)
        fd = ((om_b - om_a) @ tab)[:, :3, :].reshape(p, N_FEATURES)
        fdd = (big_s @ tab)[:, :3, :].reshape(p, N_FEATURES)
        self._y, self._tab = y, tab
        return f, fd, fdd, y

    def grad_q(self, gf: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(P, n) q-gradients of per-pair functions with feature gradients gf (P, 12), from the
        last call's twists y: ∂h/∂θ_j = s_j ⟨G, Y_j T_ab⟩ = s_j ⟨Y_j, G T_abᵀ⟩ (Frobenius), G
        the 3×4 feature gradient padded to 4×4 — one product per pair instead of per joint."""
        p = gf.shape[0]
        g4 = np.zeros((p, 4, 4))
        g4[:, :3, :] = gf.reshape(p, 3, 4)
        m = g4 @ np.swapaxes(self._tab, -1, -2)  # (P, 4, 4)
        gth = np.einsum("pjab,pab->pj", y, m) * self.sign
        return (gth[:, None, :] @ self.jact)[:, 0]
