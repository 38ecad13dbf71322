"""A small, resumable training loop shared by the trainers.

Minibatch Adam with a cosine learning-rate decay, early stopping on a validation metric,
a wall-clock budget, and a checkpoint after every epoch. Checkpoints are ``.npz`` files (no
pickle): model and best-model parameters, Adam moments, epoch counters and the JSON config;
resuming with a different config is refused. Shuffling in epoch e uses ``seed + e`` only, so a
resumed run follows the same trajectory as an uninterrupted one.
"""

from __future__ import annotations

import json
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from boundary_learn.errors import ConfigError
from boundary_learn.training.streaming import epoch_order


@dataclass
class LoopConfig:
    """Optimisation settings (copied into every model file).

    Attributes:
        epochs: maximum number of passes over the training rows.
        batch_size: rows per Adam step.
        lr: initial learning rate (cosine decay to ``lr * lr_final_fraction``).
        lr_final_fraction: final learning rate as a fraction of ``lr``.
        weight_decay: AdamW weight decay.
        patience: epochs without validation improvement before stopping.
        minutes: wall-clock budget (stop after the epoch that exceeds it; resumable).
        seed: torch and shuffling seed.
        device: ``"cpu"``, ``"cuda"`` or ``"auto"``.
    """

    epochs: int = 200
    batch_size: int = 4096
    lr: float = 3e-3
    lr_final_fraction: float = 0.02
    weight_decay: float = 0.0
    patience: int = 20
    minutes: float | None = None
    seed: int = 0
    device: str = "auto"

    def validate(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or self.lr <= 0 or self.patience < 1:
            raise ConfigError("epochs, batch size, learning rate and patience must be positive")
        if self.minutes is not None and self.minutes <= 0:
            raise ConfigError("--minutes must be positive")


@dataclass
class LoopState:
    epoch: int = 0
    best_metric: float = float("inf")
    best_epoch: int = -1
    history: list[dict[str, float]] = field(default_factory=list)
    stopped: str = ""


class BatchSource(Protocol):
    """Rows that are not held as whole tensors (e.g. streamed from memory-mapped shards).

    ``n_rows`` training rows; ``batch(pos)`` returns the batch tuple for a (B,) int64 CPU tensor
    of row positions (tensors on the training device, first dimension B).
    """

    n_rows: int

    def batch(self, pos: torch.Tensor) -> tuple[torch.Tensor, ...]: ...


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def _save_ckpt(
    path: Path, model: nn.Module, best: dict[str, torch.Tensor], opt: torch.optim.Optimizer,
    state: LoopState, config: dict[str, Any],
) -> None:
    arrays: dict[str, np.ndarray] = {}
    for k, v in model.state_dict().items():
        arrays[f"model/{k}"] = v.detach().cpu().numpy()
    for k, v in best.items():
        arrays[f"best/{k}"] = v.detach().cpu().numpy()
    params = [p for g in opt.param_groups for p in g["params"]]
    for i, p in enumerate(params):
        st = opt.state.get(p, {})
        for key in ("exp_avg", "exp_avg_sq"):
            if key in st:
                arrays[f"opt/{i}/{key}"] = st[key].detach().cpu().numpy()
        if "step" in st:
            arrays[f"opt/{i}/step"] = np.asarray(float(st["step"]))
    meta = {"config": config, "state": state.__dict__}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **arrays)  # type: ignore[arg-type]
    tmp.replace(path)


