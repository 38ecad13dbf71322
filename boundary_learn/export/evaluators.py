"""Torch-free evaluators of exported boundary models (value, gradient, Hessian; float64).

* :class:`SCAModel` — self-collision boundary Γ(q) (positive = free). ``form`` is
  ``"classification"`` (the paper's Γ = γ₁ − γ₂, a logit difference) or ``"distance"``
  (Γ ≈ signed minimum distance in metres, clipped).
* :class:`JSDFModel` — joint-space signed distance Γᵢ(q, x) (m) from a point x to every link.
  Implemented in :mod:`boundary_learn.export.jsdf`.

The shared base (:class:`~boundary_learn.export.base.BoundaryModel`, weight (de)serialisation)
is :mod:`boundary_learn.export.base`; the Tanh-MLP math is :mod:`boundary_learn.export.tanh_core`.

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

from pathlib import Path
from typing import Any

import numpy as np

from boundary_learn.export.base import (
    CHECK_LIMITS_MODES,
    BoundaryModel,
    OutsideJointLimitsWarning,
    mlp_from_arrays,
    mlp_to_arrays,
)
from boundary_learn.export.input_map import PeriodicInputMap
from boundary_learn.export.input_map import from_meta as input_map_from_meta
from boundary_learn.export.modelfile import ModelFileError, read_model_file
from boundary_learn.export.tanh_core import (
    DirectionalMLP,
    MLPWeights,
    mlp_evaluate,
    mlp_value,
)

__all__ = [  # BoundaryModel … mlp_to_arrays: defined in export.base, importable from here too
    "CHECK_LIMITS_MODES",
    "BoundaryModel",
    "OutsideJointLimitsWarning",
    "SCAModel",
    "load_model",
    "mlp_from_arrays",
    "mlp_to_arrays",
]


class SCAModel(BoundaryModel):
    """Self-collision boundary Γ(q): positive = free. See module docstring for forms/units."""

    kind = "sca"

    def __init__(self, meta: dict[str, Any], net: MLPWeights, path: Path | None = None):
        super().__init__(meta, path)
        #: periodic input features (sin, cos) of full-turn joints, or None (raw q); see
        #: :mod:`boundary_learn.export.input_map`
        self.input_map: PeriodicInputMap | None = input_map_from_meta(meta, self.n_joints)
        n_in = self.input_map.m if self.input_map is not None else self.n_joints
        if net.n_in != n_in or net.n_out != 1:
            raise ModelFileError(
                f"SCA network maps {net.n_in}→{net.n_out}, expected {n_in}→1"
                + (f" ({self.n_joints} joints, {self.input_map.n_periodic} of them periodic)"
                   if self.input_map is not None else "")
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
        u = qb if self.input_map is None else self.input_map.features(qb)
        v = mlp_value(self.net, u)[:, 0]
        return float(v[0]) if single else v

    def _net_evaluate(self, qb: np.ndarray, order: int
                      ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """The core's (value, ∇, ∇²) of the network, pulled back to q through the input map."""
        im = self.input_map
        if im is None:
            return mlp_evaluate(self.net, qb, order=order)
        v, gu, hu = mlp_evaluate(self.net, im.features(qb), order=order)
        assert gu is not None
        g = im.gradient(qb, gu)
        h = im.hessian(qb, gu, hu) if hu is not None else None
        return v, g, h

    def gradient(self, q: np.ndarray) -> np.ndarray:
        qb, single = self._q(q)
        _, g, _ = self._net_evaluate(qb, order=1)
        assert g is not None
        return g[0, 0] if single else g[:, 0]

    def hessian(self, q: np.ndarray) -> np.ndarray:
        return self.evaluate(q)[2]

    def evaluate(self, q: np.ndarray) -> tuple[Any, np.ndarray, np.ndarray]:
        """(Γ, ∇Γ, ∇²Γ) in one pass: (B,), (B, n), (B, n, n) — or unbatched for q (n,)."""
        qb, single = self._q(q)
        v, g, h = self._net_evaluate(qb, order=2)
        assert g is not None and h is not None
        if single:
            return float(v[0, 0]), g[0, 0], h[0, 0]
        return v[:, 0], g[:, 0], h[:, 0]

    def evaluate_directional(
        self, q: np.ndarray, dq: np.ndarray, *, checked: bool = True
    ) -> tuple[float, np.ndarray, float]:
        """(Γ, ∇Γ (n,), q̇ᵀ∇²Γ q̇) at one configuration q (n,) along q̇ (n,).

        Exactly the quadratic form of :meth:`evaluate`'s Hessian, without forming it
        (second-order forward mode, :class:`~boundary_learn.export.tanh_core.DirectionalMLP`):
        what an exponential CBF needs per control step, at about half the cost of the Hessian.
        ``checked=False`` skips the shape/finiteness checks (for a loop whose q, q̇ are
        validated float64 (n,) arrays).
        """
        if checked:
            q, dq = self._q_dq(q, dq)
        kern = self._directional
        if kern is None:
            kern = self._directional = DirectionalMLP(self.net)
        im = self.input_map
        if im is None:
            return kern(q, dq)
        u, du, ddu = im.directional(q, dq)
        v, gu, cu = kern(u, du)
        return v, im.gradient_one(q, gu), cu + float(gu @ ddu)

    def predict_free(self, q: np.ndarray, margin: float | None = None) -> np.ndarray:
        """Boolean 'free' prediction Γ(q) > margin (default: the model's zero-FNR margin)."""
        m = self.margin if margin is None else margin
        return np.asarray(self.value(q)) > m


def sca_from_file(meta: dict[str, Any], arrays: dict[str, Any], path: Path) -> SCAModel:
    """The evaluator of a one-network SCA file (classification or distance form; the
    :mod:`~boundary_learn.export.kinds` reader of kind ``sca``)."""
    return SCAModel(meta, mlp_from_arrays(arrays), path)


def load_model(
    path: str | Path,
    *,
    robot: Any = None,
    joint_names: list[str] | None = None,
    check_limits: str = "warn",
) -> Any:
    """Load an exported model file (verified; no pickle) and return its evaluator (the reader
    of its form: :mod:`boundary_learn.export.kinds`).

    Args:
        path: ``.npz`` model file, or the name of a bundled model (``"panda_sca"``; see
            :mod:`boundary_learn.models`) when no file of that name exists.
        robot: optional :class:`~boundary_learn.robot.RobotModel`; the model must be for it.
        joint_names: optional joint order the caller will use; must equal the model's.
        check_limits: ``"warn"`` (default: once per model), ``"raise"`` or ``"ignore"`` for q
            outside the trained joint range (see the module docstring).
    """
    if check_limits not in CHECK_LIMITS_MODES:
        raise ValueError(f"check_limits must be one of {CHECK_LIMITS_MODES}, got {check_limits!r}")
    from boundary_learn import models as bundled

    p = bundled.as_path(path)
    meta, arrays = read_model_file(p)
    from boundary_learn.export.kinds import model_form

    model: BoundaryModel = model_form(meta, p).read(meta, arrays, p)
    model.check_robot(robot, joint_names)
    model.check_limits = check_limits
    return model
