"""The constraint registry: a constraint type is one file and one registry line (mink/pink style).

Each constraint module defines

* a small frozen :class:`ConstraintConfig` dataclass beside its barrier — the gains, margins and
  weights, each field declared with :func:`param` (default, unit, what it is, the check it must
  pass). The checks run in one place, :meth:`ConstraintConfig.__post_init__`;
* a factory ``(config, context) -> Barrier`` (or a torque box), usually the barrier's
  ``from_config`` classmethod;
* ONE registry line: ``@register_constraint("name", NameConfig)`` on the barrier class (its
  ``from_config`` is the factory), or ``register_constraint("name", NameConfig, factory)``.

:func:`~boundary_learn.control.factory.build_controller` then assembles a controller from names
(``constraints=("joint_limits", "self_collision", ...)``); a constraint's config comes from
``constraint_configs={"name": NameConfig(...)}``, else from the flat
:class:`~boundary_learn.control.config.ControllerConfig` fields its config class maps
(:attr:`ConstraintConfig.controller_fields`; :func:`config_from_controller`, the one place that
translates), else its defaults. What a factory needs from the robot and the models
(joint limits, arm limits, evaluators, obstacles, the control period) is in the
:class:`ConstraintContext`. Every module in this package is imported with it, so a new file here
is registered without editing anything else; a constraint defined elsewhere (a user's module, a
test) is registered when its module is imported. See ``docs/constraints.md`` for a worked example.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, TypeVar

import numpy as np

from boundary_learn.errors import ConfigError

__all__ = [
    "CONSTRAINTS",
    "ConstraintConfig",
    "ConstraintConfigError",
    "ConstraintContext",
    "ConstraintEntry",
    "config_from_controller",
    "param",
    "register_constraint",
]

Check = Literal["positive", "nonnegative", "fraction", "finite", "any"] | tuple[Any, ...]

_CHECK_TEXT = {"positive": "> 0", "nonnegative": ">= 0", "fraction": "in (0, 1]",
               "finite": "finite"}


class ConstraintConfigError(ConfigError, ValueError):
    """A constraint's configuration is out of range, unknown, or lacks an input it needs."""


def param(default: Any, unit: str, doc: str, check: Check = "finite") -> Any:
    """A :class:`ConstraintConfig` field: default, unit (``"s⁻²"``, ``"m"``, ``"1"``…), one line of
    documentation and the check :meth:`ConstraintConfig.__post_init__` applies: ``"positive"``,
    ``"nonnegative"``, ``"fraction"`` (0 < v ≤ 1), ``"finite"``, ``"any"`` or a tuple of allowed
    values. Sequence values (e.g. one weight per link) are checked element-wise."""
    return field(default=default, metadata={"unit": unit, "doc": doc, "check": check})


@dataclass(frozen=True)
class ConstraintConfig:
    """Base class of every constraint's configuration (frozen dataclass of :func:`param` fields).

    Attributes:
        controller_fields: (class attribute) config field → the flat
            :class:`~boundary_learn.control.config.ControllerConfig` field it is taken from
            (empty for a constraint that ControllerConfig does not know).
    """

    controller_fields: ClassVar[Mapping[str, str]] = {}

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            check = f.metadata.get("check", "any")
            v = getattr(self, f.name)
            if check == "any":
                continue
            if isinstance(check, tuple):
                if v not in check:
                    raise ConstraintConfigError(
                        f"{type(self).__name__}.{f.name} must be one of {check}, got {v!r}")
                continue
            vals = np.atleast_1d(np.asarray(v, dtype=object))
            try:
                arr = vals.astype(np.float64)
            except (TypeError, ValueError):
                raise ConstraintConfigError(
                    f"{type(self).__name__}.{f.name} must be a number ({f.metadata['unit']}), "
                    f"got {v!r}") from None
            ok = {
                "positive": lambda a: bool(np.all(a > 0)),
                "nonnegative": lambda a: bool(np.all(a >= 0)),
                "fraction": lambda a: bool(np.all((a > 0) & (a <= 1))),
                "finite": lambda a: bool(np.all(np.isfinite(a))),
            }[check](arr)
            if not ok:
                unit = f.metadata["unit"]
                raise ConstraintConfigError(
                    f"{type(self).__name__}.{f.name} must be {_CHECK_TEXT[check]}"
                    f"{'' if unit in ('1', '') else f' ({unit})'}, got {v!r}")

    @classmethod
    def describe(cls) -> list[tuple[str, Any, str, str]]:
        """(field, default, unit, doc) of every field, for documentation and ``--help``."""
        return [(f.name, f.default, f.metadata.get("unit", ""), f.metadata.get("doc", ""))
                for f in dataclasses.fields(cls)]


