"""Small dense helpers for the per-step path (3×3 inverses without LAPACK call overhead)."""

from __future__ import annotations

import numpy as np

__all__ = ["inv_det"]


def inv_det(A: np.ndarray) -> tuple[np.ndarray, float]:
    """(A⁻¹, det A) of a square matrix; closed-form cofactors for 3×3, LAPACK otherwise.

    The caller guarantees A is well conditioned (e.g. JJᵀ + μ²I) or handles det ≈ 0.
    """
    if A.shape != (3, 3):
        return np.linalg.inv(A), float(np.linalg.det(A))
    (a, b, c), (d, e, f), (g, h, i) = A.tolist()
    c00 = e * i - f * h
    c01 = f * g - d * i
    c02 = d * h - e * g
    det = a * c00 + b * c01 + c * c02
    r = 1.0 / det
    inv = np.array(
        (
            (c00 * r, (c * h - b * i) * r, (b * f - c * e) * r),
            (c01 * r, (a * i - c * g) * r, (c * d - a * f) * r),
            (c02 * r, (b * g - a * h) * r, (a * e - b * d) * r),
        )
    )
    return inv, det