def _load_ckpt(
    path: Path, model: nn.Module, opt: torch.optim.Optimizer, config: dict[str, Any]
) -> tuple[LoopState, dict[str, torch.Tensor]]:
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        meta = json.loads(bytes(data["meta"]).decode())
        _ = meta["config"]  # a checkpoint without its config is not ours
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile) as e:
        raise ConfigError(
            f"checkpoint {path} is unreadable or not a boundary-learn checkpoint "
            f"({type(e).__name__}: {e}); delete it to start the training over"
        ) from None
    if meta["config"] != json.loads(json.dumps(config)):
        raise ConfigError(
            f"checkpoint {path} was made with a different training configuration or data; "
            "delete it (or choose another --out) to start over"
        )
    dev = next(model.parameters()).device
    sd = {k[6:]: torch.tensor(v) for k, v in data.items() if k.startswith("model/")}
    model.load_state_dict(sd)
    best = {k[5:]: torch.tensor(v).to(dev) for k, v in data.items() if k.startswith("best/")}
    params = [p for g in opt.param_groups for p in g["params"]]
    for i, p in enumerate(params):
        if f"opt/{i}/exp_avg" in data:
            opt.state[p] = {
                "step": torch.tensor(float(data[f"opt/{i}/step"])),
                "exp_avg": torch.tensor(data[f"opt/{i}/exp_avg"]).to(dev),
                "exp_avg_sq": torch.tensor(data[f"opt/{i}/exp_avg_sq"]).to(dev),
            }
    st = LoopState(**meta["state"])
    return st, best


def train_loop(
    model: nn.Module,
    loss_fn: Callable[[torch.Tensor, tuple[torch.Tensor, ...]], torch.Tensor],
    train: tuple[torch.Tensor, ...] | BatchSource,
    val_metric: Callable[[nn.Module], dict[str, float]],
    cfg: LoopConfig,
    *,
    checkpoint: Path | None,
    config_for_ckpt: dict[str, Any],
    on_epoch: Callable[[LoopState, dict[str, float]], None] | None = None,
    metric_key: str = "val_loss",
) -> LoopState:
    """Train ``model`` in place; returns the final state (the best weights are loaded).

    ``train`` holds tensors whose first dimension is the row, or is a :class:`BatchSource` that
    builds each batch on demand (same permutation, so the same batches as the tensors would give);
    ``loss_fn(model_output_input, batch)`` receives the batch tuple. ``val_metric(model)``
    returns a dict containing ``metric_key`` (lower is better).
    """
    cfg.validate()
    torch.manual_seed(cfg.seed)
    dev = next(model.parameters()).device
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    state = LoopState()
    best = {k: v.detach().clone() for k, v in model.state_dict().items()}
    if checkpoint is not None and checkpoint.is_file():
        state, best = _load_ckpt(checkpoint, model, opt, config_for_ckpt)
    n = train[0].shape[0] if isinstance(train, tuple) else train.n_rows
    t0 = time.perf_counter()
    while state.epoch < cfg.epochs:
        if state.epoch - state.best_epoch > cfg.patience and state.best_epoch >= 0:
            state.stopped = "early stopping"
            break
        frac = state.epoch / max(cfg.epochs - 1, 1)
        lr = cfg.lr * (cfg.lr_final_fraction + (1 - cfg.lr_final_fraction) * 0.5 * (
            1 + np.cos(np.pi * frac)))
        for g in opt.param_groups:
            g["lr"] = lr
        perm = epoch_order(n, cfg.seed, state.epoch)
        if isinstance(train, tuple):
            perm = perm.to(dev)
        model.train()
        total = 0.0
        for s in range(0, n, cfg.batch_size):
            idx = perm[s : s + cfg.batch_size]
            batch = tuple(t[idx] for t in train) if isinstance(train, tuple) else train.batch(idx)
            opt.zero_grad(set_to_none=True)
            loss = loss_fn(batch[0], batch)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        model.eval()
        with torch.no_grad():
            metrics = {"epoch": float(state.epoch), "train_loss": total / n, "lr": lr,
                       **val_metric(model)}
        state.history.append(metrics)
        if metrics[metric_key] < state.best_metric:
            state.best_metric = float(metrics[metric_key])
            state.best_epoch = state.epoch
            best = {k: v.detach().clone() for k, v in model.state_dict().items()}
        state.epoch += 1
        if checkpoint is not None:
            _save_ckpt(checkpoint, model, best, opt, state, config_for_ckpt)
        if on_epoch:
            on_epoch(state, metrics)
        if cfg.minutes is not None and (time.perf_counter() - t0) / 60 > cfg.minutes:
            state.stopped = "time budget"
            break
    else:
        state.stopped = "epochs"
    model.load_state_dict(best)
    return state
