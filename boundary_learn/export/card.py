"""Model cards: a Markdown README generated from a model file's own metadata."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from boundary_learn.export.kinds import model_form
from boundary_learn.export.modelfile import read_model_file


def _pct(x: float) -> str:
    return f"{100 * x:.2f} %"


def model_card(path: str | Path, *, commands: list[str] | None = None,
               notes: str = "") -> str:
    """Markdown description of the model file at ``path`` (architecture, data, metrics)."""
    meta, arrays = read_model_file(path)
    p = Path(path)
    tr = meta.get("training", {})
    lines = [f"# `{p.name}` — {meta['kind'].upper()} ({meta.get('form', '')})", ""]
    lines += [f"- robot: `{meta['robot']['name']}`, URDF sha256 `{meta['robot']['urdf_sha256']}`",
              f"- joints: {', '.join(meta['robot']['joint_names'])}",
              *([f"- checked link pairs: {len(meta['robot']['allowed_pairs'])} (pair-set sha256 "
                 f"`{meta['robot'].get('pair_set_sha256', '')[:16]}…`)"]
                if meta["robot"].get("allowed_pairs") is not None else []),
              f"- units: {json.dumps(meta.get('units', {}), ensure_ascii=False)}",
              f"- architecture: {json.dumps(meta.get('architecture', {}))}",
              f"- parameters: {sum(int(a.size) for a in arrays.values())}",
              f"- toolkit version: {meta.get('toolkit_version')}, file format "
              f"v{meta.get('format_version')}"]
    if tr:
        lines += [f"- training data: `{tr.get('data')}` (manifest sha256 "
                  f"`{tr.get('data_manifest_sha256', '')[:16]}…`)"]
        cfg = tr.get("config", {})
        lines += [f"- training config: `{json.dumps(cfg)}`"]
        for k in ("train_rows", "epochs_run", "best_epoch", "stopped", "seconds_this_run",
                  "device"):
            if k in tr:
                lines.append(f"- {k.replace('_', ' ')}: {tr[k]}")
    if commands:
        lines += ["", "## How it was made", "", "```bash", *commands, "```"]
    m = meta.get("metrics", {})
    lines += ["", "## Metrics (exact-geometry labels, held-out data never used in training)", ""]
    lines += _sca_metrics(m) if model_form(meta, p).card == "sca" else _jsdf_metrics(m)
    if meta.get("certification_pairs"):
        lines += ["", "## Per-pair certification (exact per-pair geometry)", ""]
        lines += pair_certification_lines(meta["certification_pairs"])
    if meta.get("certification", {}).get("kind") == "jsdf":
        lines += ["", "## Certification (over-estimation near the links, exact geometry)", ""]
        lines += jsdf_certification_lines(meta["certification"])
    elif meta.get("certification"):
        lines += ["", "## Certification (level sets against exact geometry)", ""]
        lines += certification_lines(meta["certification"])
    if notes:
        lines += ["", "## Notes", "", notes]
    return "\n".join(lines) + "\n"


def _sca_metrics(m: dict[str, Any]) -> list[str]:
    if "uniform" not in m:
        return ["(no test-set metrics recorded)"]
    out = ["| test set | rows | accuracy | FNR (collided → free) | FPR (free → collided) |",
           "|---|---|---|---|---|"]
    for key, label in (("uniform", "uniform"), ("near_boundary", "near boundary |d| ≤ 2 cm"),
                       ("uniform_at_margin", "uniform, at the zero-FNR margin ε"),
                       ("near_boundary_at_margin", "near boundary, at ε")):
        r = m[key]
        out.append(f"| {label} | {r['rows']} | {_pct(r['accuracy'])} | {_pct(r['fnr'])} | "
                   f"{_pct(r['fpr'])} |")
    out += ["", f"Zero-FNR margin ε (uniform test): **{m['zero_fnr_margin']:.4g}** — predict "
            "free only where Γ(q) > ε."]
    ts = m.get("test_sets", {})
    for k, v in ts.items():
        out.append(f"- {k} test set: `{v['path']}` ({v['rows']} rows, manifest sha256 "
                   f"`{v['manifest_sha256'][:16]}…`)")
    return out


def _jsdf_metrics(m: dict[str, Any]) -> list[str]:
    if "per_link" not in m:
        return ["(no test-set metrics recorded)"]
    out = ["| link | MAE cm | RMSE cm | max cm | near (≤10 cm) MAE cm | near RMSE cm | "
           "near max cm |", "|---|---|---|---|---|---|---|"]
    for k, v in m["per_link"].items():
        out.append(f"| {k} | {v['mae_cm']:.3f} | {v['rmse_cm']:.3f} | {v['max_cm']:.2f} | "
                   f"{v['near_mae_cm']:.3f} | {v['near_rmse_cm']:.3f} | {v['near_max_cm']:.2f} |")
    out += ["", f"Worst per-link near-surface MAE: **{m['worst_near_mae_cm']:.3f} cm**; worst "
            f"max error: **{m['worst_max_cm']:.2f} cm**."]
    ts = m.get("test_set", {})
    if ts:
        out.append(f"- test set: `{ts.get('path')}` ({ts.get('rows')} rows)")
    return out


def _cm(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.2f}"


def certification_lines(c: dict[str, Any]) -> list[str]:
    """Markdown of a ``certification`` record (see :mod:`boundary_learn.certify`)."""
    rows = [c["level_set"], *c.get("other_levels", [])]
    if c.get("margin_stats"):
        rows.append(c["margin_stats"])
    margin = c.get("margin")
    old = {s["level"] for s in c.get("other_levels", [])}
    out = ["| level Γ = L | level-set points N | truly colliding | 95 % upper bound | true "
           "distance p1 / p10 / p50 / p90 (cm) |", "|---|---|---|---|---|"]
    for s in sorted(rows, key=lambda s: s["level"]):
        p = s["distance_percentiles_m"]
        tag = (" (certified ε\\*)" if margin is not None and s["level"] == margin else
               " (old zero-FNR ε)" if s["level"] in old else "")
        out.append(f"| {s['level']:.4g}{tag} | {s['n']} | {s['colliding']} | "
                   f"{s['colliding_ub95']:.2g} | {_cm(p['p1'])} / {_cm(p['p10'])} / "
                   f"{_cm(p['p50'])} / {_cm(p['p90'])} |")
    out.append("")
    if margin is None:
        out.append("Certified margin ε\\*: **not found** (every level tried had colliding "
                   "level-set points).")
    else:
        out.append(f"Certified margin ε\\* = **{margin:.4g}**: the smallest level tried whose "
                   f"level set had no colliding point among {c['margin_stats']['n']} fresh "
                   "samples; the evaluator's default `margin` (the controller's ε_SCA).")
    acc = c.get("accuracy", {})
    for key, label in (("uniform", "uniform"), ("near_boundary", "near boundary |d| ≤ 2 cm")):
        a = acc.get(key)
        if not a:
            continue
        parts = []
        for name, what in (("at_level", "Γ > L"), ("at_old_margin", "Γ > old ε"),
                           ("at_margin", "Γ > ε\\*")):
            v = a.get(name)
            if isinstance(v, dict):
                parts.append(f"{what}: acc {_pct(v['accuracy'])}, FNR {_pct(v['fnr'])}, FPR "
                             f"{_pct(v['fpr'])}")
        out.append(f"- {label} (fresh, {a['rows']} rows): " + "; ".join(parts))
    fs = (acc.get("uniform") or {}).get("at_margin", {}).get("free_space")
    if fs:
        from boundary_learn.training.metrics import describe_free_space

        out.append("- free space given away at ε\\* (fresh uniform configurations, exact "
                   "labels, share refused by true distance to collision): "
                   + describe_free_space(fs))
    cfg = c.get("config", {})
    out.append(f"- seed {cfg.get('seed')}, level-set tolerance {cfg.get('tol')}, "
               f"{c.get('seconds', 0):.0f} s; labels: mesh BVH collision, convex signed distance; "
               "bound: one-sided 95 % Clopper–Pearson")
    return out


def pair_certification_lines(c: dict[str, Any]) -> list[str]:
    """Markdown of a pairwise model's ``certification_pairs`` record
    (:mod:`boundary_learn.certify.pairwise`)."""
    out = ["| pair | joints between | margin ε_p cm (superlevel start) | level set: colliding / N "
           "(95 % UB) | true distance on it p10 / p50 / p90 cm | data rows: colliding / false "
           "accepts |", "|---|---|---|---|---|---|"]
    for r in c["pairs"]:
        d = r.get("level_distance_m") or {}
        ub = r.get("level_colliding_ub95")
        out.append(f"| {r['pair'][0]}–{r['pair'][1]} | {len(r['chain_joints'])} | "
                   f"{_cm(r['margin_m'])} ({_cm(r['superlevel_margin_m'])}) | "
                   f"{r['level_colliding']} / {r['level_points']} "
                   f"({'—' if ub is None else f'{ub:.2g}'}) | {_cm(d.get('p10'))} / "
                   f"{_cm(d.get('p50'))} / {_cm(d.get('p90'))} | {r['rows_colliding']} / "
                   f"{r['false_accepts_rows']} |")
    out += ["", f"All pairs certified: **{c['certified']}**. Covers: {c.get('covers', '')}.",
            f"- seed {c.get('seed')}, {c.get('n_level')} level-set points per pair, margin step "
            f"{_cm(c.get('step_m'))} cm, {c.get('seconds', 0):.0f} s; data: "
            f"{json.dumps(c.get('data', {}))}"]
    return out


def jsdf_certification_lines(c: dict[str, Any]) -> list[str]:
    """Markdown of a JSDF ``certification`` record (:mod:`boundary_learn.certify.jsdf`)."""
    cfg = c.get("config", {})
    band = f"{_cm(cfg.get('band_min_m'))}–{_cm(cfg.get('band_max_m'))} cm"
    out = [f"Over-estimation e = Γ − d (cm; d the exact distance, {cfg.get('n_per_link')} "
           f"(q, x) per link at true distance {band}, q uniform in the {cfg.get('joint_range')} "
           "joint range):", "",
           "| link | max e | p50 / p90 / p99 / p99.9 e | p99 abs error | over-estimated |",
           "|---|---|---|---|---|"]
    rows = [*c.get("per_link", {}).items(), ("**all**", c.get("overall", {}))]
    for name, s in rows:
        qs = s["over_estimation_quantiles_m"]
        out.append(f"| {name} | {_cm(s['max_over_estimation_m'])} | "
                   + " / ".join(_cm(qs[k]) for k in ("p50", "p90", "p99", "p99.9"))
                   + f" | {_cm(s['abs_error_quantiles_m']['p99'])} | "
                   f"{_pct(s['over_estimated_fraction'])} |")
    out += ["", f"Certified C3 margin ε\\* = **{100 * c['margin']:.3f} cm**: the largest "
            "over-estimation measured; with 95 % confidence at most "
            f"{c['exceed_ub95']:.2g} of each link's band (as sampled) is over-estimated by "
            f"more than ε\\* (Clopper–Pearson, 0 of n). `simulate` adds it to C3's clearance "
            f"ε_ECA (2 cm); it covers spheres of radius {band}.",
            f"- seed {cfg.get('seed')}, {c.get('seconds', 0):.0f} s"]
    return out


def certification_table(paths: list[Path]) -> list[str]:
    """One Markdown table comparing the certifications of several model files (Γ = 0, the old
    zero-FNR margin, the certified ε\\*); files without a certification are listed as such."""
    out = ["| file | Γ = 0: colliding / N (95 % UB) | p1 / p10 / p50 / p90 cm | old ε: "
           "colliding / N | p1 / p50 / p90 cm | **ε\\***: colliding / N (95 % UB) | "
           "p1 / p10 / p50 / p90 cm | "
           "uniform acc Γ>0 / Γ>ε\\* | near-boundary acc Γ>0 / Γ>ε\\* |",
           "|---|---|---|---|---|---|---|---|---|"]
    for p in paths:
        meta, _ = read_model_file(p)
        c = meta.get("certification")
        if not c:
            out.append(f"| `{p.name}` | (not certified) | | | | | | | |")
            continue
        z = c["level_set"]
        olds = c.get("other_levels") or [None]
        o = olds[0]
        ms = c.get("margin_stats")
        pc, full = _pcts, ("p1", "p10", "p50", "p90")
        acc = c.get("accuracy", {})
        out.append(
            f"| `{p.name}` | {z['colliding']} / {z['n']} ({z['colliding_ub95']:.2g}) | "
            f"{pc(z, full)} | "
            + (f"{o['level']:.4g}: {o['colliding']} / {o['n']} | {pc(o, ('p1', 'p50', 'p90'))} | "
               if o else "— | — | ")
            + (f"**{c['margin']:.4g}**: {ms['colliding']} / {ms['n']} "
               f"({ms['colliding_ub95']:.2g}) | {pc(ms, full)} | " if ms else "not found | — | ")
            + f"{_acc_pair(acc, 'uniform')} | {_acc_pair(acc, 'near_boundary')} |")
    return out


def _pcts(s: dict[str, Any], keys: tuple[str, ...]) -> str:
    return " / ".join(_cm(s["distance_percentiles_m"][k]) for k in keys)


def _acc_pair(acc: dict[str, Any], key: str) -> str:
    r = acc.get(key, {})
    v0, v1 = r.get("at_level"), r.get("at_margin")
    return f"{_pct(v0['accuracy'])} / {_pct(v1['accuracy'])}" if v0 and v1 else "—"
