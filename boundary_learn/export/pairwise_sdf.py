"""The composed-SDF pairwise SCA form: surface points of one link through the other's SDF.

For each checked pair p = (a, b) — a the link nearer the root, whose learned signed distance
field s_a(x) (m, in a's frame: a Tanh MLP plus the analytic far-field base
√(|x − c|² + δ²) − r of the structured JSDF, :mod:`boundary_learn.export.jsdf`) is used, and b
the link whose K surface points p_k (b's frame, m) are sampled from its collision mesh — the pair
distance is read at the points moved into a's frame by the relative pose
(:mod:`boundary_learn.export.pair_kinematics`): x_pk(q) = T_ab(q) [p_k; 1]. The boundary is

    Γ(q) = smin_τ over (p, k) of ( s_a(x_pk(q)) − ε_p )
         = smin_τ,p ( smin_τ,k s_a(x_pk) − ε_p )            (log-sum-exp composes)

with per-pair certified margins ε_p (:mod:`boundary_learn.certify.pairwise`). Γ ≤ min over
(p, k), so Γ ≥ 0 ⇒ every pair's point-sampled distance is ≥ ε_p. What ε_p covers: the SDF's
error and the point sampling (a closest point between samples: at a closest pair of points the
SDF's gradient is normal to b's surface, so the sampling error is second order in the point
spacing), both measured against exact per-pair geometry on the pair's level and superlevel sets.

Derivatives are exact through x_pk: ∂x/∂q, ẋ and ẍ are the relative pose's Jacobian and its
first and second directional derivatives applied to [p_k; 1] (x is linear in T_ab).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn.export.base import BoundaryModel, mlp_from_arrays, mlp_to_arrays
from boundary_learn.export.modelfile import ModelFileError
from boundary_learn.export.pair_kinematics import PairKinematics
from boundary_learn.export.pairwise import smooth_min
from boundary_learn.export.tanh_core import MLPWeights, mlp_evaluate, mlp_value, mlp_value_grad
from boundary_learn.robot.kinematics import KinematicTree

__all__ = ["PairwiseSDFModel", "pairwise_sdf_from_file", "surface_points"]


def surface_points(mesh: Any, k: int, seed: int = 0, dense: int = 20000
                   ) -> tuple[np.ndarray, float]:
    """(k points on the mesh surface (k, 3), covering radius m): farthest-point subsampling of
    a dense even surface sample; the covering radius is the largest distance from a dense sample
    point to its nearest chosen point."""
    import trimesh

    rng = np.random.default_rng(seed)
    pts, _ = trimesh.sample.sample_surface(mesh, dense, seed=int(rng.integers(2**31)))
    pts = np.asarray(pts, dtype=np.float64)
    chosen = [int(rng.integers(len(pts)))]
    d = np.linalg.norm(pts - pts[chosen[0]], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(pts - pts[i], axis=1))
    return pts[chosen], float(d.max())


class _SDF:
    """One link's SDF: network + analytic base row (c, δ, r)."""

    def __init__(self, net: MLPWeights, base: np.ndarray) -> None:
        self.net = net
        self.c = np.asarray(base[:3], dtype=np.float64)
        self.delta = float(base[3])
        self.r = float(base[4])
        self.on = self.delta > 0

    def value(self, x: np.ndarray) -> np.ndarray:
        y = mlp_value(self.net, x)[:, 0]
        if self.on:
            dp = x - self.c
            y = y + np.sqrt(np.einsum("ni,ni->n", dp, dp) + self.delta ** 2) - self.r
        return y

    def value_grad(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        y, g = mlp_value_grad(self.net, x)
        if self.on:
            dp = x - self.c
            s = np.sqrt(np.einsum("ni,ni->n", dp, dp) + self.delta ** 2)
            y = y + s - self.r
            g = g + dp / s[:, None]
        return y, g

    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        y, g, h = mlp_evaluate(self.net, x, order=2)
        y, g, h = y[:, 0], g[:, 0], h[:, 0]  # type: ignore[index]
        if self.on:
            dp = x - self.c
            s = np.sqrt(np.einsum("ni,ni->n", dp, dp) + self.delta ** 2)
            u = dp / s[:, None]
            y = y + s - self.r
            g = g + u
            h = h + (np.eye(3)[None] - u[:, :, None] * u[:, None, :]) / s[:, None, None]
        return y, g, h

    def directional(self, x: np.ndarray, xd: np.ndarray, xdd: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(y (N,), ∇ₓy (N, 3), d²y/dt² (N,)) along x(t) with ẋ, ẍ (second-order forward mode)."""
        ws, bs = self.net.weights, self.net.biases
        a, ad, add = x, xd, xdd
        slopes = []
        for w, b in zip(ws[:-1], bs[:-1], strict=True):
            z = a @ w.T + b
            zd = ad @ w.T
            zdd = add @ w.T
            a = np.tanh(z)
            s = 1.0 - a * a
            ad, add = s * zd, -2.0 * a * s * zd * zd + s * zdd
            slopes.append(s)
        wo = ws[-1][0]
        y = a @ wo + bs[-1][0]
        ydd = add @ wo
        g = np.broadcast_to(wo, a.shape)
        for k in range(len(slopes) - 1, -1, -1):
            g = (g * slopes[k]) @ ws[k]
        if self.on:
            dp = x - self.c
            s_ = np.sqrt(np.einsum("ni,ni->n", dp, dp) + self.delta ** 2)
            u = dp / s_[:, None]
            y = y + s_ - self.r
            g = g + u
            ud = np.einsum("ni,ni->n", u, xd)
            ydd = ydd + (np.einsum("ni,ni->n", xd, xd) - ud * ud) / s_ + np.einsum(
                "ni,ni->n", u, xdd)
        return y, g, ydd


class PairwiseSDFModel(BoundaryModel):
    """Γ(q) = smooth minimum over pairs and surface points of (SDF − pair margin), metres."""

    kind = "sca"
    form = "pairwise_sdf"

    def __init__(self, meta: dict[str, Any], tree: KinematicTree, sdf_nets: list[MLPWeights],
                 sdf_base: np.ndarray, points: np.ndarray, pair_margin: np.ndarray,
                 path: Path | None = None) -> None:
        super().__init__(meta, path)
        pw = meta["pairwise"]
        self.pair_links: list[tuple[str, str]] = [(str(a), str(b)) for a, b in pw["pairs"]]
        self.sdf_links: list[str] = list(pw["sdf_links"])
        self.pair_sdf = np.asarray(pw["pair_sdf"], dtype=np.int64)  # (P,) index into sdf_links
        p = len(self.pair_links)
        if (len(sdf_nets) != len(self.sdf_links) or points.ndim != 3 or points.shape[0] != p
                or points.shape[2] != 3 or len(pair_margin) != p or len(self.pair_sdf) != p):
            raise ModelFileError("pairwise-SDF model: pairs, SDF networks, points and margins "
                                 "do not match")
        try:
            idx = [(tree.link_index(a), tree.link_index(b)) for a, b in self.pair_links]
        except ValueError as e:
            raise ModelFileError(f"pairwise-SDF model names a link its tree lacks: {e}") from None
        self.tree = tree
        self.sdfs = [_SDF(n, sdf_base[j]) for j, n in enumerate(sdf_nets)]
        self.sdf_nets, self.sdf_base = sdf_nets, np.asarray(sdf_base, dtype=np.float64)
        self.points = np.asarray(points, dtype=np.float64)  # (P, K, 3) in the point link's frame
        self.kin = PairKinematics(tree, idx, self.n_joints)
        self.pair_margin = np.asarray(pair_margin, dtype=np.float64)
        self.tau = float(pw["smooth_min_tau_m"])
        self.units = "m"
        cert = (meta.get("certification") or {}).get("margin")
        self.margin: float = float(cert) if cert is not None else 0.0
        self.input_map = None
        self._ph = np.concatenate([self.points, np.ones((*self.points.shape[:2], 1))], axis=2)
        self._groups = [np.flatnonzero(self.pair_sdf == j) for j in range(len(self.sdfs))]
        # Culling: the points of pair p lie in a ball (centre cᵖ, radius Rᵖ) of its point link;
        # with the SDF's slope at most L, min_k s(x_pk) ∈ [s(x_c) − L R, s(x_c) + L R]. Pairs
        # whose lower end is more than `cull_cutoff_m` above the smallest upper end enter Γ with
        # weights below e^(−cutoff/τ) each and are left out (|ΔΓ| ≤ τ·P·K·e^(−cutoff/τ)).
        ctr = 0.5 * (self.points.max(axis=1) + self.points.min(axis=1))
        self._ctr = np.concatenate([ctr, np.ones((p, 1))], axis=1)  # (P, 4)
        self._rad = np.linalg.norm(self.points - ctr[:, None], axis=2).max(axis=1)
        self.lipschitz = float(pw.get("cull_lipschitz", 1.25))
        self.cull_cutoff_m = float(pw.get("cull_cutoff_tau", 30.0)) * self.tau

    @property
    def n_pairs(self) -> int:
        return len(self.pair_links)

    @property
    def n_points(self) -> int:
        return int(self.points.shape[1])

    @property
    def smooth_min_gap_bound(self) -> float:
        """Largest gap (m) between Γ and the min over pairs and points: τ log(P K)."""
        return self.tau * float(np.log(self.n_pairs * self.n_points))

    # ------------------------------------------------------------------ helpers
    def _x(self, f: np.ndarray) -> np.ndarray:
        """Points in the SDF link's frame (..., P, K, 3) from features (..., P, 12)."""
        fm = f.reshape((*f.shape[:-1], 3, 4))
        return np.einsum("...pij,pkj->...pki", fm, self._ph)

    def _sdf_values(self, x: np.ndarray) -> np.ndarray:
        """s_a at x (B, P, K, 3) → (B, P, K)."""
        out = np.empty(x.shape[:-1])
        for j, g in enumerate(self._groups):
            if g.size:
                xs = x[:, g]
                out[:, g] = self.sdfs[j].value(xs.reshape(-1, 3)).reshape(xs.shape[:-1])
        return out

    def _sdf_value_grad(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v = np.empty(x.shape[:-1])
        gx = np.empty(x.shape)
        for j, g in enumerate(self._groups):
            if g.size:
                xs = x[:, g]
                a, b = self.sdfs[j].value_grad(xs.reshape(-1, 3))
                v[:, g] = a.reshape(xs.shape[:-1])
                gx[:, g] = b.reshape(xs.shape)
        return v, gx

    def _active(self, f: np.ndarray) -> np.ndarray:
        """(B, P) bool: pairs that can matter at features f (B, P, 12) (see ``__init__``)."""
        fm = f.reshape((*f.shape[:-1], 3, 4))
        xc = np.einsum("bpij,pj->bpi", fm, self._ctr)  # ball centres in the SDF frames
        sc = np.empty(xc.shape[:2])
        for j, g in enumerate(self._groups):
            if g.size:
                sc[:, g] = self.sdfs[j].value(xc[:, g].reshape(-1, 3)).reshape(len(xc), g.size)
        slack = self.lipschitz * self._rad
        lo = sc - slack - self.pair_margin
        hi = sc + slack - self.pair_margin
        return lo <= hi.min(axis=1, keepdims=True) + self.cull_cutoff_m

    def _sdf_values_culled(self, x: np.ndarray, act: np.ndarray) -> np.ndarray:
        """s_a at the points of the active (b, p) only; +inf elsewhere (weight 0 in Γ)."""
        out = np.full(x.shape[:-1], np.inf)
        for j, g in enumerate(self._groups):
            if g.size:
                sel = act[:, g]
                if sel.any():
                    xs = x[:, g][sel]  # (A, K, 3)
                    vals = self.sdfs[j].value(xs.reshape(-1, 3)).reshape(xs.shape[:-1])
                    sub = out[:, g]
                    sub[sel] = vals
                    out[:, g] = sub
        return out

    def _sdf_value_grad_culled(self, x: np.ndarray, act: np.ndarray
                               ) -> tuple[np.ndarray, np.ndarray]:
        v = np.full(x.shape[:-1], np.inf)
        gx = np.zeros(x.shape)
        for j, g in enumerate(self._groups):
            if g.size:
                sel = act[:, g]
                if sel.any():
                    xs = x[:, g][sel]
                    a, b = self.sdfs[j].value_grad(xs.reshape(-1, 3))
                    sv, sg = v[:, g], gx[:, g]
                    sv[sel] = a.reshape(xs.shape[:-1])
                    sg[sel] = b.reshape(xs.shape)
                    v[:, g], gx[:, g] = sv, sg
        return v, gx

    # ------------------------------------------------------------------ per pair
    def pair_distances(self, q: np.ndarray) -> np.ndarray:
        """Point-sampled pair distances smin_τ,k s_a(x_pk) (B, P), m (before the margins)."""
        qb, single = self._q(q)
        v = self._sdf_values(self._x(self.kin.features(qb)))
        d = smooth_min(v, self.tau, axis=-1)[0]
        return d[0] if single else d

    def pair_evaluator(self, p: int) -> Any:
        """Value/gradient of pair ``p`` alone (for per-pair certification)."""
        return _PairSDF(self, p)

    # ------------------------------------------------------------------ scalar boundary
    def value(self, q: np.ndarray) -> Any:
        qb, single = self._q(q)
        out = np.empty(len(qb))
        for s in range(0, len(qb), 1024):
            f = self.kin.features(qb[s:s + 1024])
            v = self._sdf_values_culled(self._x(f), self._active(f))
            x = (v - self.pair_margin[None, :, None]).reshape(len(v), -1)
            out[s:s + 1024] = smooth_min(x, self.tau)[0]
        return float(out[0]) if single else out

    def value_and_gradient(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        qb, _ = self._q(q)
        vs, gs = [], []
        for s in range(0, len(qb), 256):
            f, jq = self.kin.jacobian(qb[s:s + 256])
            x = self._x(f)
            v, gx = self._sdf_value_grad_culled(x, self._active(f))
            b = len(v)
            gam, w = smooth_min((v - self.pair_margin[None, :, None]).reshape(b, -1), self.tau)
            w = w.reshape(v.shape)
            # ∂x/∂q = (∂F/∂q) p̃:  (B, P, K, 3, n)
            jm = jq.reshape(b, self.n_pairs, 3, 4, -1)
            gf = np.einsum("bpk,bpki,pkj->bpij", w, gx, self._ph)  # Σ_k w gₓ p̃ᵀ  (B, P, 3, 4)
            vs.append(gam)
            gs.append(np.einsum("bpij,bpijn->bn", gf, jm))
        return np.concatenate(vs), np.concatenate(gs)

    def gradient(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        g = self.value_and_gradient(np.atleast_2d(q))[1]
        return g[0] if q.ndim == 1 else g

    def evaluate(self, q: np.ndarray) -> tuple[Any, np.ndarray, np.ndarray]:
        """(Γ, ∇Γ, ∇²Γ): (B,), (B, n), (B, n, n) — or unbatched for q (n,)."""
        qb, single = self._q(q)
        vs, gs, hs = [], [], []
        P, K = self.n_pairs, self.n_points
        for s in range(0, len(qb), 16):
            f, jq, hq = self.kin.hessian(qb[s:s + 16])
            b = len(f)
            x = self._x(f)
            v = np.empty((b, P, K))
            gx = np.empty((b, P, K, 3))
            hx = np.empty((b, P, K, 3, 3))
            for j, g in enumerate(self._groups):
                if g.size:
                    a1, a2, a3 = self.sdfs[j].evaluate(x[:, g].reshape(-1, 3))
                    v[:, g] = a1.reshape(b, g.size, K)
                    gx[:, g] = a2.reshape(b, g.size, K, 3)
                    hx[:, g] = a3.reshape(b, g.size, K, 3, 3)
            n = jq.shape[-1]
            jx = np.einsum("bpijn,pkj->bpkin", jq.reshape(b, P, 3, 4, n), self._ph)
            hxq = np.einsum("bpijnm,pkj->bpkinm", hq.reshape(b, P, 3, 4, n, n), self._ph)
            gq = np.einsum("bpki,bpkin->bpkn", gx, jx)
            hqq = (np.einsum("bpkin,bpkij,bpkjm->bpknm", jx, hx, jx)
                   + np.einsum("bpki,bpkinm->bpknm", gx, hxq))
            gam, w = smooth_min((v - self.pair_margin[None, :, None]).reshape(b, -1), self.tau)
            w = w.reshape(b, P, K)
            g_ = np.einsum("bpk,bpkn->bn", w, gq)
            h_ = (np.einsum("bpk,bpknm->bnm", w, hqq)
                  - (np.einsum("bpk,bpkn,bpkm->bnm", w, gq, gq)
                     - g_[:, :, None] * g_[:, None, :]) / self.tau)
            vs.append(gam)
            gs.append(g_)
            hs.append(h_)
        v_, g_a, h_a = np.concatenate(vs), np.concatenate(gs), np.concatenate(hs)
        if single:
            return float(v_[0]), g_a[0], h_a[0]
        return v_, g_a, h_a

    def hessian(self, q: np.ndarray) -> np.ndarray:
        return self.evaluate(q)[2]

    def evaluate_directional(self, q: np.ndarray, dq: np.ndarray, *, checked: bool = True
                             ) -> tuple[float, np.ndarray, float]:
        """(Γ, ∇Γ (n,), q̇ᵀ∇²Γ q̇) at one q along q̇ (second-order forward mode, every point)."""
        if checked:
            q, dq = self._q_dq(q, dq)
        f, jq, fd, fdd = self.kin.directional(q, dq)
        act = np.flatnonzero(self._active(f[None])[0])
        f, jq, fd, fdd = f[act], jq[act], fd[act], fdd[act]
        P, K = len(act), self.n_points
        ph = self._ph[act]
        margin = self.pair_margin[act]
        psdf = self.pair_sdf[act]
        fm = f.reshape(P, 3, 4)
        x = np.einsum("pij,pkj->pki", fm, ph)
        xd = np.einsum("pij,pkj->pki", fd.reshape(P, 3, 4), ph)
        xdd = np.einsum("pij,pkj->pki", fdd.reshape(P, 3, 4), ph)
        v = np.empty((P, K))
        gx = np.empty((P, K, 3))
        ydd = np.empty((P, K))
        for j in range(len(self.sdfs)):
            g = np.flatnonzero(psdf == j)
            if g.size:
                a1, a2, a3 = self.sdfs[j].directional(x[g].reshape(-1, 3), xd[g].reshape(-1, 3),
                                                      xdd[g].reshape(-1, 3))
                v[g] = a1.reshape(g.size, K)
                gx[g] = a2.reshape(g.size, K, 3)
                ydd[g] = a3.reshape(g.size, K)
        xv = (v - margin[:, None]).ravel()
        m = float(xv.min())
        e = np.exp(-(xv - m) / self.tau)
        se = float(e.sum())
        w = (e / se).reshape(P, K)
        gam = m - self.tau * float(np.log(se))
        jm = jq.reshape(P, 3, 4, -1)
        gf = np.einsum("pk,pki,pkj->pij", w, gx, ph)
        grad = np.einsum("pij,pijn->n", gf, jm)
        yd = np.einsum("pki,pki->pk", gx, xd)  # dy/dt per point
        curv = float((w * ydd).sum()) - (float((w * yd * yd).sum()) - float(grad @ dq) ** 2) \
            / self.tau
        return gam, grad, curv

    def predict_free(self, q: np.ndarray, margin: float | None = None) -> np.ndarray:
        m = self.margin if margin is None else margin
        return np.asarray(self.value(q)) > m


class _PairSDF:
    """Pair p of a :class:`PairwiseSDFModel`: d̂_p = smin_τ,k s_a(x_pk) and its q-gradient."""

    def __init__(self, model: PairwiseSDFModel, p: int) -> None:
        tree = model.tree
        a, b = model.pair_links[p]
        self.kin = PairKinematics(tree, [(tree.link_index(a), tree.link_index(b))],
                                  model.n_joints)
        self.chain = self.kin.chain_q[0]
        self.sdf = model.sdfs[int(model.pair_sdf[p])]
        self.ph = model._ph[p]
        self.tau = model.tau

    def value(self, q: np.ndarray) -> np.ndarray:
        out = np.empty(len(q))
        for s in range(0, len(q), 2048):
            f = self.kin.features(q[s:s + 2048])[:, 0].reshape(-1, 3, 4)
            x = np.einsum("bij,kj->bki", f, self.ph)
            v = self.sdf.value(x.reshape(-1, 3)).reshape(x.shape[:2])
            out[s:s + 2048] = smooth_min(v, self.tau)[0]
        return out

    def value_and_gradient(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        vs, gs = [], []
        for s in range(0, len(q), 1024):
            f, jq = self.kin.jacobian(q[s:s + 1024])
            b = len(f)
            x = np.einsum("bij,kj->bki", f[:, 0].reshape(b, 3, 4), self.ph)
            v, gx = self.sdf.value_grad(x.reshape(-1, 3))
            v = v.reshape(b, -1)
            d, w = smooth_min(v, self.tau)
            gf = np.einsum("bk,bki,kj->bij", w, gx.reshape(b, -1, 3), self.ph)
            vs.append(d)
            gs.append(np.einsum("bij,bijn->bn", gf, jq[:, 0].reshape(b, 3, 4, -1)))
        return np.concatenate(vs), np.concatenate(gs)


def pairwise_sdf_arrays(tree: KinematicTree, sdf_nets: list[MLPWeights], sdf_base: np.ndarray,
                        points: np.ndarray, pair_margin: np.ndarray) -> dict[str, np.ndarray]:
    out = dict(tree.to_arrays())
    for j, n in enumerate(sdf_nets):
        out.update(mlp_to_arrays(n, prefix=f"sdf{j}/"))
    out["sdf_base"] = np.asarray(sdf_base, dtype=np.float64)
    out["points"] = np.asarray(points, dtype=np.float64)
    out["pair_margin_m"] = np.asarray(pair_margin, dtype=np.float64)
    return out


def pairwise_sdf_from_file(meta: dict[str, Any], arrays: dict[str, np.ndarray],
                           path: Path | None = None) -> PairwiseSDFModel:
    from boundary_learn.export.jsdf import tree_from_arrays

    need = ("sdf_base", "points", "pair_margin_m")
    if "pairwise" not in meta or "kinematics" not in meta or any(k not in arrays for k in need):
        raise ModelFileError(f"{path}: pairwise-SDF SCA file lacks its pairs, tree, points or "
                             "margins")
    tree = tree_from_arrays(arrays, meta)
    nets = [mlp_from_arrays(arrays, prefix=f"sdf{j}/")
            for j in range(len(meta["pairwise"]["sdf_links"]))]
    return PairwiseSDFModel(meta, tree, nets, arrays["sdf_base"], arrays["points"],
                            arrays["pair_margin_m"], path)