@dataclass
class ConstraintContext:
    """What a constraint factory may use besides its config (SI units, q order).

    Attributes:
        n: number of joints.
        joint_names: (n,) joint names (labels, and the evaluators' joint order check), or None.
        lower, upper: (n,) joint position limits (rad or m), or None.
        velocity_limits: (n,) |q̇| limits (rad/s), or None; ``inf`` = unknown.
        acceleration_limits: (n,) |q̈| limits (rad/s²), or None.
        torque_rate_limits: (n,) |τ̇| limits (N·m/s), or None.
        sca: the self-collision evaluator, or None.
        jsdf: the JSDF evaluator, or None.
        obstacles: sphere obstacles ((centre (3,), radius) in m).
        eca_links: links the external-collision rows consider (None: all of the JSDF's).
        dt: control period (s).
        robot: the :class:`~boundary_learn.robot.model.RobotModel` (collision meshes, for
            constraints on the links' geometry such as ``floor``), or None.
        extras: anything else a user's constraint needs (its factory reads it by key).
    """

    n: int
    joint_names: tuple[str, ...] | None = None
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None
    velocity_limits: np.ndarray | None = None
    acceleration_limits: np.ndarray | None = None
    torque_rate_limits: np.ndarray | None = None
    sca: Any = None
    jsdf: Any = None
    obstacles: Sequence[Any] = ()
    eca_links: Sequence[str] | None = None
    dt: float = 1e-3
    robot: Any = None
    extras: Mapping[str, Any] = field(default_factory=dict)

    def require(self, constraint: str, attr: str, what: str) -> Any:
        """``getattr(self, attr)``, or a :class:`ConstraintConfigError` saying that constraint
        ``constraint`` needs ``what``."""
        v = getattr(self, attr)
        if v is None:
            raise ConstraintConfigError(f"constraint {constraint!r} needs {what} ({attr}=...)")
        return v


Factory = Callable[[Any, ConstraintContext], Any]


@dataclass(frozen=True)
class ConstraintEntry:
    """One registered constraint type.

    Attributes:
        name: the registry name (what scenarios and ``build_controller(constraints=...)`` say).
        config: its :class:`ConstraintConfig` subclass.
        factory: ``(config, context) -> Barrier`` (``kind="barrier"``) or a torque box with
            ``box(tau_prev, lower, upper)`` and ``n`` (``kind="torque_box"``, e.g. the torque-rate
            limit).
        kind: ``"barrier"`` (QP rows) or ``"torque_box"`` (a bound on τ, never relaxed).
        module: the module that registered it (for error messages).
    """

    name: str
    config: type[ConstraintConfig]
    factory: Factory
    kind: Literal["barrier", "torque_box"] = "barrier"
    module: str = ""

    def make_config(self, value: ConstraintConfig | Mapping[str, Any] | None = None,
                    controller: Any = None) -> ConstraintConfig:
        """This entry's config from ``value`` (an instance, or a mapping of its fields), else
        from the :class:`ControllerConfig` ``controller``, else the defaults."""
        if isinstance(value, ConstraintConfig):
            if not isinstance(value, self.config):
                raise ConstraintConfigError(
                    f"constraint {self.name!r} takes a {self.config.__name__}, got "
                    f"{type(value).__name__}")
            return value
        if value is not None:
            known = {f.name for f in dataclasses.fields(self.config)}
            unknown = set(value) - known
            if unknown:
                raise ConstraintConfigError(
                    f"constraint {self.name!r}: unknown config field(s) {sorted(unknown)}; "
                    f"{self.config.__name__} has {sorted(known)}")
            return self.config(**dict(value))
        if controller is not None:
            return config_from_controller(self, controller)
        return self.config()

    def build(self, config: ConstraintConfig, context: ConstraintContext) -> Any:
        return self.factory(config, context)


