"""Plant variants: a simulated arm that differs from the controller's model.

The controller always runs on the nominal Pinocchio model of the URDF. A
:class:`PlantVariant` changes what the *plant* is and what the controller *measures*, the
way a real arm differs from its datasheet:

* ``payload_kg`` at ``payload_com_m`` (m, in the end-effector body's frame): an unmodelled
  point-like mass (a solid sphere of radius :data:`PAYLOAD_RADIUS_M`) added to the plant's
  end-effector body; its centre of mass and inertia are recombined exactly
  (:func:`combine_inertia`);
* ``mass_scale``: every moving body's mass and inertia × this factor in the plant;
* ``friction_viscous_Nms`` (N·m·s/rad) and ``friction_coulomb_Nm`` (N·m): joint friction in
  the plant (MuJoCo ``dof_damping`` and ``dof_frictionloss``);
* ``q_noise_rad``, ``qd_noise_rad_s``: zero-mean Gaussian noise (standard deviation) on the
  joint positions and velocities the controller reads; ``q_quantum_rad``: the encoder's
  resolution (positions rounded to it, before the noise);
* ``control_period_s``: the controller computes a new torque every this many seconds (a
  multiple of the 1-ms plant tick) and the plant holds it in between; ``control_jitter_s``:
  each period is lengthened by up to this much (uniform over whole plant ticks), the previous
  command held meanwhile.

Pushes are drawn by the campaign (``push_force_N``); the variant is about the arm. All draws of
noise and jitter come from ``numpy.random.default_rng(noise_seed)``, so a run is reproducible.
A variant is plain data: it travels as an object (``simulate(..., variant=...)``), and
:meth:`PlantVariant.to_dict` is what ``metrics.json`` and ``campaign.json`` record.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from boundary_learn.errors import ConfigError

__all__ = ["PAYLOAD_RADIUS_M", "PLANT_TICK_S", "PlantVariant", "Sensor", "apply_to_mujoco",
           "combine_inertia"]

PLANT_TICK_S = 1e-3  #: the plant's integration tick (s)
PAYLOAD_RADIUS_M = 0.03  #: the payload is a solid sphere of this radius (inertia 2/5·m·r²)


@dataclass(frozen=True)
class PlantVariant:
    """How the simulated arm and its sensors differ from the controller's model (module
    docstring). The default is the nominal plant: the model, exact sensors, a 1-ms period.

    Attributes:
        payload_kg: unmodelled payload on the end-effector body (kg, ≥ 0).
        payload_com_m: its centre of mass in the end-effector body's frame (m).
        mass_scale: factor on every moving body's mass and inertia in the plant (> 0).
        friction_viscous_Nms: viscous joint friction in the plant (N·m·s/rad, ≥ 0).
        friction_coulomb_Nm: Coulomb joint friction in the plant (N·m, ≥ 0).
        q_noise_rad: σ of Gaussian noise on the measured q (rad, ≥ 0).
        qd_noise_rad_s: σ of Gaussian noise on the measured q̇ (rad/s, ≥ 0).
        q_quantum_rad: encoder resolution of the measured q (rad; 0: continuous).
        control_period_s: time between two controller commands (s; a multiple of the 1-ms
            plant tick; the command is held in between).
        control_jitter_s: extra length of each control period, uniform over whole plant
            ticks in [0, this] (s; ≥ 0, < control_period_s).
        noise_seed: seed of the noise and jitter draws.
    """

    payload_kg: float = 0.0
    payload_com_m: tuple[float, float, float] = (0.0, 0.0, 0.05)
    mass_scale: float = 1.0
    friction_viscous_Nms: float = 0.0
    friction_coulomb_Nm: float = 0.0
    q_noise_rad: float = 0.0
    qd_noise_rad_s: float = 0.0
    q_quantum_rad: float = 0.0
    control_period_s: float = PLANT_TICK_S
    control_jitter_s: float = 0.0
    noise_seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "payload_com_m",
                           tuple(float(v) for v in self.payload_com_m))
        self.validate()

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the option for a value out of range."""
        def nonneg(name: str, flag: str) -> None:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"{flag} must be a finite number >= 0, got {v!r}")

        nonneg("payload_kg", "--payload-kg")
        nonneg("friction_viscous_Nms", "--friction-viscous")
        nonneg("friction_coulomb_Nm", "--friction-coulomb")
        nonneg("q_noise_rad", "--q-noise")
        nonneg("qd_noise_rad_s", "--qd-noise")
        nonneg("q_quantum_rad", "--q-quantum")
        nonneg("control_jitter_s", "--control-jitter")
        if len(self.payload_com_m) != 3 or not all(map(math.isfinite, self.payload_com_m)):
            raise ConfigError(f"--payload-com must be 3 finite numbers (m), got "
                              f"{self.payload_com_m!r}")
        if not (math.isfinite(self.mass_scale) and self.mass_scale > 0):
            raise ConfigError(f"--mass-scale must be a factor > 0, got {self.mass_scale!r}")
        ticks = self.control_period_s / PLANT_TICK_S
        if not (math.isfinite(ticks) and ticks >= 1 - 1e-9 and abs(ticks - round(ticks)) < 1e-6):
            raise ConfigError(f"--control-period must be a whole number of 1-ms plant ticks "
                              f"(0.001, 0.002, …), got {self.control_period_s!r} s")
        if self.control_jitter_s >= self.control_period_s and self.control_jitter_s > 0:
            raise ConfigError(f"--control-jitter ({self.control_jitter_s:g} s) must be shorter "
                              f"than the control period ({self.control_period_s:g} s)")
        if not isinstance(self.noise_seed, int) or self.noise_seed < 0:
            raise ConfigError(f"noise seed must be an integer >= 0, got {self.noise_seed!r}")

    @property
    def period_ticks(self) -> int:
        """Plant ticks per control period."""
        return max(1, round(self.control_period_s / PLANT_TICK_S))

    @property
    def jitter_ticks(self) -> int:
        """Largest command delay in plant ticks."""
        return math.floor(self.control_jitter_s / PLANT_TICK_S + 1e-9)

    @property
    def changes_plant(self) -> bool:
        """Payload, masses or friction differ from the model."""
        return bool(self.payload_kg > 0 or self.mass_scale != 1.0
                    or self.friction_viscous_Nms > 0 or self.friction_coulomb_Nm > 0)

    @property
    def nominal(self) -> bool:
        """The nominal plant (the default variant)."""
        return self == PlantVariant(noise_seed=self.noise_seed)

    def to_dict(self) -> dict[str, Any]:
        """The fields, JSON-ready (what metrics.json / campaign.json record)."""
        d = dataclasses.asdict(self)
        d["payload_com_m"] = list(self.payload_com_m)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PlantVariant:
        """Inverse of :meth:`to_dict`; unknown keys are an error naming them."""
        names = {f.name for f in dataclasses.fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            raise ConfigError(f"unknown plant variant keys {bad}; known: {sorted(names)}")
        kw = dict(d)
        if "payload_com_m" in kw:
            kw["payload_com_m"] = tuple(kw["payload_com_m"])
        return cls(**kw)


def combine_inertia(m1: float, c1: np.ndarray, I1: np.ndarray, m2: float, c2: np.ndarray,
                    I2: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Two rigid bodies as one: masses (kg), centres of mass (3,) m and inertias (3, 3) kg·m²
    about their own centres of mass, all in one frame. Returns (m, c, I about c) by the
    parallel-axis theorem."""
    m = m1 + m2
    c = (m1 * c1 + m2 * c2) / m

    def shift(mi: float, d: np.ndarray) -> np.ndarray:
        return mi * (float(d @ d) * np.eye(3) - np.outer(d, d))

    return m, c, I1 + shift(m1, c1 - c) + I2 + shift(m2, c2 - c)


def _quat_of(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).reshape(-1))
    return q


def _mat_of(quat: np.ndarray) -> np.ndarray:
    import mujoco

    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(quat, dtype=float))
    return R.reshape(3, 3)


def apply_to_mujoco(model: Any, variant: PlantVariant, ee_body: int,
                    dof_adr: np.ndarray) -> None:
    """Change a compiled ``mujoco.MjModel`` in place: masses and inertias × ``mass_scale``
    (bodies 1 …), the payload merged into body ``ee_body``, friction on the dofs ``dof_adr``;
    then ``mj_setConst`` recomputes the derived constants."""
    import mujoco

    if not variant.changes_plant:
        return
    s = float(variant.mass_scale)
    model.body_mass[1:] *= s
    model.body_inertia[1:] *= s
    if variant.payload_kg > 0:
        b = int(ee_body)
        R = _mat_of(model.body_iquat[b])
        I1 = R @ np.diag(model.body_inertia[b]) @ R.T
        m2 = float(variant.payload_kg)
        I2 = 0.4 * m2 * PAYLOAD_RADIUS_M ** 2 * np.eye(3)
        m, c, inertia = combine_inertia(float(model.body_mass[b]), np.array(model.body_ipos[b]),
                                        I1, m2, np.asarray(variant.payload_com_m, dtype=float),
                                        I2)
        w, V = np.linalg.eigh(0.5 * (inertia + inertia.T))
        if np.linalg.det(V) < 0:
            V[:, 0] = -V[:, 0]
        model.body_mass[b] = m
        model.body_ipos[b] = c
        model.body_inertia[b] = np.maximum(w, 1e-12)
        model.body_iquat[b] = _quat_of(V)
    if variant.friction_viscous_Nms > 0:
        model.dof_damping[dof_adr] = float(variant.friction_viscous_Nms)
    if variant.friction_coulomb_Nm > 0:
        model.dof_frictionloss[dof_adr] = float(variant.friction_coulomb_Nm)
    data = mujoco.MjData(model)
    mujoco.mj_setConst(model, data)


class Sensor:
    """What the controller measures of the plant's (q, q̇): quantised q, Gaussian noise
    (:class:`PlantVariant`), and the command schedule (which plant ticks get a new command).

    Args:
        variant: the plant variant.
        n: number of joints.
    """

    def __init__(self, variant: PlantVariant, n: int) -> None:
        self.variant = variant
        self.n = int(n)
        self.rng = np.random.default_rng(variant.noise_seed)
        self._next = 0

    @property
    def exact(self) -> bool:
        v = self.variant
        return v.q_noise_rad == 0 and v.qd_noise_rad_s == 0 and v.q_quantum_rad == 0

    def measure(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q, q̇) as the controller reads them (copies)."""
        v = self.variant
        q = np.array(q, dtype=float)
        dq = np.array(dq, dtype=float)
        if v.q_quantum_rad > 0:
            q = np.round(q / v.q_quantum_rad) * v.q_quantum_rad
        if v.q_noise_rad > 0:
            q = q + self.rng.normal(0.0, v.q_noise_rad, self.n)
        if v.qd_noise_rad_s > 0:
            dq = dq + self.rng.normal(0.0, v.qd_noise_rad_s, self.n)
        return q, dq

    def command_due(self, tick: int) -> bool:
        """Does a new command take effect at plant tick ``tick``? (tick 0 always.) The next
        one is due a control period later plus the jitter drawn for it."""
        if tick < self._next:
            return False
        v = self.variant
        jitter = int(self.rng.integers(0, v.jitter_ticks + 1)) if v.jitter_ticks else 0
        self._next = tick + v.period_ticks + jitter
        return True
