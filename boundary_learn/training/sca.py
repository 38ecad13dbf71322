"""SCA trainer: the self-collision boundary Γ_SCA(q) as a Tanh MLP (PyTorch), exported to numpy.

Two forms:

``classification`` (the paper's)
    Two logits (γ₁ = free, γ₂ = collided), cross-entropy on the exact labels; exported as the
    single output Γ = γ₁ − γ₂ (positive = free, dimensionless).
``distance`` (beyond the paper)
    One output regressed to the signed minimum distance clipped to ±``distance_clip_m``
    (Huber loss on d / clip); exported in metres, so a CBF margin ε is a distance.
    ``overestimate_weight`` w > 1 makes the loss **conservative** (asymmetric): a residual
    Γ − d > 0 (the model says farther from collision than the truth — the unsafe error) costs w
    times the same-size under-estimate, so the learned level sets {Γ = ε} move into free space
    and the certified margin ε* (the smallest level whose level set is collision-free) can be
    small. See :func:`conservative_huber`.

Inputs are normalised by the joint limits (folded into the first layer on export).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from boundary_learn._version import __version__
from boundary_learn.dataset import load_dataset
from boundary_learn.errors import ConfigError
from boundary_learn.export.evaluators import SCAModel, mlp_to_arrays
from boundary_learn.export.input_map import PeriodicInputMap, periodic_joints
from boundary_learn.export.mlp import MLPWeights, mlp_value
from boundary_learn.export.modelfile import write_model_file
from boundary_learn.training.loop import LoopConfig, LoopState, pick_device, train_loop
from boundary_learn.training.metrics import sca_classification_metrics, sca_report
from boundary_learn.training.mlp import TanhMLP
from boundary_learn.training.streaming import SCABatches, ShardedRows

Form = Literal["classification", "distance"]


@dataclass
class SCATrainConfig:
    """SCA training settings (copied into the model file).

    Attributes:
        form: ``"classification"`` or ``"distance"``.
        hidden: hidden-layer widths (paper: 80, 50, 30, 10).
        distance_clip_m: distance form — targets clipped to ±this (m).
        overestimate_weight: distance form — weight w ≥ 1 of over-estimates (Γ > d) relative to
            under-estimates in the Huber loss (1 = the symmetric loss; 4–10 = conservative).
        val_fraction: share of the training rows held out for early stopping.
        max_rows: use at most this many training rows (None = all).
        periodic: ``"auto"`` feeds every joint whose range spans a full turn (≥ 2π, or
            continuous) as (sin q, cos q) — the boundary is then exactly periodic in it
            (:mod:`boundary_learn.export.input_map`); ``"none"``: raw q for every joint.
        loop: optimisation settings.
    """

    form: Form = "classification"
    hidden: tuple[int, ...] = (80, 50, 30, 10)
    distance_clip_m: float = 0.10
    overestimate_weight: float = 1.0
    val_fraction: float = 0.02
    max_rows: int | None = None
    periodic: str = "auto"
    loop: LoopConfig = field(default_factory=LoopConfig)

    def validate(self) -> None:
        if self.form not in ("classification", "distance"):
            raise ConfigError(f"unknown SCA form {self.form!r}: classification or distance")
        if not self.hidden or min(self.hidden) < 1:
            raise ConfigError(f"invalid hidden widths {self.hidden}")
        if self.periodic not in ("auto", "none"):
            raise ConfigError(f"--periodic must be auto or none, got {self.periodic!r}")
        if not 0 < self.val_fraction < 0.5:
            raise ConfigError("validation fraction must be in (0, 0.5)")
        if self.distance_clip_m <= 0:
            raise ConfigError("distance clip must be positive")
        if not self.overestimate_weight >= 1.0:
            raise ConfigError(
                f"over-estimate weight must be >= 1 (1 = symmetric), got {self.overestimate_weight}"
            )
        if self.overestimate_weight != 1.0 and self.form != "distance":
            raise ConfigError("the conservative (over-estimate weighted) loss is for the "
                              "distance form only")
        self.loop.validate()

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        if d["overestimate_weight"] == 1.0:  # keep configs (and checkpoints) of older runs valid
            del d["overestimate_weight"]
        if d["periodic"] == "auto":  # the default (arms without full-turn joints: as before)
            del d["periodic"]
        return d


VAL_CHUNK = 65536  # rows per validation forward pass
TEST_CHUNK = 100_000  # rows per test-set chunk

HUBER_DELTA = 0.1  # of the normalised residual (Γ − d) / clip: 1 cm for a 10 cm clip


def conservative_huber(
    pred: torch.Tensor, target: torch.Tensor, overestimate_weight: float = 1.0,
    delta: float = HUBER_DELTA,
) -> torch.Tensor:
    """Mean asymmetric Huber loss of ``pred − target`` (both normalised distances, d / clip).

    Residuals r = pred − target > 0 (over-estimated distance: the model claims more clearance
    than there is) are weighted by ``overestimate_weight`` w, r ≤ 0 by 1:
    L = mean(w(r) · huber_δ(r)). With w = 1 this is ``torch.nn.HuberLoss(delta)``. The minimiser
    of the expected loss is a lower quantile-like statistic of the target given q, so the model
    under-estimates where it is uncertain — the safe direction for a CBF h = Γ − ε.
    """
    r = pred - target
    a = r.abs()
    h = torch.where(a <= delta, 0.5 * r * r, delta * (a - 0.5 * delta))
    if overestimate_weight == 1.0:
        return h.mean()
    w = torch.where(r > 0, torch.full_like(r, overestimate_weight), torch.ones_like(r))
    return (w * h).mean()


def tanh_mlp_from_weights(
    net: MLPWeights, lower: np.ndarray, upper: np.ndarray, out_scale: float = 1.0,
    periodic: tuple[int, ...] = (),
) -> TanhMLP:
    """A trainable :class:`TanhMLP` that computes exactly the exported ``net`` (for fine-tuning).

    Undoes the export's folding: layer 0 gets W·diag(s) and b + W c (input normalisation by the
    joint limits, c mid-range, s half-range, rad), the last layer is divided by ``out_scale``
    (the distance clip in m for the distance form, 1 for the classification form, whose single
    exported output Γ = γ₁ − γ₂ is trained with the equivalent logistic loss, see
    :func:`logistic_loss`). Weights are read from the numpy model file, never from a pickle.
    """
    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    c, s = 0.5 * (lower + upper), 0.5 * (upper - lower)
    model = TanhMLP(net.widths, in_center=c, in_scale=s, out_scale=out_scale,
                    periodic=periodic)
    ws = [np.array(w, dtype=np.float64) for w in net.weights]
    bs = [np.array(b, dtype=np.float64) for b in net.biases]
    lin_j = list(model.linear)  # the normalised (non-periodic) joints: the first columns
    nl = len(lin_j)
    bs[0] = bs[0] + ws[0][:, :nl] @ c[lin_j]
    ws[0][:, :nl] = ws[0][:, :nl] * s[None, lin_j]
    ws[-1] = ws[-1] / out_scale
    bs[-1] = bs[-1] / out_scale
    with torch.no_grad():
        for lin, w, b in zip(model.linears, ws, bs, strict=True):
            lin.weight.copy_(torch.tensor(w, dtype=torch.float32))
            lin.bias.copy_(torch.tensor(b, dtype=torch.float32))
    return model


def logistic_loss(gamma: torch.Tensor, collided: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of the two-logit classifier written in Γ = γ₁ − γ₂ (positive = free):
    softplus(−Γ) for free rows, softplus(Γ) for collided rows (identical to the paper's loss)."""
    sign = 1.0 - 2.0 * collided.to(gamma.dtype)  # +1 free, −1 collided
    return torch.nn.functional.softplus(-sign * gamma).mean()


