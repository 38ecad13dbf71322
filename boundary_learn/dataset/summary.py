"""The summary counts a dataset's manifest records (``counts``), computed from its rows.

One definition for the samplers that write them and for
:func:`~boundary_learn.dataset.store.verify_counts`, which recomputes them from the shards, so
the dataset layer needs nothing from the samplers above it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["BAND_LABELS", "DISTANCE_BANDS_M", "HIST_EDGES_M", "HIST_LABELS",
           "jsdf_histogram", "summarize"]

#: Self-collision rows: bands of the exact minimum distance over the checked pairs (m).
DISTANCE_BANDS_M = (-np.inf, 0.0, 0.001, 0.01, 0.05, 0.10, np.inf)
BAND_LABELS = ("<0 (penetrating)", "0–1 mm", "1 mm–1 cm", "1–5 cm", "5–10 cm", "≥10 cm")

#: JSDF rows: bands of the signed distance from a point to a link's surface (m).
HIST_EDGES_M = (-np.inf, 0.0, 0.01, 0.03, 0.10, 0.30, np.inf)
HIST_LABELS = ("<0 (inside)", "0–1 cm", "1–3 cm", "3–10 cm", "10–30 cm", "≥30 cm")


def summarize(collided: np.ndarray, min_distance: np.ndarray) -> dict[str, Any]:
    """Counts, collided fraction and the distance-band histogram of self-collision rows
    (``min_distance`` in m; NaN/inf where not computed)."""
    n = len(collided)
    finite = np.isfinite(min_distance)
    hist, _ = np.histogram(min_distance[finite], bins=DISTANCE_BANDS_M)
    return {
        "rows": int(n),
        "collided": int(collided.sum()),
        "free": int(n - collided.sum()),
        "collided_fraction": float(collided.mean()) if n else 0.0,
        "distance_computed": int(finite.sum()),
        "distance_bands": {lab: int(h) for lab, h in zip(BAND_LABELS, hist, strict=True)},
    }


def jsdf_histogram(distances: np.ndarray, link_names: Sequence[str]
                   ) -> dict[str, dict[str, int]]:
    """{link: {band: rows}} of JSDF rows (``distances`` (rows, links), m)."""
    d = np.asarray(distances)
    return {name: {lab: int(c) for lab, c in zip(
                HIST_LABELS, np.histogram(d[:, i], bins=HIST_EDGES_M)[0], strict=True)}
            for i, name in enumerate(link_names)}
