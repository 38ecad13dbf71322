"""Robot profiles: one TOML file per robot holding every robot-specific fact the toolkit uses.

A profile is to boundary_learn what a robot config file is to cuRobo: the URDF/SRDF, the joints
held fixed, the task frame, the home pose, the physical limits of the real arm, the JSDF bodies,
the model file names and the geometry of the paper's experiments on that arm. Nothing
robot-specific lives outside a profile: the Panda and the UR5 ship as
``boundary_learn/robot/profiles/{panda,ur5}.toml``; ``boundary-learn robot init --urdf X`` writes
one for a new arm (:meth:`RobotProfile.from_urdf` + :meth:`RobotProfile.save`).

File format (TOML; units rad, m, s, N·m; every key but ``name`` and ``urdf`` optional)::

    name = "ur5"
    description = "..."
    urdf = "erd:robots/ur_description/urdf/ur5_robot.urdf"  # erd: = example-robot-data
    srdf = "erd:robots/ur_description/srdf/ur5.srdf"        # or a path relative to this file
    end_effector = "tool0"
    home = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]    # rad, in q order
    [locked_joints]            # joint → fixed value (rad or m), removed from q
    [limits]                   # velocity, acceleration, jerk, torque, torque_rate: (n,) lists;
                               # missing → URDF velocity/effort, others unknown (never checked)
    [models]                   # sca, sca_distance, jsdf, sca_control, jsdf_control file names
    [jsdf] sphere_links = [...]  # bodies of the analytic sphere JSDF (tests, benchmarks)
    [scenarios.NAME]           # x_star, x0, q0, obstacles = [[cx, cy, cz, r], ...], sa_floor
    [campaign]                 # reach_m, base_column_radius_m, base_column_top_m,
                               # min_target_z_m, sa_floor, start_mi_margin, start_self_margin_m,
                               # start_sphere_margin_m, sphere_radius_m = [min, max]
    [workspace]                # floor_z = 0.0 (m: the mounting plane, base frame); optional
                               # table_min = [x, y, z], table_max = [x, y, z] (m: a box)

Resolution of the CLI's robot options (:func:`resolve_profile`): ``--profile FILE`` >
``--urdf X [--srdf Y]`` (a profile built from the URDF alone, defaults everywhere) >
``--robot NAME`` (a bundled profile). ``--srdf`` with ``--robot``/``--profile`` replaces that
profile's SRDF.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from boundary_learn.errors import ConfigError, RobotModelError
from boundary_learn.robot.assets import missing_file_message

if TYPE_CHECKING:
    from boundary_learn.robot.limits import ArmLimits
    from boundary_learn.robot.model import RobotModel

__all__ = [
    "BUNDLED_DIR",
    "LIMIT_FIELDS",
    "MODEL_KINDS",
    "SCENARIO_KEYS",
    "WORKSPACE_KEYS",
    "RobotProfile",
    "bundled_profiles",
    "check_locked_joints",
    "check_robot_name",
    "missing_file_message",
    "resolve_profile",
]

#: Folder of the bundled profiles.
BUNDLED_DIR = Path(__file__).resolve().parent / "profiles"

#: Limit fields of ``[limits]`` (units: rad/s, rad/s², rad/s³, N·m, N·m/s for revolute joints).
LIMIT_FIELDS = ("velocity", "acceleration", "jerk", "torque", "torque_rate")

#: Model kinds of ``[models]``: the classification SCA (paper), the distance-form SCA (m), the
#: JSDF, and the smaller SCA/JSDF the real-time controller benchmarks use.
MODEL_KINDS = ("sca", "sca_distance", "sca_pairwise", "jsdf", "sca_control", "jsdf_control")

#: Keys a ``[scenarios.NAME]`` table may set.
SCENARIO_KEYS = ("x_star", "x0", "q0", "obstacles", "sa_floor", "eca_links", "damping",
                 "max_speed", "ds_gain")

#: Keys a ``[campaign]`` table may set (m, m³; see ``boundary_learn.simulation.campaign``).
CAMPAIGN_KEYS = ("reach_m", "base_column_radius_m", "base_column_top_m", "min_target_z_m",
                 "sa_floor", "start_mi_margin", "start_self_margin_m", "start_sphere_margin_m",
                 "sphere_radius_m")

_TOP_KEYS = {"name", "description", "urdf", "srdf", "end_effector", "home", "locked_joints",
             "limits", "models", "jsdf", "scenarios", "campaign", "package_dirs", "workspace"}

#: Keys a ``[workspace]`` table may set (m, base frame): the mounting plane's height and an
#: optional axis-aligned table box (both corners or neither).
WORKSPACE_KEYS = ("floor_z", "table_min", "table_max")

_ERD = "erd:"


def bundled_profiles() -> list[str]:
    """Names of the bundled profiles (``--robot`` values)."""
    return sorted(p.stem for p in BUNDLED_DIR.glob("*.toml"))


def _floats(v: Any, what: str, *, finite: bool = True) -> tuple[float, ...]:
    if not isinstance(v, list | tuple) or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in v):
        raise ConfigError(f"{what} must be a list of numbers, got {v!r}")
    t = tuple(float(x) for x in v)
    if finite and not all(math.isfinite(x) for x in t):
        raise ConfigError(f"{what} must be finite numbers, got {v!r}")
    return t


#: ``[campaign]`` keys read as numbers (m, m³); others are left to their readers.
_CAMPAIGN_NUMBERS = ("reach_m", "base_column_radius_m", "base_column_top_m", "min_target_z_m",
                     "sa_floor")


def _campaign_table(t: Any) -> dict[str, Any]:
    if not isinstance(t, Mapping):
        raise ConfigError("campaign must be a table")
    for k in _CAMPAIGN_NUMBERS:
        v = t.get(k)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)
                              or not math.isfinite(v)):
            raise ConfigError(f"campaign.{k} must be a finite number, got {v!r}")
    return dict(t)


def _workspace_table(t: Any) -> dict[str, Any]:
    if not isinstance(t, Mapping):
        raise ConfigError("workspace must be a table")
    out: dict[str, Any] = {}
    for k, v in t.items():
        if k not in WORKSPACE_KEYS:
            raise ConfigError(f"workspace: unknown key {k!r}; known: {', '.join(WORKSPACE_KEYS)}")
        if k == "floor_z":
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(f"workspace.floor_z must be a finite number (m), got {v!r}")
            out[k] = float(v)
        else:
            out[k] = list(_vec3(v, f"workspace.{k}"))
    if ("table_min" in out) != ("table_max" in out):
        raise ConfigError("workspace: give both table_min and table_max (the table box's "
                          "corners, m) or neither")
    if "table_min" in out and not all(a < b for a, b in zip(out["table_min"], out["table_max"],
                                                            strict=True)):
        raise ConfigError(f"workspace: table_min {out['table_min']} must be below table_max "
                          f"{out['table_max']} in x, y and z")
    return out


def _locked_values(locked: Mapping[str, Any]) -> dict[str, float]:
    out = {}
    for k, v in locked.items():
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ConfigError(f"locked_joints.{k} must be a finite number (rad or m), got "
                              f"{v!r}")
        out[str(k)] = float(v)
    return out


def _vec3(v: Any, what: str) -> tuple[float, float, float]:
    t = _floats(v, what)
    if len(t) != 3:
        raise ConfigError(f"{what} must have 3 numbers (x, y, z in m), got {len(t)}")
    return (t[0], t[1], t[2])


@dataclass(frozen=True)
class RobotProfile:
    """One robot's facts (see the module docstring for the file format).

    Attributes:
        name: profile name (``--robot`` value; also the ``RobotModel`` name written into every
            dataset and model file).
        urdf: URDF location as written in the file (``erd:...``, absolute, or relative to
            ``source``'s folder); :attr:`urdf_path` resolves it.
        srdf: SRDF location (same rules), or None (all collision-link pairs checked except the
            automatically disabled ones).
        description: one line for ``robot info``.
        end_effector: task-space frame (default: the last link moved by the last joint).
        home: (n,) home/retract pose in q order (rad or m); None → the middle of the joint
            range (clipped to ±π for unlimited joints).
        locked_joints: joint → fixed value (rad or m); those joints are not in q.
        package_dirs: ``package://NAME`` → folder, for URDFs outside example-robot-data.
        limits: overrides of the arm's physical limits, field → (n,) tuple (see
            :data:`LIMIT_FIELDS`) plus ``source`` (free text). Missing fields: the URDF's
            velocity/effort; acceleration, jerk and torque rate unknown (inf, never checked).
        models: model kind → file name inside a model folder (default ``<name>_<kind>.npz``,
            ``sca_control``/``jsdf_control`` default to ``sca``/``jsdf``).
        sphere_links: bodies of the analytic sphere JSDF (tests and benchmarks); None → every
            collision link that moves.
        scenarios: scenario name → overrides (keys of :data:`SCENARIO_KEYS`): the paper's
            experiments placed for this arm. A scenario without an entry uses
            :func:`boundary_learn.simulation.scenarios.default_scenario_geometry`.
        campaign: randomized-campaign parameters for this arm (``reach_m``,
            ``base_column_radius_m``, ``sa_floor``).
        workspace: the arm's surroundings (``[workspace]``): ``floor_z`` (the mounting plane's
            height, m; default 0) and an optional table box ``table_min``/``table_max`` (m);
            see :meth:`floor_z` and :meth:`table_box`.
        source: the file the profile was read from (None: built in memory).
    """

    name: str
    urdf: str
    srdf: str | None = None
    description: str = ""
    end_effector: str | None = None
    home: tuple[float, ...] | None = None
    locked_joints: Mapping[str, float] = field(default_factory=dict)
    package_dirs: Mapping[str, str] = field(default_factory=dict)
    limits: Mapping[str, Any] = field(default_factory=dict)
    models: Mapping[str, str] = field(default_factory=dict)
    sphere_links: tuple[str, ...] | None = None
    scenarios: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    campaign: Mapping[str, Any] = field(default_factory=dict)
    workspace: Mapping[str, Any] = field(default_factory=dict)
    source: Path | None = None

    # ------------------------------------------------------------------ reading
    @classmethod
    def bundled(cls, name: str) -> RobotProfile:
        """The bundled profile ``name`` (``panda``, ``ur5``, …)."""
        path = BUNDLED_DIR / f"{name}.toml"
        if not path.is_file():
            raise RobotModelError(
                f"unknown robot {name!r}; bundled robots: {', '.join(bundled_profiles())} "
                "(or pass --profile FILE, or --urdf PATH [--srdf PATH])"
            )
        return cls.load(path)

    @classmethod
    def load(cls, path: str | Path) -> RobotProfile:
        """Read a profile file (TOML). Raises :class:`ConfigError` naming the file and key."""
        p = Path(path)
        if p.is_dir():
            raise ConfigError(f"robot profile {p} is a directory, not a file; give the .toml "
                              "file (write one with `boundary-learn robot init --urdf X --out "
                              "FILE`)")
        if not p.is_file():
            raise ConfigError(f"robot profile {p} not found (write one with `boundary-learn "
                              "robot init --urdf X --out FILE`)")
        try:
            data = tomllib.loads(p.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise ConfigError(f"robot profile {p} is not valid TOML: {e}") from None
        try:
            return cls.from_dict(data, source=p.resolve())
        except ConfigError as e:
            raise ConfigError(f"robot profile {p}: {e}") from None

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, source: Path | None = None) -> RobotProfile:
        """Build (and validate) a profile from the parsed TOML tables."""
        unknown = set(data) - _TOP_KEYS
        if unknown:
            raise ConfigError(f"unknown key(s) {sorted(unknown)}; known: {sorted(_TOP_KEYS)}")
        for key in ("name", "urdf"):
            if not isinstance(data.get(key), str) or not data[key]:
                raise ConfigError(f"'{key}' (a string) is required")
        home = data.get("home")
        limits = dict(data.get("limits", {}))
        for k, v in limits.items():
            if k == "source":
                if not isinstance(v, str):
                    raise ConfigError("limits.source must be a string")
                continue
            if k not in LIMIT_FIELDS:
                raise ConfigError(f"unknown limit {k!r}; known: {', '.join(LIMIT_FIELDS)}")
            vals = _floats(v, f"limits.{k}", finite=False)
            if any(not (x > 0) for x in vals):
                raise ConfigError(f"limits.{k} must be > 0 (omit a limit that is unknown)")
            limits[k] = vals
        models = dict(data.get("models", {}))
        for k, v in models.items():
            if k not in MODEL_KINDS:
                raise ConfigError(f"unknown model kind {k!r}; known: {', '.join(MODEL_KINDS)}")
            if not isinstance(v, str) or "/" in v or not v.endswith(".npz"):
                raise ConfigError(f"models.{k} must be a file name ending in .npz, got {v!r}")
        scen: dict[str, dict[str, Any]] = {}
        for sname, table in dict(data.get("scenarios", {})).items():
            if not isinstance(table, Mapping):
                raise ConfigError(f"scenarios.{sname} must be a table")
            scen[sname] = _check_scenario(sname, table)
        jsdf = dict(data.get("jsdf", {}))
        sphere_links = jsdf.get("sphere_links")
        if sphere_links is not None and (
                not isinstance(sphere_links, list)
                or not all(isinstance(x, str) for x in sphere_links)):
            raise ConfigError("jsdf.sphere_links must be a list of link names")
        campaign = _campaign_table(data.get("campaign", {}))
        for k, v in campaign.items():
            if k not in CAMPAIGN_KEYS:
                raise ConfigError(f"campaign: unknown key {k!r}; known: {', '.join(CAMPAIGN_KEYS)}")
            cvals: Any = v if k == "sphere_radius_m" else [v]
            if (not isinstance(cvals, list) or len(cvals) != (2 if k == "sphere_radius_m" else 1)
                    or not all(isinstance(x, int | float) and not isinstance(x, bool)
                               and math.isfinite(x) and (x >= 0 if k == "start_mi_margin"
                                                         else x > 0) for x in cvals)):
                raise ConfigError(f"campaign.{k} must be " + (
                    "[min, max] radii > 0 (m)" if k == "sphere_radius_m" else
                    "a finite number > 0") + f", got {v!r}")
        locked = data.get("locked_joints", {})
        if not isinstance(locked, Mapping):
            raise ConfigError("locked_joints must be a table joint = value")
        for k, v in locked.items():
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(f"locked_joints.{k} must be a finite number (rad or m), got "
                                  f"{v!r}")
        return cls(
            name=str(data["name"]),
            urdf=str(data["urdf"]),
            srdf=data.get("srdf") or None,
            description=str(data.get("description", "")),
            end_effector=data.get("end_effector") or None,
            home=_floats(home, "home") if home is not None else None,
            locked_joints=_locked_values(locked),
            package_dirs={str(k): str(v) for k, v in dict(data.get("package_dirs", {})).items()},
            limits=limits,
            models=models,
            sphere_links=tuple(sphere_links) if sphere_links is not None else None,
            scenarios=scen,
            campaign=campaign,
            workspace=_workspace_table(data.get("workspace", {})),
            source=source,
        )

    @classmethod
    def from_urdf(cls, urdf: str | Path, srdf: str | Path | None = None, *,
                  name: str | None = None, end_effector: str | None = None,
                  locked_joints: Mapping[str, float] | None = None) -> RobotProfile:
        """A profile for any URDF, defaults everywhere (``robot init`` fills in the rest).

        Cheap: only the ``<robot name=...>`` attribute is read here (the file's stem if it
        cannot be read); :meth:`robot` reads the URDF and its meshes and reports what is wrong.
        """
        u = Path(urdf).resolve()
        if not u.is_file():
            raise RobotModelError(missing_file_message("URDF", urdf))
        if srdf is not None and not Path(srdf).is_file():
            from boundary_learn.errors import SrdfError

            raise SrdfError(missing_file_message("SRDF", srdf))
        robot_name = name or _urdf_robot_name(u)
        return cls(name=robot_name, urdf=str(u),
                   srdf=str(Path(srdf).resolve()) if srdf else None,
                   description=f"{robot_name} from {u.name} (--urdf, defaults everywhere)",
                   end_effector=end_effector, locked_joints=dict(locked_joints or {}))

    # ------------------------------------------------------------------ paths
    def _resolve(self, loc: str) -> Path:
        if loc.startswith(_ERD):
            from boundary_learn.robot.assets import example_robot_data_root

            return example_robot_data_root() / loc[len(_ERD):]
        p = Path(loc).expanduser()
        if not p.is_absolute() and self.source is not None:
            p = self.source.parent / p
        return p

    @property
    def urdf_path(self) -> Path:
        """The URDF file (resolved)."""
        return self._resolve(self.urdf)

    @property
    def srdf_path(self) -> Path | None:
        """The SRDF file (resolved), or None."""
        return self._resolve(self.srdf) if self.srdf else None

    def with_srdf(self, srdf: str | Path | None) -> RobotProfile:
        """This profile with another SRDF (``--srdf``)."""
        return dataclasses.replace(self, srdf=str(Path(srdf).resolve()) if srdf else None)

    # ------------------------------------------------------------------ the robot
    def spec(self) -> Any:
        """The :class:`~boundary_learn.robot.model.RobotSpec` of this profile."""
        from boundary_learn.robot.model import RobotSpec

        srdf = self.srdf_path
        return RobotSpec(
            urdf=str(self.urdf_path),
            srdf=str(srdf) if srdf else None,
            name=self.name,
            locked_joints=dict(self.locked_joints),
            end_effector=self.end_effector,
            package_dirs={k: str(self._resolve(v)) for k, v in self.package_dirs.items()},
        )

    def robot(self) -> RobotModel:
        """The :class:`~boundary_learn.robot.model.RobotModel` (read from the URDF/SRDF).

        A profile without an SRDF (``--urdf X`` alone, or no ``srdf`` key) checks the pairs
        computed from the geometry (:func:`~boundary_learn.intake.pairs.computed_pairs_srdf`:
        deterministic and cached by URDF/mesh content), so every stage given the same URDF
        checks the same pairs."""
        from boundary_learn.robot.model import RobotModel

        srdf = self.srdf_path
        if srdf is not None and not srdf.is_file():
            raise RobotModelError(f"{missing_file_message('SRDF', srdf)} (profile {self.name})")
        if self.urdf_path.is_dir():
            raise RobotModelError(f"{missing_file_message('URDF', self.urdf_path)} (profile "
                                  f"{self.name}: its 'urdf' must name the .urdf file)")
        spec = self.spec()
        if srdf is None:
            from boundary_learn.intake.pairs import computed_pairs_srdf

            spec = dataclasses.replace(spec, srdf=str(computed_pairs_srdf(spec)))
        return RobotModel(spec)

    def arm_limits(self, robot: RobotModel | None = None) -> ArmLimits:
        """The arm's physical limits: the profile's ``[limits]`` over the URDF's defaults."""
        from boundary_learn.robot.limits import ArmLimits

        robot = robot or self.robot()
        base = ArmLimits.from_urdf(robot)
        n = robot.n_joints
        vals: dict[str, Any] = {}
        for f in LIMIT_FIELDS:
            v = self.limits.get(f)
            if v is None:
                vals[f] = getattr(base, f)
                continue
            if len(v) != n:
                raise ConfigError(
                    f"profile {self.name}: limits.{f} has {len(v)} values, the robot has {n} "
                    f"joints ({', '.join(robot.joint_names)})"
                )
            vals[f] = np.asarray(v, dtype=np.float64)
        src = str(self.limits.get("source") or base.source)
        return ArmLimits(tuple(robot.joint_names), source=src, **vals)

    def home_q(self, robot: RobotModel | None = None) -> np.ndarray:
        """(n,) home pose (rad or m), checked against the joint count and limits."""
        robot = robot or self.robot()
        n = robot.n_joints
        if self.home is None:
            lo = np.where(np.isfinite(robot.lower), robot.lower, -math.pi)
            hi = np.where(np.isfinite(robot.upper), robot.upper, math.pi)
            return 0.5 * (lo + hi)
        q = np.asarray(self.home, dtype=np.float64)
        if q.shape != (n,):
            raise ConfigError(
                f"profile {self.name}: home has {q.size} values, the robot has {n} joints "
                f"({', '.join(robot.joint_names)})"
            )
        if np.any(q < robot.lower - 1e-9) or np.any(q > robot.upper + 1e-9):
            raise ConfigError(f"profile {self.name}: home {list(q)} is outside the joint limits")
        return q

    def model_file(self, kind: str) -> str:
        """The file name of model ``kind`` (see :data:`MODEL_KINDS`) in a model folder."""
        if kind not in MODEL_KINDS:
            raise ConfigError(f"unknown model kind {kind!r}; known: {', '.join(MODEL_KINDS)}")
        if kind in self.models:
            return self.models[kind]
        if kind == "sca_control":
            return self.model_file("sca")
        if kind == "jsdf_control":
            return self.model_file("jsdf")
        return f"{self.name}_{kind}.npz"

    def model_path(self, kind: str, model_dir: str | Path | None = None) -> Path:
        """``model_dir / model_file(kind)`` — the file's place in that folder (to write a model
        there, or to read it) — or, without ``model_dir``, the bundled model of that name. To
        *find* a model (a folder first, then the bundled models) use :meth:`find_model`."""
        if model_dir is not None:
            return Path(model_dir) / self.model_file(kind)
        from boundary_learn.models import resolve

        return resolve(self.model_file(kind))

    def find_model(self, kind: str, model_dir: str | Path | None = None) -> Path:
        """Where model ``kind``'s file is read from: ``model_dir`` when given and it holds the
        file, else the bundled models (:func:`boundary_learn.models.resolve`; a path that does
        not exist when neither has it). Never a place to write to."""
        from boundary_learn.models import resolve

        return resolve(self.model_file(kind), model_dir)

    def scenario_overrides(self, scenario: str) -> dict[str, Any]:
        """The profile's ``[scenarios.<scenario>]`` table (empty if none)."""
        return dict(self.scenarios.get(scenario, {}))

    def campaign_value(self, key: str, default: Any) -> Any:
        """``[campaign]`` entry ``key`` of this profile, or ``default``."""
        return self.campaign.get(key, default)

    def floor_z(self) -> float:
        """Height of the mounting plane (m, base frame): ``[workspace] floor_z``, default 0 (the
        base frame's xy plane). No link may go below it (the ``floor`` constraint; the
        simulation measures it on the link meshes)."""
        return float(self.workspace.get("floor_z", 0.0))

    def table_box(self) -> tuple[tuple[float, float, float], tuple[float, float, float]] | None:
        """The optional table box ((x, y, z) min corner, max corner) in m (``[workspace]
        table_min``/``table_max``), or None."""
        lo, hi = self.workspace.get("table_min"), self.workspace.get("table_max")
        if lo is None or hi is None:
            return None
        return ((float(lo[0]), float(lo[1]), float(lo[2])),
                (float(hi[0]), float(hi[1]), float(hi[2])))

    # ------------------------------------------------------------------ identity / writing
    def to_dict(self) -> dict[str, Any]:
        """The TOML tables (what :meth:`save` writes)."""
        d: dict[str, Any] = {"name": self.name}
        if self.description:
            d["description"] = self.description
        d["urdf"] = self.urdf
        if self.srdf:
            d["srdf"] = self.srdf
        if self.end_effector:
            d["end_effector"] = self.end_effector
        if self.home is not None:
            d["home"] = list(self.home)
        if self.locked_joints:
            d["locked_joints"] = dict(self.locked_joints)
        if self.package_dirs:
            d["package_dirs"] = dict(self.package_dirs)
        if self.limits:
            d["limits"] = {k: (list(v) if not isinstance(v, str) else v)
                           for k, v in self.limits.items()}
        if self.models:
            d["models"] = dict(self.models)
        if self.sphere_links is not None:
            d["jsdf"] = {"sphere_links": list(self.sphere_links)}
        if self.scenarios:
            d["scenarios"] = {k: dict(v) for k, v in self.scenarios.items()}
        if self.campaign:
            d["campaign"] = dict(self.campaign)
        if self.workspace:
            d["workspace"] = dict(self.workspace)
        return d

    def sha256(self) -> str:
        """Digest of the profile's content (not of the file's formatting)."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()

    def to_toml(self) -> str:
        """The profile as TOML text (round-trips through :meth:`load`)."""
        return _dump_toml(self.to_dict(), header=(
            f"# Robot profile: {self.name} (boundary_learn; see boundary_learn/robot/profile.py)\n"
            "# Units: rad, m, s, N·m. 'erd:' paths are inside example-robot-data; relative paths\n"
            "# are relative to this file's folder.\n"))

    def save(self, path: str | Path, *, force: bool = False) -> Path:
        """Write the profile (atomically; refuses to overwrite unless ``force``)."""
        from boundary_learn.errors import OutputExistsError

        p = Path(path)
        if p.exists() and not force:
            raise OutputExistsError(f"{p} already exists; pass --force to replace it")
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(f".{p.name}.tmp")
        tmp.write_text(self.to_toml())
        tmp.replace(p)
        return p


def _check_scenario(name: str, table: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in table.items():
        if k not in SCENARIO_KEYS:
            raise ConfigError(f"scenarios.{name}: unknown key {k!r}; known: "
                              f"{', '.join(SCENARIO_KEYS)}")
        w = f"scenarios.{name}.{k}"
        if k in ("x_star", "x0"):
            out[k] = _vec3(v, w)
        elif k == "q0":
            out[k] = _floats(v, w)
        elif k == "obstacles":
            if not isinstance(v, list):
                raise ConfigError(f"{w} must be a list of [cx, cy, cz, r] (m)")
            obs = []
            for o in v:
                t = _floats(o, w)
                if len(t) != 4 or not t[3] > 0:
                    raise ConfigError(f"{w}: each obstacle is [cx, cy, cz, r] with r > 0 (m)")
                obs.append(((t[0], t[1], t[2]), t[3]))
            out[k] = tuple(obs)
        elif k == "eca_links":
            if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
                raise ConfigError(f"{w} must be a list of link names")
            out[k] = tuple(v)
        else:
            if not isinstance(v, int | float) or not v > 0:
                raise ConfigError(f"{w} must be a number > 0")
            out[k] = float(v)
    return out


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        if isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(f"cannot write {v} to TOML (omit unknown limits)")
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ConfigError(f"cannot write {type(v).__name__} to TOML")


def _toml_key(k: str) -> str:
    return k if k.replace("-", "").replace("_", "").isalnum() else json.dumps(k)


def _dump_toml(d: Mapping[str, Any], header: str = "") -> str:
    lines = [header] if header else []

    def table(prefix: str, t: Mapping[str, Any]) -> None:
        scalars = {k: v for k, v in t.items() if not isinstance(v, Mapping)}
        subs = {k: v for k, v in t.items() if isinstance(v, Mapping)}
        if prefix and (scalars or not subs):
            lines.append(f"\n[{prefix}]")
        for k, v in scalars.items():
            if isinstance(v, tuple) and v and isinstance(v[0], tuple):  # obstacles
                v = [[*c, r] for c, r in v]
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        for k, v in subs.items():
            table(f"{prefix}.{_toml_key(k)}" if prefix else _toml_key(k), v)

    table("", d)
    return "\n".join(lines).lstrip("\n") + "\n"


def resolve_profile(robot: str | None = None, *, profile: str | Path | None = None,
                    urdf: str | Path | None = None,
                    srdf: str | Path | None = None) -> RobotProfile:
    """The CLI's robot options → a profile: ``--profile`` > ``--urdf`` > ``--robot`` (default
    ``panda``); ``--srdf`` replaces the chosen profile's SRDF."""
    if profile is not None and urdf is not None:
        raise ConfigError("give --profile or --urdf, not both (a profile names its URDF)")
    if profile is not None:
        p = RobotProfile.load(profile)
    elif urdf is not None:
        return RobotProfile.from_urdf(urdf, srdf)
    else:
        p = RobotProfile.bundled(robot or "panda")
    return p.with_srdf(srdf) if srdf is not None else p