def manifest_sha256(path: str | Path) -> str:
    return hashlib.sha256((Path(path) / "manifest.json").read_bytes()).hexdigest()


def export_sca(model: TanhMLP, form: str) -> MLPWeights:
    return model.export(np.array([[1.0, -1.0]]) if form == "classification" else None)


def train_sca(
    data: str | Path,
    out: str | Path,
    cfg: SCATrainConfig,
    *,
    uniform_test: str | Path | None = None,
    near_test: str | Path | None = None,
    near_band_m: float = 0.02,
    progress: Any = None,
    stream: bool = True,
) -> dict[str, Any]:
    """Train on the dataset ``data``, export to ``out`` (.npz), return metrics.

    ``stream`` (default): batches and the validation split are gathered from the dataset's
    memory-mapped shards one batch at a time (:mod:`boundary_learn.training.streaming`), so memory
    does not grow with the dataset; ``stream=False`` copies the split into whole tensors first
    (the former path; same batches, bit-identical results on CPU).

    ``uniform_test`` / ``near_test``: independently generated self-collision datasets (other
    seeds) used for the reported metrics; rows of ``near_test`` with |distance| ≤ ``near_band_m``
    form the near-boundary test set. Without them, the metrics are on the validation split only.
    A checkpoint ``<out>.ckpt.npz`` is written every epoch; re-running resumes from it.
    """
    cfg.validate()
    out = Path(out)
    ds, rows = _sca_rows(data, cfg)
    n_rows = len(rows)
    dof = int(rows.fields["q"]["shape"][0])
    robot = ds.manifest["robot"]
    lower, upper = np.asarray(robot["lower"]), np.asarray(robot["upper"])
    n_val = max(1, int(n_rows * cfg.val_fraction))
    rng = np.random.default_rng(cfg.loop.seed)
    perm = rng.permutation(n_rows)
    vi, ti = perm[:n_val], perm[n_val:]
    dev = pick_device(cfg.loop.device)
    n_out = 2 if cfg.form == "classification" else 1
    periodic = periodic_joints(lower, upper) if cfg.periodic == "auto" else ()
    imap = PeriodicInputMap(dof, periodic) if periodic else None
    torch.manual_seed(cfg.loop.seed)
    model = TanhMLP(
        (dof + len(periodic), *cfg.hidden, n_out),
        in_center=0.5 * (lower + upper),
        in_scale=0.5 * (upper - lower),
        out_scale=cfg.distance_clip_m if cfg.form == "distance" else 1.0,
        periodic=periodic,
    ).to(dev)
    train, qv, cv = _sca_split(ds, rows, ti, vi, n_rows, cfg, dev, stream)
    loss_fn, gamma_t = _sca_loss(model, cfg)

    def val_chunks() -> Iterator[torch.Tensor]:
        if qv is not None:
            yield from (qv[s : s + VAL_CHUNK] for s in range(0, len(qv), VAL_CHUNK))
        else:
            for c in rows.chunks(("q",), VAL_CHUNK, rows=vi):
                yield torch.tensor(np.asarray(c["q"], dtype=np.float64), dtype=torch.float32,
                                   device=dev)

    def val_metric(m: torch.nn.Module) -> dict[str, float]:
        g = torch.cat([gamma_t(m, x) for x in val_chunks()])
        r = sca_classification_metrics(g.cpu().numpy().astype(np.float64), cv)
        # Early stopping on the validation error rate (FN weighted double: safety first).
        err = (r["false_negatives"] * 2 + r["false_positives"]) / max(len(cv), 1)
        return {"val_accuracy": r["accuracy"], "val_fnr": r["fnr"], "val_fpr": r["fpr"],
                "val_loss": err}

    data_hash = manifest_sha256(data)
    ckpt_cfg = {"train": cfg.to_dict() | {"loop": {**asdict(cfg.loop), "minutes": None}},
                "data_manifest_sha256": data_hash}
    t0 = time.perf_counter()
    state: LoopState = train_loop(
        model, loss_fn, train, val_metric, cfg.loop,
        checkpoint=out.with_name(out.name + ".ckpt.npz"),
        config_for_ckpt=ckpt_cfg,
        on_epoch=progress,
    )
    seconds = time.perf_counter() - t0
    net = export_sca(model.cpu(), cfg.form)
    metrics: dict[str, Any] = {"validation": state.history[-1] if state.history else {}}
    if uniform_test is not None and near_test is not None:
        metrics.update(evaluate_sca_net(net, uniform_test, near_test, near_band_m, imap))
    training = {
        "config": cfg.to_dict(),
        "data": str(data),
        "data_manifest_sha256": data_hash,
        "train_rows": len(ti),
        "val_rows": len(vi),
        "epochs_run": state.epoch,
        "best_epoch": state.best_epoch,
        "stopped": state.stopped,
        "seconds_this_run": seconds,
        "device": str(dev),
        "data_access": "streamed from memory-mapped shards" if stream else "in memory",
        "torch_version": torch.__version__,
    }
    meta = _sca_meta(cfg, robot, net, training, metrics, imap, periodic)
    write_model_file(out, mlp_to_arrays(net), meta)
    return {"out": str(out), "metrics": metrics, "training": meta["training"]}


