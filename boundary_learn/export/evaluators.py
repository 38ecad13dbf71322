"""Torch-free evaluators of exported boundary models (value, gradient, Hessian; float64).

* :class:`SCAModel` — self-collision boundary Γ(q) (positive = free). ``form`` is
  ``"classification"`` (the paper's Γ = γ₁ − γ₂, a logit difference) or ``"distance"``
  (Γ ≈ signed minimum distance in metres, clipped).
* :class:`JSDFModel` — joint-space signed distance Γᵢ(q, x) (m) from a point x to every link.
  Implemented in :mod:`boundary_learn.export.jsdf`.

Shapes: a single ``q`` of shape (n,) gives unbatched results; ``Q`` (B, n) gives batched ones.

Joint limits (``check_limits``): a model is only meaningful on the joint range it was trained on
(SCA: the joint limits; JSDF: the limits widened by 5 % of the range, as its data). Outside it
the network extrapolates — e.g. an SCA model calls many colliding configurations beyond the limits
"free". Every checked evaluation therefore compares q with that range: ``check_limits="warn"``
(the default) emits one :class:`OutsideJointLimitsWarning` per model, ``"raise"`` raises
:class:`~boundary_learn.errors.JointLimitError` (what a controller must use for untrusted states),
``"ignore"`` skips the test. Set it with ``load_model(..., check_limits=...)`` or the attribute.
The unchecked fast path (``evaluate_directional(..., checked=False)``) skips all checks.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn.errors import JointLimitError, RobotMismatchError
from boundary_learn.export.mlp import DirectionalMLP, MLPWeights, mlp_evaluate, mlp_value
from boundary_learn.export.modelfile import ModelFileError, read_model_file


def mlp_from_arrays(arrays: dict[str, np.ndarray], prefix: str = "") -> MLPWeights:
    ws, bs = [], []
    k = 0
    while f"{prefix}W{k}" in arrays:
        ws.append(np.asarray(arrays[f"{prefix}W{k}"], dtype=np.float64))
        bs.append(np.asarray(arrays[f"{prefix}b{k}"], dtype=np.float64))
        k += 1
    if not ws:
        raise ModelFileError(f"model file has no layers under prefix {prefix!r}")
    try:
        return MLPWeights(tuple(ws), tuple(bs))
    except ValueError as e:
        raise ModelFileError(f"model file has an inconsistent network: {e}") from None


def mlp_to_arrays(net: MLPWeights, prefix: str = "") -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for k, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
        out[f"{prefix}W{k}"] = np.asarray(w, dtype=np.float64)
        out[f"{prefix}b{k}"] = np.asarray(b, dtype=np.float64)
    return out


class OutsideJointLimitsWarning(UserWarning):
    """A model was evaluated at a configuration outside the range it was trained on."""


CHECK_LIMITS_MODES = ("ignore", "warn", "raise")


class BoundaryModel:
    """Common metadata handling (robot identity, joint order, the joint-limit check)."""

    kind: str = ""
    check_limits: str = "warn"

    def __init__(self, meta: dict[str, Any], path: Path | None = None) -> None:
        self.meta = meta
        self.path = path
        robot = meta["robot"]
        self.robot_name: str = robot["name"]
        self.urdf_sha256: str = robot["urdf_sha256"]
        self.joint_names: list[str] = list(robot["joint_names"])
        self.lower = np.asarray(robot["lower"], dtype=np.float64)
        self.upper = np.asarray(robot["upper"], dtype=np.float64)
        self.metrics: dict[str, Any] = meta.get("metrics", {})
        # Trained range: the limits (SCA), widened by 5 % of the range for JSDF data.
        widen = 0.05 if meta.get("kind") == "jsdf" else 0.0
        span = self.upper - self.lower
        self.q_low = self.lower - widen * span - 1e-9
        self.q_high = self.upper + widen * span + 1e-9
        self._limits_warned = False

    def outside_limits(self, q: Any) -> np.ndarray:
        """(B,) bool (or a bool for q (n,)): rows outside the range the model was trained on."""
        qa = np.asarray(q, dtype=np.float64)
        out = np.any((qa < self.q_low) | (qa > self.q_high), axis=-1)
        return out

    def check_q_limits(self, q: Any, mode: str | None = None) -> None:
        """Apply the joint-range check to q (n,) or (B, n) with ``mode`` (default: the model's
        ``check_limits``): ``"raise"`` raises :class:`JointLimitError`, ``"warn"`` warns once.
        For callers whose evaluations skip the check (``checked=False`` fast paths)."""
        qb = np.asarray(q, dtype=np.float64)
        self._check_limits(qb[None] if qb.ndim == 1 else qb, mode)

    def _check_limits(self, qb: np.ndarray, mode: str | None = None) -> None:
        mode = self.check_limits if mode is None else mode
        if mode == "ignore":
            return
        bad = np.any((qb < self.q_low) | (qb > self.q_high), axis=-1)
        if not bad.any():
            return
        if mode not in CHECK_LIMITS_MODES:
            raise ValueError(f"check_limits must be one of {CHECK_LIMITS_MODES}, got {mode!r}")
        k = int(np.argmax(bad))
        row = qb[k]
        j = int(np.argmax(np.maximum(self.q_low - row, row - self.q_high)))
        msg = (f"{int(bad.sum())} of {len(qb)} configurations lie outside the joint range "
               f"{self.kind or 'the'} model {self.path or ''} was trained on (e.g. "
               f"{self.joint_names[j]} = {row[j]:.4f}, range [{self.q_low[j]:.4f}, "
               f"{self.q_high[j]:.4f}]); its values there are extrapolations")
        if mode == "raise":
            raise JointLimitError(msg)
        if not self._limits_warned:
            import warnings

            self._limits_warned = True
            warnings.warn(msg + " (warned once per model; check_limits='raise' to refuse)",
                          OutsideJointLimitsWarning, stacklevel=4)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def _q_dq(self, q: Any, dq: Any) -> tuple[np.ndarray, np.ndarray]:
        """Validated float64 (n,) q and q̇ for the single-configuration control-loop methods."""
        n = self.n_joints
        q = np.asarray(q, dtype=np.float64)
        dq = np.asarray(dq, dtype=np.float64)
        if q.shape != (n,) or dq.shape != (n,):
            raise ValueError(
                f"q and dq must both have shape ({n},), got {q.shape} and {dq.shape}"
            )
        if not math.isfinite(float(q @ q) + float(dq @ dq)) and not (
            np.isfinite(q).all() and np.isfinite(dq).all()
        ):
            raise ValueError("q or dq contains NaN or inf")
        if self.check_limits != "ignore":
            self._check_limits(q[None])
        return q, dq

    def _q(self, q: np.ndarray) -> tuple[np.ndarray, bool]:
        q = np.asarray(q, dtype=np.float64)
        single = q.ndim == 1
        qb = q[None] if single else q
        if qb.ndim != 2 or qb.shape[1] != self.n_joints:
            raise ValueError(
                f"q must have shape ({self.n_joints},) or (B, {self.n_joints}), got {q.shape}"
            )
        if not np.all(np.isfinite(qb)):
            raise ValueError("q contains NaN or inf")
        if self.check_limits != "ignore":
            self._check_limits(qb)
        return qb, single

    def check_robot(self, robot: Any = None, joint_names: list[str] | None = None) -> None:
        """Raise :class:`RobotMismatchError` if the model was made for another robot / order."""
        if robot is not None and robot.urdf_sha256 != self.urdf_sha256:
            raise RobotMismatchError(
                f"model {self.path or ''} was trained for robot {self.robot_name!r} (URDF sha256 "
                f"{self.urdf_sha256[:12]}…), not for {robot.name!r} ({robot.urdf_sha256[:12]}…)"
            )
        names = joint_names if joint_names is not None else (
            list(robot.joint_names) if robot is not None else None
        )
        if names is not None and list(names) != self.joint_names:
            raise RobotMismatchError(
                f"model joint order {self.joint_names} differs from the requested {list(names)}"
            )


class SCAModel(BoundaryModel):
    """Self-collision boundary Γ(q): positive = free. See module docstring for forms/units."""

    kind = "sca"

    def __init__(self, meta: dict[str, Any], net: MLPWeights, path: Path | None = None):
        super().__init__(meta, path)
        if net.n_in != self.n_joints or net.n_out != 1:
            raise ModelFileError(
                f"SCA network maps {net.n_in}→{net.n_out}, expected {self.n_joints}→1"
            )
        self.net = net
        self.form: str = meta.get("form", "classification")
        self.units: str = meta.get("units", {}).get("output", "")
        # Default ε: the certified margin (boundary_learn.certify) when the file carries one,
        # else the zero-FNR margin of the uniform test set.
        cert_margin = (meta.get("certification") or {}).get("margin")
        self.margin: float = float(
            cert_margin if cert_margin is not None
            else meta.get("metrics", {}).get("zero_fnr_margin", 0.0)
        )
        self._directional: DirectionalMLP | None = None

    def value(self, q: np.ndarray) -> Any:
        qb, single = self._q(q)
        v = mlp_value(self.net, qb)[:, 0]
        return float(v[0]) if single else v

    def gradient(self, q: np.ndarray) -> np.ndarray:
        qb, single = self._q(q)
        _, g, _ = mlp_evaluate(self.net, qb, order=1)
        assert g is not None
        return g[0, 0] if single else g[:, 0]

    def hessian(self, q: np.ndarray) -> np.ndarray:
        return self.evaluate(q)[2]

    def evaluate(self, q: np.ndarray) -> tuple[Any, np.ndarray, np.ndarray]:
        """(Γ, ∇Γ, ∇²Γ) in one pass: (B,), (B, n), (B, n, n) — or unbatched for q (n,)."""
        qb, single = self._q(q)
        v, g, h = mlp_evaluate(self.net, qb, order=2)
        assert g is not None and h is not None
        if single:
            return float(v[0, 0]), g[0, 0], h[0, 0]
        return v[:, 0], g[:, 0], h[:, 0]

    def evaluate_directional(
        self, q: np.ndarray, dq: np.ndarray, *, checked: bool = True
    ) -> tuple[float, np.ndarray, float]:
        """(Γ, ∇Γ (n,), q̇ᵀ∇²Γ q̇) at one configuration q (n,) along q̇ (n,).

        Exactly the quadratic form of :meth:`evaluate`'s Hessian, without forming it (second-order
        forward mode, :class:`~boundary_learn.export.mlp.DirectionalMLP`): what an exponential CBF
        needs per control step, at about half the cost of the Hessian. ``checked=False`` skips
        the shape/finiteness checks (for a loop whose q, q̇ are validated float64 (n,) arrays).
        """
        if checked:
            q, dq = self._q_dq(q, dq)
        kern = self._directional
        if kern is None:
            kern = self._directional = DirectionalMLP(self.net)
        return kern(q, dq)

    def predict_free(self, q: np.ndarray, margin: float | None = None) -> np.ndarray:
        """Boolean 'free' prediction Γ(q) > margin (default: the model's zero-FNR margin)."""
        m = self.margin if margin is None else margin
        return np.asarray(self.value(q)) > m


def load_model(
    path: str | Path,
    *,
    robot: Any = None,
    joint_names: list[str] | None = None,
    check_limits: str = "warn",
) -> Any:
    """Load an exported model file (verified; no pickle) and return its evaluator.

    Args:
        path: ``.npz`` model file.
        robot: optional :class:`~boundary_learn.robot.RobotModel`; the model must be for it.
        joint_names: optional joint order the caller will use; must equal the model's.
        check_limits: ``"warn"`` (default: once per model), ``"raise"`` or ``"ignore"`` for q
            outside the trained joint range (see the module docstring).
    """
    if check_limits not in CHECK_LIMITS_MODES:
        raise ValueError(f"check_limits must be one of {CHECK_LIMITS_MODES}, got {check_limits!r}")
    p = Path(path)
    meta, arrays = read_model_file(p)
    kind = meta.get("kind")
    model: BoundaryModel
    if kind == "sca":
        model = SCAModel(meta, mlp_from_arrays(arrays), p)
    elif kind == "jsdf":
        from boundary_learn.export.jsdf import jsdf_from_file

        model = jsdf_from_file(meta, arrays, p)
    else:
        raise ModelFileError(f"{p}: unknown model kind {kind!r}")
    model.check_robot(robot, joint_names)
    model.check_limits = check_limits
    return model
