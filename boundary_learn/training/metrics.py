"""Honest accuracy metrics of exported models against exact-geometry labels (numpy only).

Every metric is computed with the exported (numpy, float64) evaluator on rows that were
generated independently of the training rows (other seeds), never with the model against itself.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def sca_classification_metrics(gamma: np.ndarray, collided: np.ndarray,
                               margin: float = 0.0) -> dict[str, float]:
    """Accuracy, FNR (collided predicted free) and FPR (free predicted collided) at a margin.

    Prediction: free iff Γ > margin. Rates are per class: FNR = FN / #collided, FPR = FP / #free.
    """
    pred_free = gamma > margin
    col = collided.astype(bool)
    n_col, n_free = int(col.sum()), int((~col).sum())
    fn = int((pred_free & col).sum())
    fp = int((~pred_free & ~col).sum())
    return {
        "rows": len(gamma),
        "accuracy": float(1.0 - (fn + fp) / max(len(gamma), 1)),
        "fnr": fn / max(n_col, 1),
        "fpr": fp / max(n_free, 1),
        "false_negatives": fn,
        "false_positives": fp,
        "collided": n_col,
    }


def zero_fnr_margin(gamma: np.ndarray, collided: np.ndarray) -> float:
    """Smallest margin ε such that no collided row has Γ > ε (FNR = 0 on these rows)."""
    col = collided.astype(bool)
    return float(gamma[col].max()) if col.any() else float("-inf")


def sca_report(
    gamma_uniform: np.ndarray,
    collided_uniform: np.ndarray,
    gamma_near: np.ndarray,
    collided_near: np.ndarray,
) -> dict[str, Any]:
    """The SCA metrics written into the model file (uniform and near-boundary test sets)."""
    eps = zero_fnr_margin(gamma_uniform, collided_uniform)
    return {
        "uniform": sca_classification_metrics(gamma_uniform, collided_uniform),
        "near_boundary": sca_classification_metrics(gamma_near, collided_near),
        "zero_fnr_margin": eps,
        "uniform_at_margin": sca_classification_metrics(gamma_uniform, collided_uniform, eps),
        "near_boundary_at_margin": sca_classification_metrics(gamma_near, collided_near, eps),
    }


def jsdf_report(pred: np.ndarray, true: np.ndarray, link_names: list[str],
                near_m: float = 0.10) -> dict[str, Any]:
    """Per-link MAE, RMSE and max abs error (cm), overall and within ``near_m`` of the surface."""
    out: dict[str, Any] = {"per_link": {}, "near_band_m": near_m}
    err = np.abs(pred - true) * 100.0
    for i, name in enumerate(link_names):
        e = err[:, i]
        near = np.abs(true[:, i]) <= near_m
        en = e[near]
        out["per_link"][name] = {
            "mae_cm": float(e.mean()),
            "rmse_cm": float(np.sqrt((e**2).mean())),
            "max_cm": float(e.max()),
            "near_rows": int(near.sum()),
            "near_mae_cm": float(en.mean()) if en.size else float("nan"),
            "near_rmse_cm": float(np.sqrt((en**2).mean())) if en.size else float("nan"),
            "near_max_cm": float(en.max()) if en.size else float("nan"),
        }
    pl = out["per_link"].values()
    out["worst_near_mae_cm"] = max(v["near_mae_cm"] for v in pl)
    out["worst_max_cm"] = max(v["max_cm"] for v in pl)
    out["mean_mae_cm"] = float(err.mean())
    return out
