"""Small statistics for certification: Clopper–Pearson bounds and distance percentiles."""

from __future__ import annotations

import numpy as np

PERCENTILES = (1, 10, 50, 90)


def clopper_pearson_upper(k: int, n: int, confidence: float = 0.95) -> float:
    """One-sided Clopper–Pearson upper confidence bound on a rate with ``k`` events in ``n``.

    Exact (beta quantile): P(rate ≤ bound) ≥ ``confidence``. 0 of n gives 1 − (1 − c)^(1/n)
    (≈ 3/n at 95 %); k = n gives 1. n = 0 gives 1 (nothing is known).
    """
    from scipy.stats import beta

    if n < 0 or k < 0 or k > n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if not 0.0 < confidence < 1.0:
        raise ValueError("confidence must be in (0, 1)")
    if n == 0 or k == n:
        return 1.0
    return float(beta.ppf(confidence, k + 1, n - k))


def clopper_pearson_lower(k: int, n: int, confidence: float = 0.95) -> float:
    """One-sided Clopper–Pearson lower confidence bound (0 when k = 0)."""
    from scipy.stats import beta

    if n < 0 or k < 0 or k > n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if k == 0:
        return 0.0
    return float(beta.ppf(1.0 - confidence, k, n - k + 1))


def distance_percentiles(d: np.ndarray) -> dict[str, float | None]:
    """p1, p10, p50, p90 of the finite entries of ``d`` (metres); None when there are none."""
    d = np.asarray(d, dtype=np.float64)
    d = d[np.isfinite(d)]
    if d.size == 0:
        return {f"p{p}": None for p in PERCENTILES}
    vals = np.percentile(d, PERCENTILES)
    return {f"p{p}": float(v) for p, v in zip(PERCENTILES, vals, strict=True)}
