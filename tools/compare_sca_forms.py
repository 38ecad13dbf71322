"""Compare SCA forms on what a CBF relies on: certified margin and where its level set lies.

For every model: the certified margin ε* (:func:`boundary_learn.certify.certify` — smallest level
whose N sampled level-set points are all collision-free, verified on N fresh points), the
colliding count / N and its 95 % Clopper–Pearson bound at ε*, the true signed distance p50/p90
of the level set at ε* (convex hulls, cm), uniform and near-boundary (|d| ≤ 2 cm) accuracy at
Γ = 0 on the independent test datasets (exact labels), ROC / PR AUC on the near-boundary set
(scikit-learn; collided = positive, score −Γ) and the time of one ``evaluate_directional`` call
(value, gradient, q̇ᵀ∇²Γq̇ at one q; median over repeated calls, µs, one core).

Writes ``models/sca_comparison.md`` and ``models/sca_comparison.json``. Results are cached per
model in the JSON (keyed by the model file's metadata digest and the settings), so a re-run
only measures what changed (``--redo`` to measure everything again).

Usage (the shipped table; the stage-2 model is not shipped, see datasets/README.md)::

    python tools/compare_sca_forms.py --data /work/data --n 20000 --seed 7 \
        [--model NAME=PATH ...] [--svm-n 4000] [--svm-test-rows 200000]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn import load_dataset, load_model
from boundary_learn.certify.certify import certify
from boundary_learn.export.modelfile import read_model_file
from boundary_learn.export.svm import load_svm
from boundary_learn.robot.model import RobotModel
from boundary_learn.training.metrics import sca_classification_metrics
from boundary_learn.training.svm import sklearn_scores

ROOT = Path(__file__).resolve().parent.parent
MODELS = ROOT / "models"

DEFAULT_MODELS = [
    ("paper classification net", "panda_sca_paper_arch.npz"),
    ("shipped default (classification, 256-wide)", "panda_sca.npz"),
    ("distance form (128-wide)", "panda_sca_distance.npz"),
    ("refined distance form (stage 1: 4 rounds, conservative)", "panda_sca_refined.npz"),
    ("RBF SVM (10 k boundary rows)", "panda_sca_svm.npz"),
]


def _load(path: Path, robot: RobotModel) -> Any:
    meta, _ = read_model_file(path)
    if meta.get("kind") == "sca_svm":
        return load_svm(path, robot=robot)
    return load_model(path, robot=robot)


def step_time_us(model: Any, repeats: int = 3000, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    qs = model.lower + rng.random((64, model.n_joints)) * (model.upper - model.lower)
    dqs = rng.standard_normal((64, model.n_joints))
    for i in range(200):
        model.evaluate_directional(qs[i % 64], dqs[i % 64], checked=False)
    ts = np.empty(repeats)
    for i in range(repeats):
        t = time.perf_counter()
        model.evaluate_directional(qs[i % 64], dqs[i % 64], checked=False)
        ts[i] = time.perf_counter() - t
    return float(np.median(ts) * 1e6)


def accuracy_at_zero(model: Any, data: Path, rows: int | None) -> dict[str, Any]:
    u = load_dataset(data / "panda_sca_uniform_test")
    nb = load_dataset(data / "panda_sca_boundary_test")
    qu, cu = np.asarray(u.q), np.asarray(u.collided)
    d = np.asarray(nb.min_distance)
    sel = np.abs(d) <= 0.02
    qn, cn = np.asarray(nb.q)[sel], np.asarray(nb.collided)[sel]
    if rows is not None:
        qu, cu = qu[:rows], cu[:rows]
        qn, cn = qn[: rows // 4], cn[: rows // 4]
    gu, gn = np.asarray(model.value(qu)), np.asarray(model.value(qn))
    out = {"uniform": sca_classification_metrics(gu, cu),
           "near_boundary": sca_classification_metrics(gn, cn),
           "near_boundary_sklearn": sklearn_scores(gn, cn),
           "uniform_sklearn": sklearn_scores(gu, cu)}
    return out


def measure(name: str, path: Path, robot: RobotModel, data: Path, n: int, seed: int,
            test_rows: int | None) -> dict[str, Any]:
    m = _load(path, robot)
    t0 = time.perf_counter()
    cert = certify(m, robot, n=n, seed=seed, other_levels=[], n_uniform=0, n_near=0)
    t1 = time.perf_counter()
    acc = accuracy_at_zero(m, data, test_rows)
    ms = cert.margin_stats.to_dict() if cert.margin_stats else None
    return {
        "name": name, "file": path.name, "form": m.meta.get("form"),
        "units": m.meta.get("units", {}).get("output"),
        "arrays_digest": arrays_digest(m.meta),
        "settings": {"n": n, "seed": seed, "test_rows": test_rows},
        "margin": cert.margin, "margin_stats": ms,
        "zero_level": cert.level_set.to_dict(),
        "accuracy_at_zero": acc,
        "step_us": step_time_us(m),
        "seconds": {"certify": t1 - t0, "total": time.perf_counter() - t0},
    }


def arrays_digest(meta: dict[str, Any]) -> str:
    """Identity of a model's numbers (not of its metadata, which certification rewrites)."""
    import hashlib

    return hashlib.sha256(json.dumps(meta.get("array_sha256", {}), sort_keys=True).encode()
                          ).hexdigest()


def _pct(x: float) -> str:
    return f"{100 * x:.2f} %"


def _cm(x: Any) -> str:
    return "—" if x is None else f"{100 * x:.2f}"


