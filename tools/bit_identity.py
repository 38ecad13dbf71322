"""Record and compare simulation outputs bit for bit across a refactor (issue 19).

    python tools/bit_identity.py capture OUT [--no-campaigns]   # with the checkout to measure
    python tools/bit_identity.py compare BEFORE AFTER

``capture`` runs a fixed set of simulations on the Panda and the UR5 (the six scenarios at their
quick durations, the floor constraint, a plant variant, a comparison run without constraints,
the momentum observer without a known push, the Pinocchio plant without arm limits) and four
small campaigns (Panda, UR5, a drawn plant variant, an explicit --sca-model), and writes every
run's ``metrics.json`` (timings dropped) and ``log.npz``. ``compare`` reports every metric that
differs, every log array that is not bit-identical, and every key present on one side only;
it exits 1 when anything differs. To measure a commit, capture from ``git archive COMMIT`` with
``PYTHONPATH`` pointing at it (and OMP/OPENBLAS_NUM_THREADS=1 for determinism).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

#: Metrics that measure the machine, not the run.
IGNORED = {"wall_s", "runtime_s", "code_sha256", "campaign_fingerprint", "fingerprint", "models",
           "model_dir", "model_files", "workers", "workers_used"}


def _clean(m: Any) -> Any:
    if isinstance(m, dict):
        return {k: _clean(v) for k, v in m.items() if k not in IGNORED and not k.endswith("_us")}
    if isinstance(m, list):
        return [_clean(v) for v in m]
    return m


def _runs() -> dict[str, Any]:
    from boundary_learn.simulation.runner import simulate
    from boundary_learn.simulation.scenarios import get_scenario
    from boundary_learn.simulation.variants import PlantVariant

    var = PlantVariant(payload_kg=0.5, mass_scale=1.05, qd_noise_rad_s=0.02,
                       control_period_s=0.002)

    def quick(name: str, arm: str) -> Any:
        sc = get_scenario(name, arm)
        return sc.with_duration(sc.quick_duration_s)

    def floor(arm: str) -> Any:
        sc = quick("perturb", arm)
        return dataclasses.replace(sc, constraints=sc.constraints | {"floor"})

    runs: dict[str, Any] = {f"panda_{n}": (lambda n=n: simulate(quick(n, "panda")))
                            for n in ("sca-jl", "eca-jl", "eca-perturbed", "sa-jl", "all",
                                      "perturb")}
    runs.update({
        "panda_perturb_floor": lambda: simulate(floor("panda")),
        "panda_perturb_variant": lambda: simulate(quick("perturb", "panda"), variant=var),
        "panda_sca_none": lambda: simulate(quick("sca-jl", "panda").without_constraints()),
        "panda_perturb_obs": lambda: simulate(quick("perturb", "panda"), observer_gain=50.0,
                                              external_torque_estimate=False),
        "panda_all_pin_noarm": lambda: simulate(quick("all", "panda"), plant="pinocchio",
                                                arm_limits=False),
        "ur5_perturb_floor": lambda: simulate(floor("ur5")),
        "ur5_perturb_variant": lambda: simulate(quick("perturb", "ur5"), variant=var),
    })
    runs.update({f"ur5_{n}": (lambda n=n: simulate(quick(n, "ur5")))
                 for n in ("sca-jl", "all", "perturb")})
    return runs


def _campaigns() -> dict[str, Any]:
    from boundary_learn.simulation.campaign import CampaignConfig
    from boundary_learn.simulation.variants import PlantVariant

    models = Path(__file__).resolve().parents[1] / "models"
    return {
        "camp_panda": CampaignConfig(episodes=3, seed=7, duration_s=3.0),
        "camp_ur5": CampaignConfig(episodes=2, seed=5, duration_s=3.0, robot="ur5"),
        "camp_variant": CampaignConfig(episodes=2, seed=3, duration_s=3.0, draw_plant=True,
                                       variant=PlantVariant(payload_kg=0.5,
                                                            qd_noise_rad_s=0.02)),
        "camp_sca_model": CampaignConfig(episodes=1, seed=9, duration_s=3.0,
                                         model_dir=str(models),
                                         sca_model=str(models / "panda_sca.npz")),
    }


def capture(out: Path, campaigns: bool) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name, fn in _runs().items():
        r = fn()
        (out / f"{name}.json").write_text(json.dumps(_clean(r.metrics), sort_keys=True,
                                                     default=str, indent=1))
        np.savez(out / f"{name}.npz", **r.log)
        print(name, flush=True)
    if campaigns:
        from boundary_learn.simulation.campaign import run_campaign

        for name, cfg in _campaigns().items():
            run_campaign(cfg, out / name, force=True)
            print(name, flush=True)


def _diff(a: Any, b: Any, path: str, out: list[str]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k in IGNORED or k.endswith("_us"):
                continue
            if k not in a or k not in b:
                out.append(f"{path}/{k}: only {'before' if k in a else 'after'}")
            else:
                _diff(a[k], b[k], f"{path}/{k}", out)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (u, v) in enumerate(zip(a, b, strict=True)):
            _diff(u, v, f"{path}[{i}]", out)
    elif a != b:
        out.append(f"{path}: {str(a)[:80]} != {str(b)[:80]}")


def _logs(a: Path, b: Path, path: str, out: list[str]) -> None:
    with np.load(a) as la, np.load(b) as lb:
        for k in sorted(set(la.files) | set(lb.files)):
            if k not in la.files or k not in lb.files:
                out.append(f"{path} log {k}: only {'before' if k in la.files else 'after'}")
            elif la[k].shape != lb[k].shape or not np.array_equal(la[k], lb[k], equal_nan=True):
                out.append(f"{path} log {k}: differs")


def compare(before: Path, after: Path) -> list[str]:
    out: list[str] = []
    for fa in sorted(before.glob("*.json")):
        fb = after / fa.name
        if not fb.is_file():
            out.append(f"{fa.stem}: missing after")
            continue
        _diff(json.loads(fa.read_text()), json.loads(fb.read_text()), fa.stem, out)
        _logs(fa.with_suffix(".npz"), fb.with_suffix(".npz"), fa.stem, out)
    for da in sorted(p for p in before.iterdir() if p.is_dir()):
        db = after / da.name
        _diff(json.loads((da / "campaign.json").read_text()),
              json.loads((db / "campaign.json").read_text()), da.name, out)
        for ep in sorted(da.glob("episode-*")):
            _diff(json.loads((ep / "metrics.json").read_text()),
                  json.loads((db / ep.name / "metrics.json").read_text()),
                  f"{da.name}/{ep.name}", out)
            _logs(ep / "log.npz", db / ep.name / "log.npz", f"{da.name}/{ep.name}", out)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("capture")
    c.add_argument("out", type=Path)
    c.add_argument("--no-campaigns", action="store_true")
    d = sub.add_parser("compare")
    d.add_argument("before", type=Path)
    d.add_argument("after", type=Path)
    args = ap.parse_args()
    if args.cmd == "capture":
        capture(args.out, not args.no_campaigns)
        return 0
    diffs = compare(args.before, args.after)
    for line in diffs:
        print(line)
    print(f"differences: {len(diffs)}")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
