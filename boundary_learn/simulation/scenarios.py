"""The paper's simulated experiments (section V-A) and a random-perturbation run, as data.

Every scenario names its constraints; ``without_constraints()`` drops the scenario's *featured*
constraints (C2 self-collision, C3 external collision, C4 singularity) and keeps C1 joint limits
(a real Panda has joint stops; the paper's "without SCA" comparisons keep JL too).

Units: m, s, N, rad. The DS is the paper's f(x) = 2P(x − x*) with P = −25·I, i.e. K = 50 s⁻¹.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from boundary_learn.errors import ConfigError

__all__ = [
    "CONSTRAINTS",
    "PANDA_HOME",
    "SCENARIOS",
    "ForcePulse",
    "ForceSchedule",
    "Scenario",
    "get_scenario",
    "random_pushes",
]

#: Constraint names, as the controller's barriers are called.
CONSTRAINTS = ("joint_limits", "self_collision", "external_collision", "singularity")

#: Panda "ready" pose (rad); EE at ≈ [0.307, 0, 0.59] m.
PANDA_HOME = (0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398)


@dataclass(frozen=True)
class ForcePulse:
    """A constant world-frame force ``force`` (N, (3,)) on the EE for t ∈ [start, end) (s)."""

    start: float
    end: float
    force: tuple[float, float, float]


@dataclass(frozen=True)
class ForceSchedule:
    """Piecewise-constant external force on the end effector (sum of overlapping pulses)."""

    pulses: tuple[ForcePulse, ...] = ()

    def at(self, t: float) -> np.ndarray:
        """(3,) force (N) at time t (s)."""
        f = np.zeros(3)
        for p in self.pulses:
            if p.start <= t < p.end:
                f += np.asarray(p.force, dtype=float)
        return f

    def scaled_in_time(self, factor: float) -> ForceSchedule:
        """Same pulses with every time multiplied by ``factor`` (for shortened runs)."""
        return ForceSchedule(tuple(ForcePulse(p.start * factor, p.end * factor, p.force)
                                   for p in self.pulses))


def random_pushes(duration: float, *, max_force: float = 15.0, period: float = 1.0,
                  push_duration: tuple[float, float] = (0.15, 0.4), seed: int = 0,
                  start: float = 0.3) -> ForceSchedule:
    """Random bounded pushes: one every ``period`` s from ``start``, uniform random direction,
    magnitude uniform in [max_force/3, max_force] N, length uniform in ``push_duration`` s."""
    rng = np.random.default_rng(seed)
    pulses = []
    t = start
    while t < duration:
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        mag = rng.uniform(max_force / 3.0, max_force)
        length = rng.uniform(*push_duration)
        f = tuple(float(v) for v in d * mag)
        pulses.append(ForcePulse(float(t), float(min(t + length, duration)), f))  # type: ignore[arg-type]
        t += period
    return ForceSchedule(tuple(pulses))


@dataclass(frozen=True)
class Scenario:
    """One simulated experiment.

    Attributes:
        name: CLI name.
        description: one line, what the paper shows with it.
        duration_s: simulated time (s).
        x_star: (3,) DS attractor (m).
        ds_gain: K (s⁻¹) of f(x) = −K(x − x*) (paper: 50).
        max_speed: cap on ‖f‖ (m/s), see :mod:`.ds` (the paper's uncapped DS saturates the
            Panda's torques); ``inf`` for the paper's DS.
        damping: λ (N·s/m) of the passive law, D = λI (all eigenvalues equal). With λ = 80
            the task stiffness is λK = 4000 N/m and a 10 N push moves the EE 2.5 mm; the
            perturbation scenarios use a softer λ so that the pushes matter.
        obstacles: ((centre (3,) m, radius m), …) spheres.
        forces: external force schedule on the EE.
        constraints: the controller's constraints (subset of :data:`CONSTRAINTS`).
        q0: (7,) initial joint positions (rad); or ``x0`` to solve for them by IK from home.
        x0: optional EE position (m) to start at (IK from ``q0``).
        eca_links: links constrained by C3 (None = all JSDF links).
        sa_floor: C4's MI floor ε_SA (m³). The Panda's home pose has MI ≈ 0.080 m³ (3×7
            position Jacobian), below the paper's 0.1, so ``sa-jl`` starts from a pose with
            MI > 0.1 and ``all``/``perturb`` (which start at home) use 0.05.
        quick_duration_s: duration used by the quick report.
        constrained: False for the "--no-constraints" variant.
    """

    name: str
    description: str
    duration_s: float
    x_star: tuple[float, float, float]
    ds_gain: float = 50.0
    max_speed: float = 0.5
    damping: float = 80.0
    obstacles: tuple[tuple[tuple[float, float, float], float], ...] = ()
    forces: ForceSchedule = field(default_factory=ForceSchedule)
    constraints: frozenset[str] = frozenset({"joint_limits"})
    q0: tuple[float, ...] = PANDA_HOME
    x0: tuple[float, float, float] | None = None
    eca_links: tuple[str, ...] | None = None
    sa_floor: float = 0.1
    quick_duration_s: float = 1.0
    constrained: bool = True

    @property
    def featured(self) -> frozenset[str]:
        """The constraints this scenario is about (all but joint limits)."""
        return self.constraints - {"joint_limits"}

    def without_constraints(self) -> Scenario:
        """The comparison run: featured constraints removed, joint limits kept."""
        return dataclasses.replace(self, constraints=frozenset({"joint_limits"}),
                                   constrained=False)

    def with_duration(self, duration_s: float) -> Scenario:
        """Same scenario for ``duration_s`` s (force pulses scaled only for ``perturb``)."""
        if not duration_s > 0:
            raise ConfigError(f"duration must be > 0 s, got {duration_s}")
        forces = self.forces
        if self.name == "perturb":
            forces = self.forces.scaled_in_time(duration_s / self.duration_s)
        return dataclasses.replace(self, duration_s=float(duration_s), forces=forces)

    def label(self) -> str:
        return f"{self.name} ({'with' if self.constrained else 'without'} constraints)"


def _obs(c: Sequence[float], r: float) -> tuple[tuple[float, float, float], float]:
    return ((float(c[0]), float(c[1]), float(c[2])), float(r))


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario(
            name="sca-jl",
            description="SCA + JL: attractor inside the robot; without C2 the links collide",
            duration_s=10.0,
            x_star=(0.0, 0.0, 0.3),
            constraints=frozenset({"joint_limits", "self_collision"}),
            quick_duration_s=2.0,
        ),
        Scenario(
            name="eca-jl",
            description="ECA + JL: ball on the way to x*, keep >= 10 cm from its centre",
            duration_s=1.5,
            x_star=(-0.25, -0.35, 0.5),
            obstacles=(_obs((0.35, -0.15, 0.7), 0.10),),
            constraints=frozenset({"joint_limits", "external_collision"}),
            quick_duration_s=1.5,
        ),
        Scenario(
            name="eca-perturbed",
            description="ECA + JL under F_ext = [0, -10, 0] N for the first 0.8 s",
            duration_s=2.0,
            x_star=(0.7, 0.0, 0.5),
            x0=(0.7, 0.0, 0.5),
            obstacles=(_obs((0.25, -0.25, 0.6), 0.10),),
            forces=ForceSchedule((ForcePulse(0.0, 0.8, (0.0, -10.0, 0.0)),)),
            damping=10.0,
            constraints=frozenset({"joint_limits", "external_collision"}),
            quick_duration_s=1.2,
        ),
        Scenario(
            name="sa-jl",
            description="SA + JL: x* behind the robot; MI kept >= 0.1 (paper: ~0.11)",
            duration_s=5.0,
            x_star=(-0.6, 0.0, 0.4),
            x0=(0.5, 0.0, 0.4),
            constraints=frozenset({"joint_limits", "singularity"}),
            quick_duration_s=2.0,
        ),
        Scenario(
            name="all",
            description="All constraints (R-CBF-QP): self-collision zone next to a sphere",
            duration_s=5.0,
            x_star=(0.0, -0.5, 0.3),
            obstacles=(_obs((0.25, -0.25, 0.3), 0.10),),
            constraints=frozenset(CONSTRAINTS),
            sa_floor=0.05,
            quick_duration_s=2.0,
        ),
        Scenario(
            name="perturb",
            description="All constraints, random bounded pushes (<= 60 N) on the EE",
            duration_s=10.0,
            x_star=(0.0, -0.5, 0.3),
            obstacles=(_obs((0.25, -0.25, 0.3), 0.10),),
            forces=random_pushes(10.0, max_force=60.0, seed=0),
            damping=20.0,
            sa_floor=0.05,
            constraints=frozenset(CONSTRAINTS),
            quick_duration_s=3.0,
        ),
    )
}


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name`` or a :class:`ConfigError` listing the known ones."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ConfigError(
            f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}"
        ) from None
