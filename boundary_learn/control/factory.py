"""Assemble an :class:`~boundary_learn.control.qp.RCBFQP` from registered constraint names.

    build_controller(ds, constraints=("joint_limits", "self_collision", "singularity"),
                     torque_limits=..., lower=..., upper=..., sca=..., config=...)

Each name is looked up in :data:`~boundary_learn.control.constraints.registry.CONSTRAINTS`; its
config is ``constraint_configs[name]`` (an instance of its config dataclass, or a mapping of its
fields), else the one built from the flat :class:`~boundary_learn.control.config.ControllerConfig`
(:func:`~boundary_learn.control.constraints.registry.config_from_controller`), else its defaults;
its factory gets a :class:`~boundary_learn.control.constraints.registry.ConstraintContext` with
the robot's limits, the evaluators and the obstacles. Barriers become QP rows, a
``"torque_box"`` entry (``torque_rate``) the bound on τ around the last command.

Without ``constraints`` the older keyword arguments choose them (kept for callers written before
the registry): C1 unless ``joint_limits=False``, the joint-velocity CBF when ``velocity_limits``
is given, C2 with ``sca``, C3 with ``jsdf``, the acceleration rows when ``acceleration_limits``
has a finite entry, C4 unless ``singularity=False``, the torque-rate box when
``torque_rate_limits`` has a finite entry — see :func:`legacy_constraints`.

:func:`controller_for` does the same for a robot profile: the Pinocchio dynamics of its robot and
every limit from ``profile.arm_limits()`` (nothing robot-specific is built in here).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from boundary_learn.control.config import ControllerConfig
from boundary_learn.control.constraints.base import Barrier
from boundary_learn.control.constraints.external_collision import SphereObstacle
from boundary_learn.control.constraints.registry import (
    CONSTRAINTS,
    ConstraintConfig,
    ConstraintConfigError,
    ConstraintContext,
    finite_any,
)
from boundary_learn.control.constraints.torque_limits import TorqueLimits
from boundary_learn.control.ds import ConservativeDS
from boundary_learn.control.interfaces import (
    JSDFEvaluator,
    JSDFHessianEvaluator,
    SCAEvaluator,
    SCAHessianEvaluator,
)
from boundary_learn.control.passive import PassiveDSLaw
from boundary_learn.control.qp import RCBFQP
from boundary_learn.control.qp_solvers import QPSolver
from boundary_learn.control.state import PinocchioDynamics

if TYPE_CHECKING:
    from boundary_learn.robot.limits import ArmLimits
    from boundary_learn.robot.model import RobotModel
    from boundary_learn.robot.profile import RobotProfile

__all__ = ["build_controller", "controller_for", "legacy_constraints"]

Vector = np.ndarray | Sequence[float]


def _vec(a: Vector | None) -> np.ndarray | None:
    return None if a is None else np.asarray(a, dtype=np.float64)


def legacy_constraints(
    *,
    joint_limits: bool = True,
    velocity_limits: Vector | None = None,
    sca: Any = None,
    jsdf: Any = None,
    acceleration_limits: Vector | None = None,
    singularity: bool = True,
    torque_rate_limits: Vector | None = None,
) -> tuple[str, ...]:
    """The constraint names the pre-registry keyword arguments stand for (in that order)."""
    names: list[str] = []
    if joint_limits:
        names.append("joint_limits")
    if velocity_limits is not None:
        names.append("joint_velocity")
    if sca is not None:
        names.append("self_collision")
    if jsdf is not None:
        names.append("external_collision")
    if finite_any(acceleration_limits):
        names.append("joint_acceleration")
    if singularity:
        names.append("singularity")
    if finite_any(torque_rate_limits):
        names.append("torque_rate")
    return tuple(names)


def build_controller(
    ds: ConservativeDS,
    *,
    constraints: Sequence[str] | None = None,
    torque_limits: TorqueLimits | None = None,
    lower: Vector | None = None,
    upper: Vector | None = None,
    config: ControllerConfig | None = None,
    constraint_configs: Mapping[str, ConstraintConfig | Mapping[str, Any]] | None = None,
    joint_names: Sequence[str] | None = None,
    limits: ArmLimits | None = None,
    robot: RobotModel | None = None,
    sca: SCAEvaluator | SCAHessianEvaluator | None = None,
    jsdf: JSDFEvaluator | JSDFHessianEvaluator | None = None,
    obstacles: Sequence[SphereObstacle] = (),
    eca_links: Sequence[str] | None = None,
    singularity: bool | None = None,
    joint_limits: bool | None = None,
    solver: str | Callable[[], QPSolver] = "auto",
    velocity_limits: Vector | None = None,
    torque_rate_limits: Vector | None = None,
    acceleration_limits: Vector | None = None,
    extras: Mapping[str, Any] | None = None,
) -> RCBFQP:
    """An :class:`RCBFQP` with the named constraints (see the module docstring).

    Args:
        ds: the task's conservative DS f(x).
        constraints: registry names, in order (hard rows are placed before soft ones). None: the
            older keyword arguments choose (:func:`legacy_constraints`).
        torque_limits: the actuator box (N·m); default from ``limits.torque``.
        lower, upper: (n,) joint position limits (rad/m); default ``robot.lower``/``upper``.
        config: the flat gains/margins/weights and the law's parameters.
        constraint_configs: per constraint name, its config (overrides ``config``).
        joint_names: (n,) joint order (default ``robot.joint_names`` / ``limits.joint_names``).
        limits: the arm's :class:`~boundary_learn.robot.limits.ArmLimits` (a profile's
            ``arm_limits()``): default velocity, acceleration, torque and torque-rate limits.
        robot: default joint limits and names; the collision meshes of the ``floor``
            constraint.
        sca, jsdf, obstacles, eca_links: C2's and C3's evaluators, the sphere obstacles
            ((centre, radius) in m) and the links C3 considers.
        singularity, joint_limits: only without ``constraints``: leave out C4 / C1 when False.
        solver: QP back-end name or factory.
        velocity_limits, torque_rate_limits, acceleration_limits: (n,) rad/s, N·m/s, rad/s²
            (override ``limits``).
        extras: anything a user-registered constraint's factory reads from the context.

    Raises:
        ConstraintConfigError: an unknown name, a config for a constraint not built, a
            constraint whose input (evaluator, limits) is missing, or legacy flags mixed with
            ``constraints``.
    """
    cfg = config or ControllerConfig()
    if robot is not None:
        lower = robot.lower if lower is None else lower
        upper = robot.upper if upper is None else upper
        joint_names = robot.joint_names if joint_names is None else joint_names
    if limits is not None:
        velocity_limits = limits.velocity if velocity_limits is None else velocity_limits
        acceleration_limits = (limits.acceleration if acceleration_limits is None
                               else acceleration_limits)
        torque_rate_limits = (limits.torque_rate if torque_rate_limits is None
                              else torque_rate_limits)
        joint_names = limits.joint_names if joint_names is None else joint_names
        if torque_limits is None:
            torque_limits = TorqueLimits.from_arm_limits(limits)
    if torque_limits is None:
        raise ConstraintConfigError("build_controller needs torque_limits= (a TorqueLimits, N·m) "
                                    "or limits= (the profile's ArmLimits)")
    if constraints is None:
        names = legacy_constraints(
            joint_limits=joint_limits is not False,
            velocity_limits=(velocity_limits if limits is None or finite_any(velocity_limits)
                             else None),
            sca=sca, jsdf=jsdf, acceleration_limits=acceleration_limits,
            singularity=singularity is not False, torque_rate_limits=torque_rate_limits)
    else:
        names = _checked_names(constraints, singularity, joint_limits)
    entries = [CONSTRAINTS[c] for c in names]  # unknown names: one error listing the known ones
    overrides = dict(constraint_configs or {})
    stray = sorted(set(overrides) - set(names))
    if stray:
        raise ConstraintConfigError(f"constraint_configs for {stray}, which are not among the "
                                    f"controller's constraints {list(names)}")
    ctx = ConstraintContext(
        n=torque_limits.n,
        joint_names=None if joint_names is None else tuple(joint_names),
        lower=_vec(lower),
        upper=_vec(upper),
        velocity_limits=_vec(velocity_limits),
        acceleration_limits=_vec(acceleration_limits),
        torque_rate_limits=_vec(torque_rate_limits),
        sca=sca,
        jsdf=jsdf,
        obstacles=tuple(obstacles),
        eca_links=None if eca_links is None else tuple(eca_links),
        dt=cfg.dt,
        robot=robot,
        extras=dict(extras or {}),
    )
    barriers, box = _build_rows(entries, overrides, cfg, ctx)
    law = PassiveDSLaw(
        ds,
        damping=cfg.damping,
        null_damping=cfg.null_damping,
        pinv_damping=cfg.pinv_damping,
        min_speed=cfg.basis_min_speed,
        null_damping_rate=cfg.null_damping_rate,
    )
    return RCBFQP(law, barriers, torque_limits, cfg, solver, torque_rate=box)



def _checked_names(constraints: Sequence[str], singularity: bool | None,
                   joint_limits: bool | None) -> tuple[str, ...]:
    """``constraints`` as a tuple of names, refusing a bare string, the legacy flags beside
    it, and a name given twice."""
    if isinstance(constraints, str):
        raise ConstraintConfigError(f"constraints must be a sequence of names, got the "
                                    f"string {constraints!r} (write ({constraints!r},))")
    if singularity is not None or joint_limits is not None:
        raise ConstraintConfigError(
            "give constraints=(...) or the flags singularity=/joint_limits=, not both "
            "(name 'singularity' / 'joint_limits' in constraints instead)")
    names = tuple(constraints)
    dup = sorted({c for c in names if names.count(c) > 1})
    if dup:
        raise ConstraintConfigError(f"constraint(s) {dup} named more than once")
    return names


def _build_rows(entries: Sequence[Any], overrides: Mapping[str, Any], cfg: ControllerConfig,
                ctx: ConstraintContext) -> tuple[list[Barrier], Any]:
    """(barriers, torque box or None) built from the registry entries, in order."""
    barriers: list[Barrier] = []
    box = None
    for e in entries:
        built = e.build(e.make_config(overrides.get(e.name), cfg), ctx)
        if e.kind == "torque_box":
            if box is not None:
                raise ConstraintConfigError(f"two torque boxes ({e.name!r} and another); a "
                                            "controller has one bound on τ around τₖ₋₁")
            box = built
        else:
            if not isinstance(built, Barrier):
                raise ConstraintConfigError(
                    f"constraint {e.name!r}: its factory returned {type(built).__name__}, not "
                    "a Barrier")
            barriers.append(built)
    return barriers, box


def controller_for(
    profile: RobotProfile | str,
    ds: ConservativeDS,
    *,
    constraints: Sequence[str] | None = None,
    robot: RobotModel | None = None,
    config: ControllerConfig | None = None,
    constraint_configs: Mapping[str, ConstraintConfig | Mapping[str, Any]] | None = None,
    sca: SCAEvaluator | SCAHessianEvaluator | None = None,
    jsdf: JSDFEvaluator | JSDFHessianEvaluator | None = None,
    obstacles: Sequence[SphereObstacle] = (),
    eca_links: Sequence[str] | None = None,
    singularity: bool | None = None,
    arm_limits: bool = True,
    solver: str | Callable[[], QPSolver] = "auto",
    second_order: bool = True,
    extras: Mapping[str, Any] | None = None,
) -> tuple[PinocchioDynamics, RCBFQP]:
    """A robot profile's :class:`PinocchioDynamics` and an :class:`RCBFQP` for it.

    Joint limits and names come from the profile's robot, the torque box and (with
    ``arm_limits``) the joint-velocity, joint-acceleration and torque-rate limits from
    ``profile.arm_limits(robot)``; a named ``floor`` constraint gets the profile's floor height
    and table box (``[workspace]``) unless ``constraint_configs`` sets them. Without
    ``constraints``: C1, the velocity CBF, C2 (with
    ``sca``), C3 (with ``jsdf``), the acceleration rows, C4 (unless ``singularity=False``) and the
    torque-rate box — each arm limit only where the profile knows it (a finite entry).

    Args:
        profile: a :class:`~boundary_learn.robot.profile.RobotProfile` or a bundled name.
        robot: the profile's already-built robot (speed), else ``profile.robot()``.
        arm_limits: False leaves out the velocity/acceleration/torque-rate limits (the torque
            box stays).
        second_order: :class:`PinocchioDynamics` also fills J̇, J̈ (needed by C4's exact
            curvature).
        Others: as :func:`build_controller`.
    """
    from boundary_learn.robot.profile import RobotProfile

    prof = RobotProfile.bundled(profile) if isinstance(profile, str) else profile
    robot = robot or prof.robot()
    lim = prof.arm_limits(robot)
    dyn = PinocchioDynamics.from_robot(robot, second_order=second_order)

    def known(a: np.ndarray) -> np.ndarray | None:
        return a if arm_limits and finite_any(a) else None

    vel, acc, rate = known(lim.velocity), known(lim.acceleration), known(lim.torque_rate)
    if constraints is None:
        constraints = legacy_constraints(
            velocity_limits=vel, sca=sca, jsdf=jsdf, acceleration_limits=acc,
            singularity=singularity is not False, torque_rate_limits=rate)
    elif singularity is not None:
        raise ConstraintConfigError("give constraints=(...) or singularity=, not both")
    if "floor" in constraints:  # the floor height and the table box are the profile's
        from boundary_learn.control.constraints.floor import merge_floor_config

        constraint_configs = dict(constraint_configs or {})
        constraint_configs["floor"] = merge_floor_config(prof, constraint_configs.get("floor"))
    qp = build_controller(
        ds,
        constraints=constraints,
        torque_limits=TorqueLimits.from_arm_limits(lim),
        lower=np.asarray(robot.lower, dtype=np.float64),
        upper=np.asarray(robot.upper, dtype=np.float64),
        config=config,
        constraint_configs=constraint_configs,
        joint_names=tuple(robot.joint_names),
        robot=robot,
        sca=sca,
        jsdf=jsdf,
        obstacles=obstacles,
        eca_links=eca_links,
        solver=solver,
        velocity_limits=vel,
        acceleration_limits=acc,
        torque_rate_limits=rate,
        extras=extras,
    )
    return dyn, qp
