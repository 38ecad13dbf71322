"""JSDF trainers: Γᵢ(q, x), the signed distance (m) from x to link i at q, as C² Tanh networks.

``structured`` (ours, shipped)
    One small Tanh MLP per link body in its own frame on top of an analytic C^∞ far-field base
    b(p) = √(|p − c|² + δ²) − r, composed with the exact forward kinematics:
    Γᵢ(q, x) = bᵢ(pᵢ) + MLPᵢ(pᵢ), pᵢ = Tᵢ(q)⁻¹x. The kinematic chain goes into the model file,
    so the exported evaluator (numpy) gives ∇_q and ∇²_q in closed form. The networks only learn
    3-D shapes, which is why they are small and accurate; q enters exactly.
``monolithic`` (Neural-JSDF's form, made smooth)
    One Tanh MLP on [sin q, cos q, x] → all links.

Losses are weighted towards the near-surface band (|d| ≤ ``near_band_m``) by ``near_weight``.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from boundary_learn._version import __version__
from boundary_learn.dataset import check_robot, load_dataset
from boundary_learn.errors import ConfigError
from boundary_learn.export.evaluators import mlp_to_arrays
from boundary_learn.export.jsdf import MonolithicJSDF, StructuredJSDF, structured_arrays
from boundary_learn.export.mlp import MLPWeights
from boundary_learn.export.modelfile import write_model_file
from boundary_learn.robot.kinematics import KinematicTree
from boundary_learn.robot.model import RobotModel, RobotSpec
from boundary_learn.training.loop import LoopConfig, pick_device, train_loop
from boundary_learn.training.metrics import jsdf_report
from boundary_learn.training.mlp import TanhMLP
from boundary_learn.training.sca import manifest_sha256

JsdfForm = Literal["structured", "monolithic"]


@dataclass
class JsdfTrainConfig:
    """JSDF training settings (copied into the model file).

    Attributes:
        form: ``"structured"`` or ``"monolithic"``.
        hidden: hidden widths (structured: per link; monolithic: the one network).
        near_band_m: |d| below which rows get ``near_weight``.
        near_weight: loss weight of near-band rows (others 1).
        max_rows: use at most this many dataset rows (None: all).
        far_keep: structured — share of rows with |dᵢ| > 0.3 m kept for link i.
        base_delta_m: structured — δ of the far-field base.
        val_fraction: rows held out (by configuration) for early stopping.
        loop: optimisation settings (structured: ``minutes`` is split over the links).
    """

    form: JsdfForm = "structured"
    hidden: tuple[int, ...] = (64, 64, 64)
    near_band_m: float = 0.10
    near_weight: float = 10.0
    max_rows: int | None = None
    far_keep: float = 0.15
    base_delta_m: float = 0.05
    val_fraction: float = 0.02
    loop: LoopConfig = field(default_factory=lambda: LoopConfig(batch_size=8192, lr=3e-3))

    def validate(self) -> None:
        if self.form not in ("structured", "monolithic"):
            raise ConfigError(f"unknown JSDF form {self.form!r}: structured or monolithic")
        if not self.hidden or min(self.hidden) < 1:
            raise ConfigError(f"invalid hidden widths {self.hidden}")
        if self.near_band_m <= 0 or self.near_weight <= 0 or not 0 < self.far_keep <= 1:
            raise ConfigError("near band / weight must be > 0 and far_keep in (0, 1]")
        self.loop.validate()

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d


def _robot_from_manifest(ds: Any) -> RobotModel:
    """Rebuild the robot a dataset was made for (bundled preset or URDF by hash)."""
    from boundary_learn.robot.profile import bundled_profiles

    ident = ds.manifest["robot"]
    if ident["name"] in bundled_profiles():
        r = RobotModel.from_preset(ident["name"])
        if r.urdf_sha256 == ident["urdf_sha256"]:
            return r
    raise ConfigError(
        f"dataset robot {ident['name']!r} is not a bundled robot with the same URDF; pass the "
        "robot: `train jsdf --profile FILE` or `--urdf PATH [--srdf PATH]` (Python: "
        "train_jsdf(..., robot=RobotProfile.load(FILE).robot()))"
    )


def body_centres(robot: RobotModel, bodies: list[str]) -> np.ndarray:
    """(L, 5) far-field base rows (c, δ placeholder, r) from each body's bounding box, in the
    order of ``bodies``."""
    from boundary_learn.sampling.jsdf import body_pieces

    pieces = body_pieces(robot)
    rows = []
    for name in bodies:
        lo = np.min([m.bounds[0] for m in pieces[name]], axis=0)
        hi = np.max([m.bounds[1] for m in pieces[name]], axis=0)
        rows.append(np.array([*(0.5 * (lo + hi)), 0.0, float(np.cbrt(np.prod(hi - lo)) / 2)]))
    return np.array(rows)


def train_jsdf(
    data: str | Path,
    out: str | Path,
    cfg: JsdfTrainConfig,
    *,
    test: str | Path | None = None,
    robot: RobotModel | None = None,
    progress: Any = None,
) -> dict[str, Any]:
    """Train a JSDF model on ``data`` and export it to ``out``; metrics on the ``test`` dataset
    (independently generated configurations) when given, else on the validation split."""
    cfg.validate()
    out = Path(out)
    ds = load_dataset(data)
    if ds.manifest["kind"] != "jsdf":
        raise ConfigError(f"{data} is a {ds.manifest['kind']} dataset, JSDF training needs jsdf")
    if robot is None:
        robot = _robot_from_manifest(ds)
    else:
        check_robot(ds.manifest["robot"], robot.identity(), what=f"dataset {data}")
    links = ds.link_names
    q = np.asarray(ds.q)
    x = np.asarray(ds.points)
    d = np.asarray(ds.distances)
    if cfg.max_rows is not None:
        q, x, d = q[: cfg.max_rows], x[: cfg.max_rows], d[: cfg.max_rows]
    # Validation split by configuration (rows of one q stay together).
    uq, inv = np.unique(q, axis=0, return_inverse=True)
    rng = np.random.default_rng(cfg.loop.seed)
    val_cfg = rng.random(len(uq)) < cfg.val_fraction
    if not val_cfg.any():
        val_cfg[0] = True
    is_val = val_cfg[inv.ravel()]
    dev = pick_device(cfg.loop.device)
    data_hash = manifest_sha256(data)
    t0 = time.perf_counter()
    histories: dict[str, Any] = {}
    if cfg.form == "structured":
        model: StructuredJSDF | MonolithicJSDF
        model, histories = _train_structured(robot, links, ds, q, x, d, is_val, cfg, dev,
                                             out, data_hash, progress)
    else:
        model, histories = _train_monolithic(robot, links, q, x, d, is_val, cfg, dev, out,
                                             data_hash, progress)
    seconds = time.perf_counter() - t0
    if test is not None:
        ts = load_dataset(test)
        if ts.link_names != links:
            raise ConfigError(f"test set {test} has links {ts.link_names}, expected {links}")
        metrics = evaluate_jsdf(model, np.asarray(ts.q), np.asarray(ts.points),
                                np.asarray(ts.distances), links)
        metrics["test_set"] = {"path": str(test), "manifest_sha256": manifest_sha256(test),
                               "rows": len(ts)}
    else:
        metrics = evaluate_jsdf(model, q[is_val], x[is_val], d[is_val], links)
        metrics["test_set"] = {"path": "validation split", "rows": int(is_val.sum())}
    model.meta["metrics"] = metrics
    model.meta["training"].update(seconds_this_run=seconds, history=histories)
    _write(model, out)
    return {"out": str(out), "metrics": metrics, "training": model.meta["training"]}


def evaluate_jsdf(model: Any, q: np.ndarray, x: np.ndarray, d: np.ndarray,
                  links: list[str]) -> dict[str, Any]:
    pred = np.concatenate([model.value(q[s : s + 200_000], x[s : s + 200_000])
                           for s in range(0, len(q), 200_000)])
    return jsdf_report(pred, d, links)


def _meta(robot: RobotModel, links: list[str], form: str, cfg: JsdfTrainConfig, data_hash: str,
          net_widths: Any, ds_path: Any, bodies: Any) -> dict[str, Any]:
    return {
        "kind": "jsdf",
        "form": form,
        "robot": robot.identity(),
        "link_names": links,
        "bodies": bodies,
        "kinematics": {"link_names": list(robot.tree.link_names),
                       "joint_names": list(robot.tree.joint_names)},
        "architecture": {"widths": net_widths, "activation": "tanh",
                         "encoding": "none (link frame)" if form == "structured"
                         else "[sin q, cos q, x]"},
        "units": {"q": "rad", "x": "m (world frame)", "output": "m (signed, negative inside)"},
        "training": {"config": cfg.to_dict(), "data": str(ds_path),
                     "data_manifest_sha256": data_hash, "torch_version": torch.__version__},
        "metrics": {},
        "toolkit_version": __version__,
    }


def _write(model: StructuredJSDF | MonolithicJSDF, out: Path) -> None:
    if isinstance(model, StructuredJSDF):
        arrays = structured_arrays(model.tree, model.nets, model.base)
    else:
        arrays = mlp_to_arrays(model.net)
    write_model_file(out, arrays, model.meta)


def _tagged(progress: Any, name: str) -> Any:
    """Epoch callback that adds the link name to the metrics (None if no progress callback)."""
    if progress is None:
        return None

    def cb(state: Any, metrics: dict[str, Any]) -> None:
        progress(state, {"link": name, **metrics})

    return cb


def _weighted_mse(pred: torch.Tensor, target: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    return (w * (pred - target) ** 2).mean()


def _train_structured(robot: RobotModel, links: list[str], ds: Any, q: np.ndarray, x: np.ndarray,
                      d: np.ndarray, is_val: np.ndarray, cfg: JsdfTrainConfig,
                      dev: torch.device, out: Path, data_hash: str, progress: Any
                      ) -> tuple[StructuredJSDF, dict[str, Any]]:
    tree: KinematicTree = robot.tree
    members = ds.manifest["config"]["bodies"]
    base = body_centres(robot, links)
    base[:, 3] = cfg.base_delta_m
    nets: list[MLPWeights] = []
    hist: dict[str, Any] = {}
    per_link_minutes = cfg.loop.minutes / len(links) if cfg.loop.minutes else None
    idx = [tree.link_index(n) for n in links]
    # Poses once per unique configuration.
    uq, inv = np.unique(q, axis=0, return_inverse=True)
    inv = inv.ravel()
    tf_u = tree.forward(uq, idx)  # (U, L, 4, 4)
    rng = np.random.default_rng(cfg.loop.seed)
    for i, name in enumerate(links):
        r = tf_u[inv, i, :3, :3]
        t = tf_u[inv, i, :3, 3]
        p = np.einsum("bki,bk->bi", r, x - t)
        di = d[:, i]
        keep = (np.abs(di) <= 0.3) | (rng.random(len(di)) < cfg.far_keep)
        c, delta, rad = base[i, :3], base[i, 3], base[i, 4]
        b = np.sqrt(((p - c) ** 2).sum(1) + delta**2) - rad
        resid = di - b
        tr, va = keep & ~is_val, is_val & (np.abs(di) <= cfg.near_band_m)
        lo, hi = p[np.abs(di) <= 0.3].min(0), p[np.abs(di) <= 0.3].max(0)
        torch.manual_seed(cfg.loop.seed + i)
        net = TanhMLP((3, *cfg.hidden, 1), in_center=0.5 * (lo + hi), in_scale=0.5 * (hi - lo),
                      out_scale=0.05).to(dev)
        pt = torch.tensor(p[tr], dtype=torch.float32, device=dev)
        yt = torch.tensor(resid[tr], dtype=torch.float32, device=dev)
        wt = torch.tensor(np.where(np.abs(di[tr]) <= cfg.near_band_m, cfg.near_weight, 1.0),
                          dtype=torch.float32, device=dev)
        pv = torch.tensor(p[va], dtype=torch.float32, device=dev)
        yv = torch.tensor(resid[va], dtype=torch.float32, device=dev)

        def loss_fn(inp: torch.Tensor, batch: tuple[torch.Tensor, ...], net: TanhMLP = net
                    ) -> torch.Tensor:
            return _weighted_mse(net(inp)[:, 0] / 0.01, batch[1] / 0.01, batch[2])

        def val_metric(m: torch.nn.Module, pv: torch.Tensor = pv, yv: torch.Tensor = yv
                       ) -> dict[str, float]:
            e = (m(pv)[:, 0] - yv).abs()
            return {"val_loss": float(e.mean()), "val_max_m": float(e.max())}

        loop = LoopConfig(**{**asdict(cfg.loop), "minutes": per_link_minutes,
                             "seed": cfg.loop.seed + i})
        ck_cfg = {"train": cfg.to_dict() | {"loop": {**asdict(cfg.loop), "minutes": None}},
                  "data_manifest_sha256": data_hash, "link": name}
        st = train_loop(
            net, loss_fn, (pt, yt, wt), val_metric, loop,
            checkpoint=out.with_name(f"{out.name}.{name}.ckpt.npz"),
            config_for_ckpt=ck_cfg,
            on_epoch=_tagged(progress, name),
        )
        hist[name] = {"epochs": st.epoch, "best_epoch": st.best_epoch, "stopped": st.stopped,
                      "best_val_near_mae_m": st.best_metric, "train_rows": int(tr.sum())}
        nets.append(net.cpu().export())
    meta = _meta(robot, links, "structured", cfg, data_hash, [3, *cfg.hidden, 1], ds.path,
                 members)
    meta["far_field_base"] = "b(p) = sqrt(|p - c|^2 + delta^2) - r per link (array 'base')"
    return StructuredJSDF(meta, tree, nets, base=base), hist


def _train_monolithic(robot: RobotModel, links: list[str], q: np.ndarray, x: np.ndarray,
                      d: np.ndarray, is_val: np.ndarray, cfg: JsdfTrainConfig,
                      dev: torch.device, out: Path, data_hash: str, progress: Any
                      ) -> tuple[MonolithicJSDF, dict[str, Any]]:
    n = q.shape[1]
    enc = np.concatenate([np.sin(q), np.cos(q), x], axis=1)
    centre = np.concatenate([np.zeros(2 * n), x.mean(0)])
    scale = np.concatenate([np.ones(2 * n), x.std(0) + 1e-9])
    torch.manual_seed(cfg.loop.seed)
    net = TanhMLP((2 * n + 3, *cfg.hidden, len(links)), in_center=centre, in_scale=scale,
                  out_scale=0.3).to(dev)
    tr = ~is_val
    et = torch.tensor(enc[tr], dtype=torch.float32, device=dev)
    yt = torch.tensor(d[tr], dtype=torch.float32, device=dev)
    wt = torch.tensor(np.where(np.abs(d[tr]) <= cfg.near_band_m, cfg.near_weight, 1.0),
                      dtype=torch.float32, device=dev)
    vsel = np.flatnonzero(is_val)[:200_000]
    ev = torch.tensor(enc[vsel], dtype=torch.float32, device=dev)
    yv = torch.tensor(d[vsel], dtype=torch.float32, device=dev)
    near_v = torch.tensor(np.abs(d[vsel]) <= cfg.near_band_m, device=dev)

    def loss_fn(inp: torch.Tensor, batch: tuple[torch.Tensor, ...]) -> torch.Tensor:
        return _weighted_mse(net(inp) / 0.01, batch[1] / 0.01, batch[2])

    def val_metric(m: torch.nn.Module) -> dict[str, float]:
        e = (m(ev) - yv).abs()
        return {"val_loss": float(e[near_v].mean()), "val_max_m": float(e.max())}

    ck_cfg = {"train": cfg.to_dict() | {"loop": {**asdict(cfg.loop), "minutes": None}},
              "data_manifest_sha256": data_hash}
    st = train_loop(net, loss_fn, (et, yt, wt), val_metric, cfg.loop,
                    checkpoint=out.with_name(out.name + ".ckpt.npz"), config_for_ckpt=ck_cfg,
                    on_epoch=progress)
    meta = _meta(robot, links, "monolithic", cfg, data_hash, [2 * n + 3, *cfg.hidden, len(links)],
                 "", None)
    hist = {"epochs": st.epoch, "best_epoch": st.best_epoch, "stopped": st.stopped,
            "best_val_near_mae_m": st.best_metric, "train_rows": int(tr.sum())}
    return MonolithicJSDF(meta, net.cpu().export()), hist


__all__ = ["JsdfTrainConfig", "RobotSpec", "evaluate_jsdf", "train_jsdf"]