def _sca_rows(data: str | Path, cfg: SCATrainConfig) -> tuple[Any, ShardedRows]:
    """The dataset and its rows (``cfg.max_rows`` at most), refusing a dataset of another
    kind and, for the distance form, rows without distances."""
    ds = load_dataset(data)
    if ds.manifest["kind"] != "self_collision":
        raise ConfigError(f"{data} is a {ds.manifest['kind']} dataset, SCA needs self_collision")
    rows = ShardedRows(ds, cfg.max_rows)
    if cfg.form == "distance" and not all(
        np.all(np.isfinite(c["min_distance"])) for c in rows.chunks(("min_distance",))
    ):
        raise ConfigError(
            f"{data} has rows without distances; the distance form needs a dataset sampled with "
            "--distances (or the boundary strategy)"
        )
    return ds, rows


def _sca_meta(cfg: SCATrainConfig, robot: dict[str, Any], net: Any, training: dict[str, Any],
              metrics: dict[str, Any], imap: Any, periodic: tuple[int, ...]) -> dict[str, Any]:
    """The model file's metadata: kind and form, robot, architecture, units, training record,
    metrics, and the periodic input map."""
    meta: dict[str, Any] = {
        "kind": "sca",
        "form": cfg.form,
        "robot": robot,
        "architecture": {"widths": net.widths, "activation": "tanh", "output": "linear",
                         "input_normalisation": "folded into layer 0"},
        "units": {"input": "rad", "output": "m (clipped signed min distance)"
                  if cfg.form == "distance" else "logit difference γ_free − γ_collided"},
        "sign": "positive = free",
        "training": training,
        "metrics": metrics,
        "toolkit_version": __version__,
    }
    if imap is not None:
        meta["input_map"] = imap.to_meta()
        meta["units"]["input"] = ("rad (periodic joints " + ", ".join(
            robot["joint_names"][j] for j in periodic) + " enter as sin, cos)")
    return meta


