"""Honest accuracy metrics of exported models against exact-geometry labels (numpy only).

Every metric is computed with the exported (numpy, float64) evaluator on rows that were
generated independently of the training rows (other seeds), never with the model against itself.
"""

from __future__ import annotations

import itertools
import math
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


#: Bands of true distance to collision (m) in which :func:`free_space_rejected` counts the free
#: configurations a boundary refuses: 0–1, 1–2, 2–5, 5–10 and > 10 cm.
FREE_SPACE_BANDS_M: tuple[float, ...] = (0.0, 0.01, 0.02, 0.05, 0.10, math.inf)


def _band_label(lo: float, hi: float) -> str:
    return f"> {100 * lo:g} cm" if math.isinf(hi) else f"{100 * lo:g}–{100 * hi:g} cm"


def free_space_rejected(gamma: np.ndarray, collided: np.ndarray, distance: np.ndarray,
                        margin: float, bands: tuple[float, ...] = FREE_SPACE_BANDS_M
                        ) -> dict[str, Any]:
    """The free space a boundary gives away at ``margin``.

    A CBF that keeps h(q) = Γ(q) − margin ≥ 0 refuses every configuration with Γ ≤ margin. Of
    the truly free rows (exact labels: ``collided`` False), this is the share it refuses —
    overall and per band of the true signed distance to collision (``distance``, m; the bands
    are ``bands``, default 0–1, 1–2, 2–5, 5–10, > 10 cm). On uniform configurations the overall
    share is the fraction of the free configuration space the boundary forbids; a safe boundary
    that refuses everything near contact scores badly here even when its accuracy looks high.

    Free rows whose signed distance is negative (convex hulls overlapping while the meshes are
    apart) count in the first band; their number is ``free_with_negative_distance``.

    Returns:
        {"margin", "free", "rejected", "rejected_fraction", "free_with_negative_distance",
        "by_band": {label: {"free", "rejected", "fraction"}}} (fractions of the free rows of the
        band; None for an empty band).
    """
    g = np.asarray(gamma, dtype=float)
    free = ~np.asarray(collided, dtype=bool)
    d = np.asarray(distance, dtype=float)
    if not (g.shape == free.shape == d.shape):
        raise ValueError(f"gamma {g.shape}, collided {free.shape} and distance {d.shape} differ")
    refused = free & (g <= margin)
    dc = np.maximum(d, 0.0)
    by_band: dict[str, dict[str, Any]] = {}
    for lo, hi in itertools.pairwise(bands):
        sel = free & (dc >= lo) & (dc < hi)
        n, k = int(sel.sum()), int((refused & sel).sum())
        by_band[_band_label(lo, hi)] = {"free": n, "rejected": k,
                                        "fraction": k / n if n else None}
    n_free = int(free.sum())
    return {
        "margin": float(margin),
        "free": n_free,
        "rejected": int(refused.sum()),
        "rejected_fraction": float(refused.sum()) / n_free if n_free else None,
        "free_with_negative_distance": int((free & (d < 0)).sum()),
        "by_band": by_band,
    }


def describe_free_space(fs: dict[str, Any]) -> str:
    """One line: ``4.37 % of free configurations refused (0–1 cm 66 %, 1–2 cm 33 %, …)``."""
    if fs.get("rejected_fraction") is None:
        return "no free configurations"
    bands = ", ".join(f"{k} {100 * v['fraction']:.1f} %" for k, v in fs["by_band"].items()
                      if v["fraction"] is not None)
    return (f"{100 * fs['rejected_fraction']:.2f} % of {fs['free']:,} free configurations "
            f"refused at {fs['margin']:.4g} ({bands})")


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
