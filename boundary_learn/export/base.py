"""Shared pieces of the exported-model evaluators: model-file (de)serialisation of Tanh-MLP
weights and :class:`BoundaryModel` (robot identity, joint order, the joint-limit check).

:mod:`~boundary_learn.export.evaluators` (SCA, :func:`load_model`),
:mod:`~boundary_learn.export.jsdf` and :mod:`~boundary_learn.export.svm` build on this module; it
imports none of them, so the dependency is one-way (``base`` ← ``jsdf`` ← ``evaluators``).

Joint limits (``check_limits``): a model is only meaningful on the joint range it was trained on
(SCA: the joint limits; JSDF: the limits widened by 5 % of the range, as its data). Outside it
the network extrapolates — e.g. an SCA model calls many colliding configurations beyond the limits
"free". Every checked evaluation therefore compares q with that range: ``check_limits="warn"``
(the default) emits one :class:`OutsideJointLimitsWarning` per model, ``"raise"`` raises
:class:`~boundary_learn.errors.JointLimitError` (what a controller must use for untrusted states),
``"ignore"`` skips the test.

Robot identity (:meth:`BoundaryModel.check_robot`): the URDF hash and joint order, and for
self-collision models the checked link-pair set (:mod:`boundary_learn.dataset.identity`) when
the model file records one.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn.dataset.identity import PAIR_FREE_KINDS, pair_set_mismatch, recorded_pairs
from boundary_learn.errors import JointLimitError, RobotMismatchError
from boundary_learn.export.modelfile import ModelFileError
from boundary_learn.export.tanh_core import MLPWeights

__all__ = [
    "CHECK_LIMITS_MODES",
    "BoundaryModel",
    "OutsideJointLimitsWarning",
    "mlp_from_arrays",
    "mlp_to_arrays",
]


def mlp_from_arrays(arrays: dict[str, np.ndarray], prefix: str = "") -> MLPWeights:
    """The network stored as ``{prefix}W0, {prefix}b0, …`` (float64); :class:`ModelFileError`
    when there is none or the shapes do not chain."""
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
    """Model-file arrays ``{prefix}W{k}`` (out, in) and ``{prefix}b{k}`` of a network, float64."""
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
        # checked link pairs the training data had (None: a file from before they were recorded)
        self.allowed_pairs, self.pair_set_sha256 = recorded_pairs(robot)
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
        """Raise :class:`RobotMismatchError` if the model was made for another robot / order.

        Compared: the URDF hash, the joint order and — for self-collision models whose file
        records one — the checked link-pair set (``robot.allowed_pairs``; the message names the
        pairs only one side checks). JSDF models do not depend on the pair set.
        """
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
        pairs = getattr(robot, "allowed_pairs", None)
        if self.kind not in PAIR_FREE_KINDS and pairs is not None:
            msg = pair_set_mismatch(self.meta["robot"], {"allowed_pairs": list(pairs)},
                                    what=f"model {self.path or ''}".rstrip(),
                                    other=f"robot {robot.name!r}")
            if msg is not None:
                raise RobotMismatchError(msg)