def _sca_split(ds: Any, rows: ShardedRows, ti: np.ndarray, vi: np.ndarray, n_rows: int,
               cfg: SCATrainConfig, dev: Any, stream: bool
               ) -> tuple[Any, torch.Tensor | None, np.ndarray]:
    """(training batches, validation q as one tensor or None when streamed, validation labels):
    streamed from the memory-mapped shards, or (``stream=False``) the whole split as tensors
    (the pre-streaming path, kept for comparison)."""
    clip = cfg.distance_clip_m
    train: tuple[torch.Tensor, ...] | SCABatches
    if stream:
        train = SCABatches(rows, ti, cfg.form, clip, dev)
        cv = np.asarray(rows.gather(vi, ("collided",))["collided"], dtype=bool)  # (n_val,)
        return train, None, cv
    q = np.asarray(ds.q, dtype=np.float64)[:n_rows]
    col = np.asarray(ds.collided, dtype=bool)[:n_rows]
    qt = torch.tensor(q[ti], dtype=torch.float32, device=dev)
    qv = torch.tensor(q[vi], dtype=torch.float32, device=dev)
    if cfg.form == "classification":
        train = (qt, torch.tensor(col[ti], dtype=torch.long, device=dev))
    else:
        dist = np.asarray(ds.min_distance, dtype=np.float64)[:n_rows]
        train = (qt, torch.tensor(np.clip(dist[ti], -clip, clip) / clip,
                                  dtype=torch.float32, device=dev))
    return train, qv, col[vi]


