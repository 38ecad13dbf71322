"""``bench codegen``: generated C vs the numpy evaluator, per model form, ratios from one run.

For every model file: the single-configuration control-loop call (value + gradient + directional
curvature q̇ᵀ∇²Γq̇; JSDF: every link at one point) through the numpy evaluator
(``evaluate_directional(..., checked=False)``), through the compiled back-end from Python
(ctypes, what a Python controller gets) and as the generated C itself (the C batch function's
time per configuration: each row is one independent single-q evaluation, no Python in the loop);
and batched value + gradient + Hessian over B configurations (numpy ``evaluate`` vs the C batch
function via the back-end). Medians of repeated calls (``time.perf_counter``), same process,
numpy first then C per model; the process is pinned to one CPU (Linux) while timing.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn.export.c.compiled import to_compiled
from boundary_learn.export.c.generator import form_key, load_any

TARGET_RATIO = 10.0


def _median_us(fn: Callable[[], Any], repeats: int) -> float:
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts) * 1e6)


def _time_model(path: Path, batch: int, repeats: int, seed: int) -> dict[str, Any]:
    """One model's timings and ratios (see the module docstring)."""
    m = load_any(path, check_limits="ignore")
    c = to_compiled(m)
    rng = np.random.default_rng(seed)
    q = rng.uniform(m.q_low, m.q_high)
    dq = rng.normal(size=m.n_joints)
    qb = rng.uniform(m.q_low, m.q_high, (batch, m.n_joints))
    dqb = rng.normal(size=(batch, m.n_joints))
    lib = c._lib
    if m.kind in ("sca", "sca_svm"):
        t_np = _median_us(lambda: m.evaluate_directional(q, dq, checked=False), repeats)
        t_py = _median_us(lambda: c.evaluate_directional(q, dq, checked=False), repeats)
        t_raw = _median_us(lambda: c.directional_batch(qb, dqb), 10) / batch
        t_bnp = _median_us(lambda: m.evaluate(qb), 3)
        t_bc = _median_us(lambda: c.evaluate(qb), 3)
    else:
        x = np.array([[0.45, -0.15, 0.45]])
        xb = rng.uniform(-0.5, 0.5, (batch, 3)) + np.array([0.3, 0.0, 0.45])
        t_np = _median_us(lambda: m.evaluate_directional(q, dq, x, checked=False),
                          repeats)
        t_py = _median_us(lambda: c.evaluate_directional(q, dq, x, checked=False),
                          repeats)
        nl, n = m.n_links, m.n_joints
        bufs = [np.empty((batch, nl)), np.empty((batch, nl, n)), np.empty((batch, nl))]
        ptrs = [a.ctypes.data for a in (qb, dqb, xb, *bufs)]
        t_raw = _median_us(lambda: lib.directional_batch(batch, *ptrs), 10) / batch
        t_bnp = _median_us(lambda: m.evaluate(qb, xb), 3)
        t_bc = _median_us(lambda: c.evaluate(qb, xb), 3)
    return {
        "form": form_key(m),
        "single_directional_us": {"numpy": t_np, "c_from_python": t_py, "c": t_raw},
        "single_directional_ratio": {"c_from_python": t_np / t_py, "c": t_np / t_raw},
        f"batch{batch}_hessian_ms": {"numpy": t_bnp / 1e3, "c": t_bc / 1e3},
        "batch_hessian_ratio": t_bnp / t_bc,
        "meets_target": bool(t_np / t_raw >= TARGET_RATIO),
    }


def run(models: list[Path], *, batch: int = 1000, repeats: int = 300,
        seed: int = 0) -> dict[str, Any]:
    """Timings (µs) and ratios per model file (see the module docstring)."""
    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    if affinity:
        os.sched_setaffinity(0, {max(affinity)})
    out: dict[str, Any] = {}
    try:
        for path in models:
            out[Path(path).name] = _time_model(path, batch, repeats, seed)
    finally:
        if affinity:
            os.sched_setaffinity(0, affinity)
    return {"models": out, "batch": batch, "target_ratio_single": TARGET_RATIO,
            "pinned_cpu": max(affinity) if affinity else None}