#: What a robot name may contain: it names files (``<name>_sca.npz``, ``<name>.srdf``) and is
#: written into every dataset and model file.
_NAME_OK = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-.")


def check_robot_name(name: str, what: str = "--name") -> str:
    """``name`` if it can name a robot (letters, digits, ``_``, ``-``, ``.``; not starting with
    ``.`` or ``-``), else a one-line :class:`ConfigError` saying why and what to do."""
    bad = sorted({c for c in name if c not in _NAME_OK})
    if not name or bad or name[0] in ".-":
        why = ("is empty" if not name else
               f"contains {', '.join(repr(c) for c in bad)}" if bad else
               f"starts with {name[0]!r}")
        raise ConfigError(
            f"{what} {name!r} {why}: a robot name names its model files (<name>_sca.npz) and "
            "is written into every dataset; use letters, digits, '_', '-' and '.', e.g. "
            f"{_suggest_name(name)!r}")
    return name


def _suggest_name(name: str) -> str:
    s = "".join(c if c in _NAME_OK else "_" for c in name).lstrip(".-_")
    return s or "my_robot"


def check_locked_joints(urdf: str | Path, locked: Any, *, what: str = "--lock"
                        ) -> dict[str, float]:
    """Check joints to hold fixed against the URDF; return them as ``{joint: value}``.

    ``locked``: a mapping joint → value, or a sequence of ``(joint, value)`` pairs (so that a
    joint given twice is caught). Each joint must be a joint of the URDF that moves (revolute,
    prismatic or continuous; a mimic joint may be locked too, e.g. the second finger of a
    gripper), given once, with a finite value inside its ``<limit lower upper>`` (continuous
    joints: any finite value).
    Raises a one-line :class:`ConfigError` naming the joint, the problem and what to do.
    Self-contained: reads only the URDF's ``<joint>`` elements.
    """
    import xml.etree.ElementTree as ET

    items = list(locked.items()) if isinstance(locked, Mapping) else list(locked)
    if not items:
        return {}
    try:
        root = ET.parse(Path(urdf)).getroot()
    except (ET.ParseError, OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"cannot check {what}: the URDF {urdf} does not parse ({e})") from None
    joints = {str(j.get("name")): j for j in root.findall("joint") if j.get("name")}
    movable = sorted(n for n, j in joints.items()
                     if j.get("type") in ("revolute", "prismatic", "continuous"))
    out: dict[str, float] = {}
    for name, value in items:
        name = str(name)
        if name in out:
            raise ConfigError(f"{what}: joint {name!r} is given twice ({out[name]:g} and "
                              f"{value}); give each joint once")
        j = joints.get(name)
        if j is None:
            raise ConfigError(f"{what}: locked joints not in the URDF: {name!r} is not a joint "
                              f"of {Path(urdf).name} (movable joints: "
                              f"{', '.join(movable) or 'none'})")
        jtype = j.get("type")
        if jtype not in ("revolute", "prismatic", "continuous"):
            raise ConfigError(f"{what}: joint {name!r} is {jtype!r}, not a movable joint; "
                              "there is nothing to lock (leave it out)")
        try:
            v = float(value)
        except (TypeError, ValueError):
            v = math.nan
        if isinstance(value, bool) or not math.isfinite(v):
            raise ConfigError(f"{what}: joint {name!r} needs a finite number (rad or m), got "
                              f"{value!r}")
        lim = j.find("limit")
        if jtype != "continuous" and lim is not None and lim.get("lower") is not None \
                and lim.get("upper") is not None:
            try:
                lo, hi = float(lim.get("lower", "")), float(lim.get("upper", ""))
            except ValueError:
                lo, hi = -math.inf, math.inf  # the robot check reports bad limits
            if not lo - 1e-9 <= v <= hi + 1e-9:
                unit = "m" if jtype == "prismatic" else "rad"
                raise ConfigError(f"{what}: {name}={v:g} is outside the joint's limits "
                                  f"[{lo:g}, {hi:g}] {unit}; choose a value inside them")
        out[name] = v
    return out


def _urdf_robot_name(urdf: Path) -> str:
    """``<robot name=...>`` of a URDF (the file stem if it cannot be read; the full parse that
    follows reports what is wrong with it)."""
    import xml.etree.ElementTree as ET

    try:
        name = ET.parse(urdf).getroot().get("name")
    except (ET.ParseError, OSError, UnicodeDecodeError):
        name = None
    return name or urdf.stem


def _bundled_robot(name: str) -> RobotModel:
    return RobotProfile.bundled(name).robot()


def _install_preset_reader() -> None:
    from boundary_learn.robot import model

    if _bundled_robot not in model.PRESET_READERS:
        model.PRESET_READERS.append(_bundled_robot)


_install_preset_reader()