def _sca_loss(model: torch.nn.Module, cfg: SCATrainConfig) -> tuple[Any, Any]:
    """(loss(x, batch), Γ(m, x)) of the form: cross-entropy and γ₁ − γ₂ (classification), or
    the conservative Huber loss on the clipped distance and the distance (distance form)."""
    if cfg.form == "classification":
        ce = torch.nn.CrossEntropyLoss()

        def loss_fn(x: torch.Tensor, batch: tuple[torch.Tensor, ...]) -> torch.Tensor:
            return ce(model(x), batch[1])

        def gamma_t(m: torch.nn.Module, x: torch.Tensor) -> torch.Tensor:
            o = m(x)
            return o[:, 0] - o[:, 1]

        return loss_fn, gamma_t
    clip, w_over = cfg.distance_clip_m, cfg.overestimate_weight

    def loss_fn_d(x: torch.Tensor, batch: tuple[torch.Tensor, ...]) -> torch.Tensor:
        return conservative_huber(model(x)[:, 0] / clip, batch[1], w_over)

    def gamma_d(m: torch.nn.Module, x: torch.Tensor) -> torch.Tensor:
        return m(x)[:, 0]

    return loss_fn_d, gamma_d


def evaluate_sca_net(
    net: MLPWeights | SCAModel, uniform_test: str | Path, near_test: str | Path,
    near_band_m: float = 0.02, input_map: PeriodicInputMap | None = None,
) -> dict[str, Any]:
    """SCA metrics of an exported network on independent test datasets (exact labels);
    ``input_map``: the network's periodic input features (a model brings its own)."""
    w = net.net if isinstance(net, SCAModel) else net
    imap = net.input_map if isinstance(net, SCAModel) else input_map
    u = ShardedRows(load_dataset(uniform_test))
    nb = ShardedRows(load_dataset(near_test))
    # Streamed in chunks from the memory-mapped shards (no whole-column copies).
    gu_l, cu_l, gn_l, cn_l = [], [], [], []
    for c in u.chunks(("q", "collided"), TEST_CHUNK):
        gu_l.append(_gamma(w, np.asarray(c["q"]), imap))
        cu_l.append(np.asarray(c["collided"], dtype=bool))
    for c in nb.chunks(("q", "collided", "min_distance"), TEST_CHUNK):
        d = np.asarray(c["min_distance"])
        if not np.all(np.isfinite(d)):
            raise ConfigError(f"{near_test} needs distances to select near-boundary rows")
        sel = np.abs(d) <= near_band_m
        gn_l.append(_gamma(w, np.asarray(c["q"])[sel], imap))
        cn_l.append(np.asarray(c["collided"], dtype=bool)[sel])
    gu, gn = np.concatenate([np.empty(0), *gu_l]), np.concatenate([np.empty(0), *gn_l])
    rep = sca_report(gu, np.concatenate([np.empty(0, bool), *cu_l]), gn,
                     np.concatenate([np.empty(0, bool), *cn_l]))
    rep["test_sets"] = {
        "uniform": {"path": str(uniform_test), "manifest_sha256": manifest_sha256(uniform_test),
                    "rows": len(gu)},
        "near_boundary": {"path": str(near_test), "manifest_sha256": manifest_sha256(near_test),
                          "rows": len(gn), "band_m": near_band_m},
    }
    return rep


def _gamma(net: MLPWeights, q: np.ndarray, imap: PeriodicInputMap | None = None) -> np.ndarray:
    def feats(x: np.ndarray) -> np.ndarray:
        return x if imap is None else imap.features(x)

    return np.concatenate(
        [mlp_value(net, feats(q[s : s + 100_000]))[:, 0] for s in range(0, len(q), 100_000)]
    ) if len(q) else np.empty(0)


def describe(metrics: dict[str, Any]) -> str:
    """One-paragraph summary of SCA metrics."""
    if "uniform" not in metrics:
        return json.dumps(metrics.get("validation", {}))
    u, n = metrics["uniform"], metrics["near_boundary"]
    um = metrics["uniform_at_margin"]
    return (
        f"uniform: acc {100 * u['accuracy']:.2f} %, FNR {100 * u['fnr']:.2f} %, "
        f"FPR {100 * u['fpr']:.2f} % | near-boundary: acc {100 * n['accuracy']:.2f} %, "
        f"FNR {100 * n['fnr']:.2f} %, FPR {100 * n['fpr']:.2f} % | zero-FNR margin "
        f"ε = {metrics['zero_fnr_margin']:.4g}: uniform FPR {100 * um['fpr']:.2f} %"
    )
