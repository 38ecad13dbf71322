"""Train the pairwise SCA form: one Tanh head per pair on its relative pose (PyTorch).

Every head ĥ_p is trained on its own rows of :class:`~boundary_learn.sampling.pair_data.PairData`
(exact per-pair signed distances, m) with all heads stacked in one batched network, so a step
costs one set of batched matmuls whatever the number of pairs. The loss is conservative:

    err = ĥ − t,  t = min(d, clip);  rows with d ≥ clip only penalise ĥ < clip,
    loss = mean( w_near · (1 + (α − 1)·[err > 0]) · (err / 1 cm)² ),  w_near = 1 + β e^{−|t|/ℓ}

(α the over-estimation weight: over-estimating a distance is what lets a collision through;
β, ℓ the near-contact emphasis). Inputs are normalised per pair and the normalisation and the
output scale are folded into the exported weights (:mod:`boundary_learn.export.pairwise`).
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from boundary_learn._version import __version__
from boundary_learn.errors import ConfigError
from boundary_learn.export.modelfile import write_model_file
from boundary_learn.export.pair_kinematics import N_FEATURES, PairKinematics
from boundary_learn.export.pairwise import (
    PairwiseSCAModel,
    pairwise_arrays,
    pairwise_meta,
)
from boundary_learn.export.tanh_core import MLPWeights
from boundary_learn.sampling.pair_data import PairData

__all__ = ["PairwiseConfig", "StackedHeads", "subset_pairs", "train_pairwise"]

_OUT_SCALE = 0.1  # network output unit: 10 cm


@dataclass
class PairwiseConfig:
    """Training configuration of the pairwise SCA form.

    Attributes:
        hidden: hidden widths of every head (Tanh).
        steps: optimiser steps (each sees ``batch`` rows of every pair).
        batch: rows per pair per step.
        lr: Adam learning rate (cosine-decayed to 2 % of it).
        clip_m: distances above this are only required to stay above it (m).
        over_weight: α, the weight of over-estimation relative to under-estimation.
        near_weight: β, the extra weight of near-contact rows.
        near_length_m: ℓ, the length scale of that emphasis (m).
        tau_m: τ, the smooth-minimum temperature of the aggregate Γ (m).
        val_fraction: rows of each pair held out for validation.
        seed: torch / numpy seed.
    """

    hidden: tuple[int, ...] = (64, 64)
    steps: int = 6000
    batch: int = 2048
    lr: float = 3e-3
    clip_m: float = 0.3
    over_weight: float = 4.0
    near_weight: float = 9.0
    near_length_m: float = 0.02
    tau_m: float = 0.005
    val_fraction: float = 0.05
    seed: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.hidden = tuple(int(h) for h in self.hidden)
        if not self.hidden or min(self.hidden) < 1:
            raise ConfigError(f"hidden widths must be positive, got {self.hidden}")
        for name in ("steps", "batch"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"{name} must be ≥ 1, got {getattr(self, name)}")
        for name in ("lr", "clip_m", "over_weight", "near_length_m", "tau_m"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be a positive number, got {v}")
        if not 0.0 < self.val_fraction < 0.5:
            raise ConfigError(f"val_fraction must be in (0, 0.5), got {self.val_fraction}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d


class StackedHeads(torch.nn.Module):
    """P Tanh MLPs of equal widths evaluated together: (P, B, 12) → (P, B) metres."""

    def __init__(self, n_pairs: int, hidden: tuple[int, ...], mu: torch.Tensor,
                 sd: torch.Tensor) -> None:
        super().__init__()
        widths = [N_FEATURES, *hidden, 1]
        self.weights = torch.nn.ParameterList()
        self.biases = torch.nn.ParameterList()
        for i, o in itertools.pairwise(widths):
            bound = 1.0 / math.sqrt(i)
            self.weights.append(torch.nn.Parameter(
                torch.empty(n_pairs, o, i, dtype=mu.dtype).uniform_(-bound, bound)))
            self.biases.append(torch.nn.Parameter(
                torch.empty(n_pairs, o, dtype=mu.dtype).uniform_(-bound, bound)))
        self.register_buffer("mu", mu)
        self.register_buffer("sd", sd)

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        mu: torch.Tensor = self.mu  # type: ignore[assignment]
        sd: torch.Tensor = self.sd  # type: ignore[assignment]
        x = (u - mu[:, None]) / sd[:, None]
        n = len(self.weights)
        for k in range(n):
            x = torch.baddbmm(self.biases[k][:, None], x, self.weights[k].transpose(1, 2))
            if k < n - 1:
                x = torch.tanh(x)
        return x[..., 0] * _OUT_SCALE

    def export(self) -> list[MLPWeights]:
        """Per-pair numpy networks on raw features, metres out (normalisation folded in)."""
        mu = self.mu.detach().cpu().numpy()  # type: ignore[operator]
        sd = self.sd.detach().cpu().numpy()  # type: ignore[operator]
        ws = [w.detach().cpu().numpy().astype(np.float64) for w in self.weights]
        bs = [b.detach().cpu().numpy().astype(np.float64) for b in self.biases]
        out = []
        for p in range(ws[0].shape[0]):
            w0 = ws[0][p] / sd[p][None, :]
            b0 = bs[0][p] - w0 @ mu[p]
            wl = [w0] + [w[p] for w in ws[1:]]
            bl = [b0] + [b[p] for b in bs[1:]]
            wl[-1] = wl[-1] * _OUT_SCALE
            bl[-1] = bl[-1] * _OUT_SCALE
            out.append(MLPWeights(tuple(wl), tuple(bl)))
        return out


def _pair_features(data: PairData, kin: PairKinematics) -> tuple[np.ndarray, np.ndarray]:
    """(features (P, R, 12) float32, distances (P, R)) — R rows per pair (the shortest pair's
    count; pairs with more rows are subsampled evenly)."""
    fu = kin.features(data.uniform_q).astype(np.float32)  # (N, P, 12)
    per_f, per_d = [], []
    for p in range(kin.n_pairs):
        sel = np.flatnonzero(data.focused_pair == p)
        ff = kin.features(data.focused_q[sel])[:, p].astype(np.float32) if sel.size else \
            np.zeros((0, N_FEATURES), np.float32)
        per_f.append(np.concatenate([fu[:, p], ff]))
        per_d.append(np.concatenate([data.uniform_d[:, p], data.focused_d[sel]]))
    r = min(len(d) for d in per_d)
    f = np.stack([x[np.linspace(0, len(x) - 1, r).astype(np.int64)] for x in per_f])
    d = np.stack([x[np.linspace(0, len(x) - 1, r).astype(np.int64)] for x in per_d])
    return f, d


def _loss(pred: torch.Tensor, d: torch.Tensor, cfg: PairwiseConfig) -> torch.Tensor:
    t = torch.clamp(d, max=cfg.clip_m)
    err = pred - t
    far = d >= cfg.clip_m
    err = torch.where(far, torch.clamp(err, max=0.0), err)
    w = 1.0 + cfg.near_weight * torch.exp(-t.abs() / cfg.near_length_m)
    w = w * torch.where(err > 0, cfg.over_weight, 1.0)
    return torch.mean(w * (err / 0.01) ** 2)


def train_pairwise(data: PairData, robot: Any, out: str | Path, cfg: PairwiseConfig, *,
                   pairs: list[tuple[str, str]] | None = None,
                   progress: Any = None) -> tuple[PairwiseSCAModel, dict[str, Any]]:
    """Train, export and write the pairwise SCA model; returns (evaluator, training record).

    ``pairs``: the pairs to learn (default: every pair of ``data``); pairs proved never to
    collide are left out by the caller. Pair margins start at 0 (uncertified): certify with
    :func:`boundary_learn.certify.pairwise.certify_pairs`.
    """
    t0 = time.perf_counter()
    if data.manifest["robot"]["urdf_sha256"] != robot.urdf_sha256:
        raise ConfigError("pair data were generated for another robot (URDF hash differs)")
    all_pairs = data.pairs
    use = list(all_pairs if pairs is None else pairs)
    missing = [p for p in use if p not in all_pairs]
    if missing:
        raise ConfigError(f"pairs {missing} are not in the pair data")
    sub = subset_pairs(data, use)
    tree = robot.tree
    kin = PairKinematics(tree, [(tree.link_index(a), tree.link_index(b)) for a, b in use],
                         robot.n_joints)
    feats, dist = _pair_features(sub, kin)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    n_rows = feats.shape[1]
    perm = rng.permutation(n_rows)
    n_val = max(1, int(cfg.val_fraction * n_rows))
    vi, ti = perm[:n_val], perm[n_val:]
    ft = torch.from_numpy(np.ascontiguousarray(feats[:, ti])).float()
    dt = torch.from_numpy(np.ascontiguousarray(dist[:, ti])).float()
    fv = torch.from_numpy(np.ascontiguousarray(feats[:, vi])).float()
    dv = torch.from_numpy(np.ascontiguousarray(dist[:, vi])).float()
    mu = ft.mean(dim=1)
    sd = ft.std(dim=1).clamp_min(1e-3)
    model = StackedHeads(len(use), cfg.hidden, mu, sd)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.steps, eta_min=0.02 * cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed)
    n_t = ft.shape[1]
    ar = torch.arange(len(use))[:, None]
    history = []
    for step in range(cfg.steps):
        idx = torch.randint(0, n_t, (len(use), cfg.batch), generator=gen)
        loss = _loss(model(ft[ar, idx]), dt[ar, idx], cfg)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if step % 500 == 0 or step == cfg.steps - 1:
            with torch.no_grad():
                vl = float(_loss(model(fv), dv, cfg))
            history.append({"step": step, "train_loss": float(loss.detach()), "val_loss": vl})
            if progress is not None:
                progress(step, cfg.steps, history[-1]["train_loss"], vl)
    heads = model.export()
    with torch.no_grad():
        pv = model(fv).numpy()
    dvn = dv.numpy()
    near = (dvn > -0.02) & (dvn < 0.05)
    err = pv - dvn
    per_pair = []
    for k, (a, b) in enumerate(use):
        e = err[k][near[k]]
        per_pair.append({
            "pair": [a, b], "chain_joints": [robot.joint_names[j] for j in kin.chain_q[k]],
            "val_mae_near_m": float(np.mean(np.abs(e))) if e.size else None,
            "val_over_p99_m": float(np.percentile(e, 99)) if e.size else None,
            "val_over_max_m": float(e.max()) if e.size else None,
        })
    seconds = time.perf_counter() - t0
    record = {"config": cfg.to_dict(), "pairs": per_pair, "history": history,
              "train_rows_per_pair": len(ti), "val_rows_per_pair": len(vi),
              "seconds": seconds, "torch_version": torch.__version__,
              "data_manifest": {k: data.manifest.get(k) for k in
                                ("kind", "n_uniform", "n_focused_per_pair", "seed")}}
    margins = np.zeros(len(use))
    meta = _meta(robot, tree, use, cfg, heads, record)
    path = write_model_file(out, pairwise_arrays(tree, heads, margins), meta)
    from boundary_learn import load_model

    return load_model(path, robot=robot), record


def subset_pairs(data: PairData, pairs: list[tuple[str, str]]) -> PairData:
    """The rows of ``data`` for ``pairs`` only (in that order)."""
    keep = [data.pairs.index(p) for p in pairs]
    sel, newp = _remap(data.focused_pair, keep)
    return PairData(list(pairs), data.uniform_q, data.uniform_d[:, keep], data.focused_q[sel],
                    data.focused_d[sel], newp, data.manifest)


def _remap(pair: np.ndarray, keep: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """(rows kept (bool), their new pair indices) for focused rows of pairs ``keep``."""
    lut = np.full(int(pair.max(initial=-1)) + 2, -1, dtype=np.int64)
    for new, old in enumerate(keep):
        lut[old] = new
    newp = lut[pair]
    sel = newp >= 0
    return sel, newp[sel]


def _meta(robot: Any, tree: Any, pairs: list[tuple[str, str]], cfg: PairwiseConfig,
          heads: list[MLPWeights], record: dict[str, Any]) -> dict[str, Any]:
    meta: dict[str, Any] = {
        "kind": "sca",
        "form": "pairwise",
        "robot": robot.identity(),
        "architecture": {"widths": heads[0].widths, "activation": "tanh", "output": "linear",
                         "heads": len(heads), "input": "relative pose features (12 per pair)",
                         "input_normalisation": "folded into layer 0"},
        "units": {"input": "rad", "output": "m (smooth min over pairs of head − pair margin)"},
        "sign": "positive = free",
        "training": record,
        "metrics": {},
        "toolkit_version": __version__,
    }
    meta.update(pairwise_meta(tree, pairs, cfg.tau_m))
    return meta
