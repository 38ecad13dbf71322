"""Torch-free evaluator of an RBF support-vector boundary Γ_SCA(q) (value, gradient, Hessian).

The self-collision avoidance work the seed paper builds on (Mirrazavi Salehian et al. 2018)
learned Γ_SCA with support vector machines. This module evaluates such a model in closed form:

    u = (q − c) / s                          (joint limits: c mid-range, s half-range; rad → 1)
    Γ(q) = Σ_i α_i exp(−γ ‖u − u_i‖²) + b    (α_i = yᵢ·dual coefficient; positive = free)
    ∇Γ(q) = Σ_i α_i K_i (−2γ)(u − u_i) ⊘ s
    ∇²Γ(q) = Σ_i α_i K_i [4γ² (u − u_i)(u − u_i)ᵀ − 2γ I] ⊘ (s sᵀ)

Γ is dimensionless (an SVM decision value), C^∞ in q. The coefficients come from scikit-learn's
``SVC(kernel="rbf")`` fitted on the normalised inputs (:mod:`boundary_learn.training.svm`);
this module needs numpy only, so the controller side never imports scikit-learn or torch.
Stored as a model file (kind ``"sca_svm"``) with arrays ``support`` (m, n, normalised),
``alpha`` (m,), ``intercept`` (), ``center`` / ``scale`` (n,) and ``gamma`` ().
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn.export.base import BoundaryModel
from boundary_learn.export.modelfile import ModelFileError, read_model_file, write_model_file

_CHUNK = 4096


class SVMBoundary(BoundaryModel):
    """RBF-SVM self-collision boundary Γ(q) (positive = free, dimensionless).

    Args:
        meta: model metadata (robot identity as in every model file).
        support: (m, n) support vectors in normalised coordinates u = (q − c) / s.
        alpha: (m,) signed dual coefficients (positive toward free).
        intercept: b.
        gamma: RBF width γ (in normalised units; K = exp(−γ‖u − u_i‖²)).
        center, scale: (n,) input normalisation c, s (rad).
    """

    kind = "sca_svm"

    def __init__(self, meta: dict[str, Any], support: np.ndarray, alpha: np.ndarray,
                 intercept: float, gamma: float, center: np.ndarray, scale: np.ndarray,
                 path: Path | None = None) -> None:
        super().__init__(meta, path)
        self.support = np.ascontiguousarray(support, dtype=np.float64)
        self.alpha = np.asarray(alpha, dtype=np.float64).ravel()
        self.intercept = float(intercept)
        self.gamma = float(gamma)
        self.center = np.asarray(center, dtype=np.float64)
        self.scale = np.asarray(scale, dtype=np.float64)
        n = self.n_joints
        if self.support.ndim != 2 or self.support.shape[1] != n:
            raise ModelFileError(f"SVM support vectors have shape {self.support.shape}, "
                                 f"expected (m, {n})")
        if self.alpha.shape != (self.support.shape[0],) or self.center.shape != (n,) or \
                self.scale.shape != (n,) or self.gamma <= 0 or np.any(self.scale <= 0):
            raise ModelFileError("SVM model file has inconsistent coefficients")
        self.form = "svm"
        self.margin: float = float(meta.get("metrics", {}).get("zero_fnr_margin", 0.0))
        self._sq = np.einsum("ij,ij->i", self.support, self.support)

    # ------------------------------------------------------------------ batched
    def _kernel(self, u: np.ndarray) -> np.ndarray:
        d2 = (u * u).sum(1)[:, None] + self._sq[None, :] - 2.0 * (u @ self.support.T)
        return np.exp(-self.gamma * np.maximum(d2, 0.0))

    def value(self, q: np.ndarray) -> Any:
        qb, single = self._q(q)
        u = (qb - self.center) / self.scale
        v = np.concatenate([self._kernel(u[s : s + _CHUNK]) @ self.alpha
                            for s in range(0, len(u), _CHUNK)]) + self.intercept
        return float(v[0]) if single else v

    def value_and_gradient(self, q: np.ndarray) -> tuple[Any, np.ndarray]:
        """(Γ (B,), ∇Γ (B, n) in 1/rad) — or unbatched for q (n,)."""
        qb, single = self._q(q)
        u = (qb - self.center) / self.scale
        vs, gs = [], []
        for s in range(0, len(u), _CHUNK):
            uc = u[s : s + _CHUNK]
            w = self._kernel(uc) * self.alpha  # (B, m)
            vs.append(w.sum(1) + self.intercept)
            # Σ_i w_i (u − u_i) = u Σ w − W @ U
            gs.append(-2.0 * self.gamma * (uc * w.sum(1)[:, None] - w @ self.support))
        v = np.concatenate(vs)
        g = np.concatenate(gs) / self.scale
        return (float(v[0]), g[0]) if single else (v, g)

    def gradient(self, q: np.ndarray) -> np.ndarray:
        return self.value_and_gradient(q)[1]

    def evaluate(self, q: np.ndarray) -> tuple[Any, np.ndarray, np.ndarray]:
        """(Γ, ∇Γ, ∇²Γ): (B,), (B, n), (B, n, n) — or unbatched for q (n,)."""
        qb, single = self._q(q)
        u = (qb - self.center) / self.scale
        vs, gs, hs = [], [], []
        g2 = self.gamma
        inv = 1.0 / self.scale
        for s in range(0, len(u), 512):
            uc = u[s : s + 512]
            w = self._kernel(uc) * self.alpha  # (B, m)
            diff = uc[:, None, :] - self.support[None]  # (B, m, n)
            vs.append(w.sum(1) + self.intercept)
            gs.append(-2.0 * g2 * np.einsum("bm,bmi->bi", w, diff))
            h = 4.0 * g2 * g2 * np.einsum("bm,bmi,bmj->bij", w, diff, diff)
            h -= 2.0 * g2 * w.sum(1)[:, None, None] * np.eye(self.n_joints)[None]
            hs.append(h)
        v = np.concatenate(vs)
        g = np.concatenate(gs) * inv
        h = np.concatenate(hs) * (inv[:, None] * inv[None, :])
        if single:
            return float(v[0]), g[0], h[0]
        return v, g, h

    def hessian(self, q: np.ndarray) -> np.ndarray:
        return self.evaluate(q)[2]

    # ------------------------------------------------------------------ control loop
    def evaluate_directional(
        self, q: np.ndarray, dq: np.ndarray, *, checked: bool = True
    ) -> tuple[float, np.ndarray, float]:
        """(Γ, ∇Γ (n,), q̇ᵀ∇²Γ q̇) at one q (n,) along q̇ (n,) without forming the Hessian:
        q̇ᵀ∇²Γq̇ = Σ_i α_i K_i [4γ² ((u − u_i)·v)² − 2γ‖v‖²], v = q̇ ⊘ s."""
        if checked:
            q, dq = self._q_dq(q, dq)
        u = (q - self.center) / self.scale
        v = dq / self.scale
        diff = u[None, :] - self.support  # (m, n)
        w = np.exp(-self.gamma * np.einsum("ij,ij->i", diff, diff)) * self.alpha
        val = float(w.sum()) + self.intercept
        grad = (-2.0 * self.gamma) * (w @ diff) / self.scale
        proj = diff @ v
        curv = float(4.0 * self.gamma**2 * (w @ (proj * proj))
                     - 2.0 * self.gamma * float(v @ v) * w.sum())
        return val, grad, curv

    def predict_free(self, q: np.ndarray, margin: float | None = None) -> np.ndarray:
        m = self.margin if margin is None else margin
        return np.asarray(self.value(q)) > m

    # ------------------------------------------------------------------ files
    def arrays(self) -> dict[str, np.ndarray]:
        return {"support": self.support, "alpha": self.alpha,
                "intercept": np.asarray(self.intercept), "gamma": np.asarray(self.gamma),
                "center": self.center, "scale": self.scale}

    def save(self, path: str | Path) -> Path:
        meta = dict(self.meta)
        meta["kind"] = self.kind
        return write_model_file(path, self.arrays(), meta)


def load_svm(path: str | Path, *, robot: Any = None) -> SVMBoundary:
    """Load an SVM boundary model file (verified, no pickle)."""
    p = Path(path)
    meta, a = read_model_file(p)
    m = svm_from_file(meta, a, p)
    m.check_robot(robot)
    return m


def svm_from_file(meta: dict[str, Any], a: dict[str, Any], p: Path) -> SVMBoundary:
    """The evaluator of an SVM boundary file (the :mod:`~boundary_learn.export.kinds` reader of
    kind ``sca_svm``)."""
    if meta.get("kind") != SVMBoundary.kind:
        raise ModelFileError(f"{p} is a {meta.get('kind')!r} model, not an SVM boundary")
    for k in ("support", "alpha", "intercept", "gamma", "center", "scale"):
        if k not in a:
            raise ModelFileError(f"{p}: SVM model file lacks array {k!r}")
    return SVMBoundary(meta, a["support"], a["alpha"], float(a["intercept"]),
                       float(a["gamma"]), a["center"], a["scale"], p)
