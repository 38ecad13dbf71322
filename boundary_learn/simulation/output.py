"""Write one run's outputs: ``metrics.json``, ``log.npz`` and the PNG figures."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn.robot.srdf import atomic_write_text
from boundary_learn.simulation.runner import SimulationResult

__all__ = ["write_run"]



def fmt_value(v: Any) -> str:
    """A metric as report text: None → "–", a float to 4 significant digits, a dict as
    "key value, …"."""
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, dict):
        return ", ".join(f"{k} {fmt_value(x)}" for k, x in v.items()) or "–"
    return str(v)

def _jsonable(o: Any) -> Any:
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, float) and not np.isfinite(o):
        return None
    return o


def write_run(result: SimulationResult, out_dir: str | Path, *, plots: bool = True
              ) -> dict[str, Any]:
    """Write ``metrics.json``, ``log.npz`` (and PNGs) into ``out_dir``; return the metrics with
    the written file names under ``"files"``."""
    from boundary_learn.simulation.plots import plot_runs

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # atomic: a crash (or a reader) never sees a half-written log or metrics file; metrics.json
    # is written last, so its presence means the run's files are complete
    tmp = out / ".log.tmp.npz"
    np.savez_compressed(tmp, **result.log)  # type: ignore[arg-type]
    os.replace(tmp, out / "log.npz")
    metrics = dict(result.metrics)
    files = {"log": "log.npz"}
    if plots:
        files.update(plot_runs([result], out))
    metrics["files"] = files
    atomic_write_text(out / "metrics.json", json.dumps(_jsonable(metrics), indent=2) + "\n")
    return metrics