def table(rows: list[dict[str, Any]]) -> str:
    head = ("| model | file | ε* (model units) | colliding / N at ε* | ub95 at ε* | "
            "true d p50 / p90 at ε* (cm) | at Γ = 0: colliding / N | uniform acc | "
            "near-boundary acc | near ROC AUC | step µs |")
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        ms = r["margin_stats"]
        z = r["zero_level"]
        a = r["accuracy_at_zero"]
        eps = "none found" if r["margin"] is None else (
            f"{100 * r['margin']:.2f} cm" if r["form"] == "distance" else f"{r['margin']:.3g}")
        if ms:
            p = ms["distance_percentiles_m"]
            col = f"{ms['colliding']} / {ms['n']}"
            ub = f"{ms['colliding_ub95']:.1e}"
            dd = f"{_cm(p.get('p50'))} / {_cm(p.get('p90'))}"
        else:
            col = ub = dd = "—"
        lines.append(
            f"| {r['name']} | `{r['file']}` | {eps} | {col} | {ub} | {dd} | "
            f"{z['colliding']} / {z['n']} | {_pct(a['uniform']['accuracy'])} "
            f"({a['uniform']['rows']:,} rows) | {_pct(a['near_boundary']['accuracy'])} "
            f"({a['near_boundary']['rows']:,}) | "
            f"{a['near_boundary_sklearn']['roc_auc']:.4f} | {r['step_us']:.0f} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("/work/data"),
                    help="folder with panda_sca_uniform_test and panda_sca_boundary_test")
    ap.add_argument("--n", type=int, default=20_000, help="level-set points per level")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--svm-n", type=int, default=4000, help="level-set points for the SVM")
    ap.add_argument("--svm-test-rows", type=int, default=200_000,
                    help="uniform test rows for the SVM (near-boundary: a quarter)")
    ap.add_argument("--model", action="append", default=None, metavar="NAME=PATH",
                    help="models to compare (default: the shipped ones)")
    ap.add_argument("--out", type=Path, default=MODELS / "sca_comparison")
    ap.add_argument("--redo", action="store_true")
    args = ap.parse_args()
    robot = RobotModel.from_preset("panda")
    if args.model:
        specs = [(s.split("=", 1)[0], Path(s.split("=", 1)[1])) for s in args.model]
    else:
        specs = [(nm, MODELS / f) for nm, f in DEFAULT_MODELS if (MODELS / f).is_file()]
    jpath = args.out.with_suffix(".json")
    cache = {r.get("arrays_digest"): r for r in json.loads(jpath.read_text())["rows"]} \
        if jpath.is_file() and not args.redo else {}
    rows = []
    for name, path in specs:
        meta, _ = read_model_file(path)
        is_svm = meta.get("kind") == "sca_svm"
        n = args.svm_n if is_svm else args.n
        tr = args.svm_test_rows if is_svm else None
        old = cache.get(arrays_digest(meta))
        if old and old.get("settings") == {"n": n, "seed": args.seed, "test_rows": tr}:
            rows.append(dict(old, name=name, file=path.name))
            continue
        print(f"measuring {name} ({path}) on {n} level-set points ...", flush=True)
        rows.append(measure(name, path, robot, args.data, n, args.seed, tr))
        jpath.write_text(json.dumps({"rows": rows}, indent=1))
    jpath.write_text(json.dumps({"rows": rows}, indent=1))
    md = [
        "# SCA forms compared: certified margin and level-set fidelity",
        "",
        "Generated by `python tools/compare_sca_forms.py` (numbers in `sca_comparison.json`). "
        "ε*: the smallest level whose sampled level set has no truly colliding point "
        "(`boundary_learn.certify.certify`: bracket + bisection, then verification on N fresh "
        "points; exact labels: mesh BVH collision, convex signed distance). Distance models' "
        "levels are metres, classification/SVM levels are logits / decision values. Accuracy at "
        "Γ = 0 on the independent test datasets of `datasets/` (uniform seed 1, near-boundary "
        "|d| ≤ 2 cm from seed 2); ROC AUC with scikit-learn (collided positive, score −Γ). Step: "
        "one `evaluate_directional` call (value, gradient, q̇ᵀ∇²Γq̇), median µs, this 2-core "
        "machine shared with other jobs.",
        "",
        f"Settings: N = {args.n} level-set points per level (SVM: {args.svm_n}, its accuracy on "
        f"the first {args.svm_test_rows:,} uniform rows — kernel evaluation is slow), seed "
        f"{args.seed}.",
        "",
        table(rows),
        "",
        "ε* grows with N (rarer colliding points are found): the certification of the shipped "
        "refined model on 100 000 points per level (`boundary-learn certify --n 100000 --seed 11 "
        "--write`, in its metadata and in `README.md`) gives ε* = 3.93 cm, 0 / 100 000 colliding "
        "(ub95 3.0e-5), true distance p50 / p90 4.21 / 5.53 cm; its unrefined base "
        "`panda_sca_distance.npz`, same seed and N: ε* = 4.43 cm, p50 / p90 4.49 / 6.26 cm (20 000 "
        "fresh points at that level). The same model certifies at "
        "2.8–4.3 cm on different 10 000-point seeds, so differences of a few mm between rows are "
        "within sampling noise. The structured candidate (per-link JSDF SDFs composed with FK, "
        "smooth-min over allowed pairs) is not measured here.",
        "",
    ]
    args.out.with_suffix(".md").write_text("\n".join(md))
    print("\n".join(md))


if __name__ == "__main__":
    main()
