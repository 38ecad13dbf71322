"""SVM baseline of Γ_SCA (Mirrazavi Salehian et al. 2018): scikit-learn ``SVC`` with an RBF kernel.

Fits on a few thousand rows of a self-collision dataset (inputs normalised by the joint limits;
label free = +1) and exports the support vectors and dual coefficients to
:class:`boundary_learn.export.svm.SVMBoundary`, whose value, gradient and Hessian are closed
form in numpy. Kernel SVMs scale as O(rows²) in fitting and O(#support vectors) per
evaluation, which is why the paper line moved to neural networks; this row measures what that
costs here.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn._version import __version__
from boundary_learn.dataset import load_dataset
from boundary_learn.errors import ConfigError
from boundary_learn.export.svm import SVMBoundary
from boundary_learn.training.sca import manifest_sha256


@dataclass
class SVMTrainConfig:
    """SVM baseline settings (copied into the model file).

    Attributes:
        rows: training rows drawn (without replacement, seeded) from the dataset.
        c: SVC regularisation C (larger = fewer margin violations, more support vectors).
        gamma: RBF width γ in normalised joint units (u = (q − c)/s ∈ [−1, 1]); K = exp(−γ‖Δu‖²).
        seed: row-selection seed.
    """

    rows: int = 10_000
    c: float = 10.0
    gamma: float = 2.0
    seed: int = 0

    def validate(self) -> None:
        if self.rows < 10 or self.c <= 0 or self.gamma <= 0:
            raise ConfigError("SVM: rows >= 10, C > 0 and gamma > 0 required")


def fit_svm(data: str | Path, cfg: SVMTrainConfig, out: str | Path | None = None
            ) -> SVMBoundary:
    """Fit the RBF SVM on ``cfg.rows`` rows of ``data``; optionally write it to ``out``."""
    from sklearn.svm import SVC

    cfg.validate()
    ds = load_dataset(data)
    robot = ds.manifest["robot"]
    lower, upper = np.asarray(robot["lower"]), np.asarray(robot["upper"])
    c, s = 0.5 * (lower + upper), 0.5 * (upper - lower)
    rng = np.random.default_rng(cfg.seed)
    idx = np.sort(rng.choice(len(ds), size=min(cfg.rows, len(ds)), replace=False))
    q = np.asarray(ds.q)[idx]
    free = ~np.asarray(ds.collided)[idx]
    t0 = time.perf_counter()
    clf = SVC(kernel="rbf", C=cfg.c, gamma=cfg.gamma)
    clf.fit((q - c) / s, free)
    seconds = time.perf_counter() - t0
    if list(clf.classes_) != [False, True]:
        raise ConfigError("SVM training rows must contain both free and collided rows")
    meta = {
        "kind": SVMBoundary.kind,
        "form": "svm",
        "robot": robot,
        "architecture": {"type": "rbf-svm", "support_vectors": len(clf.support_),
                         "gamma": cfg.gamma, "C": cfg.c},
        "units": {"input": "rad", "output": "SVM decision value (dimensionless)"},
        "sign": "positive = free",
        "training": {"config": asdict(cfg), "data": str(data),
                     "data_manifest_sha256": manifest_sha256(data), "train_rows": len(idx),
                     "seconds_this_run": seconds,
                     "sklearn_version": __import__("sklearn").__version__},
        "metrics": {},
        "toolkit_version": __version__,
    }
    m = SVMBoundary(meta, np.asarray(clf.support_vectors_), np.asarray(clf.dual_coef_)[0],
                    float(clf.intercept_[0]), cfg.gamma, c, s)
    if out is not None:
        m.save(out)
        m.path = Path(out)
    return m


def sklearn_scores(gamma: np.ndarray, collided: np.ndarray) -> dict[str, Any]:
    """ROC AUC, PR AUC (collided = positive class) and a calibration summary of Γ.

    The score of "collided" is −Γ. Calibration: the observed collided fraction in 10 quantile
    bins of Γ (a well-ordered Γ gives a monotone curve), via ``sklearn.calibration``.
    """
    from sklearn.calibration import calibration_curve
    from sklearn.metrics import average_precision_score, roc_auc_score

    y = np.asarray(collided, dtype=bool)
    if y.all() or not y.any():
        return {"roc_auc": float("nan"), "pr_auc": float("nan")}
    score = -np.asarray(gamma, dtype=np.float64)
    # Probability proxy for the calibration curve: rank-normalised score in [0, 1].
    ranks = np.argsort(np.argsort(score)) / max(len(score) - 1, 1)
    frac_pos, mean_pred = calibration_curve(y, ranks, n_bins=10, strategy="quantile")
    return {"roc_auc": float(roc_auc_score(y, score)),
            "pr_auc": float(average_precision_score(y, score)),
            "collided_fraction_by_gamma_decile": [float(v) for v in frac_pos],
            "decile_centres": [float(v) for v in mean_pred]}