class _Registry(Mapping[str, ConstraintEntry]):
    """name → :class:`ConstraintEntry` (read-only mapping; add with :func:`register_constraint`)."""

    def __init__(self) -> None:
        self._d: dict[str, ConstraintEntry] = {}

    def __getitem__(self, name: str) -> ConstraintEntry:
        try:
            return self._d[name]
        except KeyError:
            raise ConstraintConfigError(
                f"unknown constraint {name!r}; registered: {', '.join(self._d) or 'none'} "
                "(register a new one with boundary_learn.control.register_constraint)"
            ) from None

    def __contains__(self, name: object) -> bool:
        return name in self._d

    def __iter__(self) -> Iterator[str]:
        return iter(self._d)

    def __len__(self) -> int:
        return len(self._d)

    def _add(self, entry: ConstraintEntry, replace: bool) -> None:
        old = self._d.get(entry.name)
        if old is not None and not replace and old.module != entry.module:
            raise ConstraintConfigError(
                f"constraint {entry.name!r} is already registered by {old.module}; pick another "
                "name or pass replace=True")
        self._d[entry.name] = entry


#: Every registered constraint type, by name.
CONSTRAINTS = _Registry()

T = TypeVar("T")


def register_constraint(name: str, config: type[ConstraintConfig], factory: Factory | None = None,
                        *, kind: Literal["barrier", "torque_box"] = "barrier",
                        replace: bool = False) -> Any:
    """Register constraint type ``name`` with its config class.

    ``register_constraint(name, Config, factory)`` registers ``factory(config, context)``;
    without ``factory`` it returns a class decorator that registers the class's
    ``from_config(config, context)``. Registering a name again from the same module (a reload)
    replaces it; from another module needs ``replace=True``.
    """
    if not name or not isinstance(name, str):
        raise ConstraintConfigError(f"constraint name must be a non-empty string, got {name!r}")
    if not (isinstance(config, type) and issubclass(config, ConstraintConfig)
            and dataclasses.is_dataclass(config)):
        raise ConstraintConfigError(
            f"constraint {name!r}: config must be a ConstraintConfig dataclass, got {config!r}")
    if kind not in ("barrier", "torque_box"):
        raise ConstraintConfigError(f"constraint {name!r}: kind must be 'barrier' or "
                                    f"'torque_box', got {kind!r}")
    if factory is not None:
        CONSTRAINTS._add(ConstraintEntry(name, config, factory, kind,
                                         getattr(factory, "__module__", "")), replace)
        return factory

    def deco(cls: T) -> T:
        fc = getattr(cls, "from_config", None)
        if not callable(fc):
            raise ConstraintConfigError(
                f"constraint {name!r}: {getattr(cls, '__name__', cls)} has no "
                "from_config(config, context) classmethod")
        CONSTRAINTS._add(ConstraintEntry(name, config, fc, kind,
                                         getattr(cls, "__module__", "")), replace)
        return cls

    return deco


def config_from_controller(entry: ConstraintEntry | str, controller: Any) -> ConstraintConfig:
    """The constraint's config built from a flat
    :class:`~boundary_learn.control.config.ControllerConfig` — the one place that maps the flat
    fields (``k1_jl``, ``eps_sca``, ``eca_weight``, …) onto each constraint's config (via its
    :attr:`ConstraintConfig.controller_fields`). A bad value is reported under the flat name."""
    e = CONSTRAINTS[entry] if isinstance(entry, str) else entry
    kw = {f: v for f, cf in e.config.controller_fields.items()
          if (v := getattr(controller, cf)) is not None}  # None: the config's own default
    try:
        return e.config(**kw)
    except ConstraintConfigError as err:
        inv = {f: cf for f, cf in e.config.controller_fields.items()}
        msg = str(err)
        for f, cf in inv.items():
            token = f"{e.config.__name__}.{f} "
            if msg.startswith(token):
                msg = f"ControllerConfig.{cf} ({e.name}.{f}) " + msg[len(token):]
                break
        raise ConstraintConfigError(msg) from None


def finite_any(a: Any) -> bool:
    """Whether an optional limit vector has at least one finite entry."""
    return a is not None and bool(np.isfinite(np.asarray(a, dtype=np.float64)).any())
