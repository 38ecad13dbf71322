"""Generate a MuJoCo model (MJCF) of a robot from the same URDF/SRDF the rest of the toolkit uses.

Steps (all automatic, nothing hand-edited):

1. rewrite the URDF: visual elements removed, ``package://`` mesh URIs replaced with absolute
   paths (as resolved by :class:`~boundary_learn.robot.RobotModel`); meshes MuJoCo cannot decode
   (anything but STL, OBJ, MSH: e.g. COLLADA ``.dae``) converted once to binary STL in a cache
   folder (:func:`mesh_cache_dir`; file name = the source's SHA-256, so an edited source makes a
   new file and an unchanged one is reused); locked joints (the Panda's fingers) turned into
   ``fixed`` joints at their locked value 0, ``<dynamics>`` damping removed unless asked for (the
   controller's Pinocchio model has none). Continuous joints stay continuous: MuJoCo makes them
   hinges without a range (``limited="false"``);
2. compile it with MuJoCo's URDF importer (``fusestatic="false"`` so every URDF link stays a body
   with its own name, ``discardvisual="true"``) and save the MJCF;
3. post-process the MJCF: SRDF ``disable_collisions`` pairs as ``<contact><exclude>``, sphere
   obstacles as geoms in the world body, time step, contacts disabled by default (ground truth
   comes from exact geometry; MuJoCo contacts would only hide what the constraints prevent).

Units: metres, radians, seconds.
"""

from __future__ import annotations

import os
import re
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from boundary_learn.errors import RobotModelError

if TYPE_CHECKING:
    from boundary_learn.robot.model import RobotModel

__all__ = ["MUJOCO_MESH_SUFFIXES", "MjcfOptions", "build_mjcf", "load_mujoco_model",
           "mesh_cache_dir", "mujoco_mesh_file"]

#: Mesh file types MuJoCo decodes itself; others are converted (:func:`mujoco_mesh_file`).
MUJOCO_MESH_SUFFIXES = (".stl", ".obj", ".msh")

#: Bumped when the conversion changes (part of the cache file name).
_CONVERTER_VERSION = "1"


@dataclass(frozen=True)
class MjcfOptions:
    """How the MJCF is generated.

    Attributes:
        timestep: plant integration step (s).
        integrator: MuJoCo integrator name (``"Euler"``, ``"RK4"``, ``"implicitfast"``).
        contacts: keep MuJoCo contacts enabled (default off: links pass through each other and
            the obstacles, penetration is measured from exact geometry instead).
        joint_damping: keep the URDF ``<dynamics damping>`` values (default: removed).
        gravity: (3,) m/s².
    """

    timestep: float = 1e-3
    integrator: str = "Euler"
    contacts: bool = False
    joint_damping: bool = False
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)


def _resolve(robot: RobotModel, fn: str) -> str:
    """Absolute path of a URDF mesh URI, resolved exactly as the RobotModel resolves it."""
    from boundary_learn.robot.assets import require_file, resolve_uri

    pkg = {k: Path(v) for k, v in robot.spec.package_dirs.items()}
    path = resolve_uri(fn, base_dir=Path(robot.urdf_path).parent, package_dirs=pkg)
    return str(require_file(path, f"mesh {fn!r}").resolve())


def mesh_cache_dir() -> Path:
    """Folder of converted meshes: ``$XDG_CACHE_HOME/boundary_learn/meshes`` (default
    ``~/.cache/boundary_learn/meshes``)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "boundary_learn" / "meshes"


def mujoco_mesh_file(path: str | Path, cache_dir: str | Path | None = None) -> Path:
    """A mesh file MuJoCo can read with the same surface as ``path``.

    STL/OBJ/MSH files are returned as they are. Any other format trimesh reads (COLLADA, PLY,
    GLB, …) is converted once — read and repaired as the
    :class:`~boundary_learn.robot.RobotModel` reads it, written as binary STL (same units) to
    ``cache_dir/<sha256 of the source>-v<N>.stl`` — and the cached file is returned on later
    calls without reading the source mesh again.
    """
    src = Path(path)
    if src.suffix.lower() in MUJOCO_MESH_SUFFIXES:
        return src
    from boundary_learn.robot.assets import sha256_file

    folder = Path(cache_dir) if cache_dir is not None else mesh_cache_dir()
    dst = folder / f"{sha256_file(src)}-v{_CONVERTER_VERSION}.stl"
    if dst.is_file():
        return dst
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RobotModelError(
            f"cannot create the mesh cache folder {folder} ({e.strerror}); set XDG_CACHE_HOME "
            f"to a writable folder (MuJoCo cannot read {src.name} and it must be converted)"
        ) from None
    _convert_mesh(src, dst)
    return dst


def _convert_mesh(src: Path, dst: Path) -> None:
    """Write ``src`` (read and repaired like the RobotModel's meshes) as binary STL to ``dst``
    (atomically: a temporary file renamed)."""
    from boundary_learn.robot.model import _load_mesh

    data = _load_mesh(src).export(file_type="stl")
    assert isinstance(data, bytes)  # binary STL
    fd, tmp = tempfile.mkstemp(suffix=".stl.tmp", dir=dst.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, dst)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _rewrite_urdf(robot: RobotModel, options: MjcfOptions) -> str:
    root = ET.parse(robot.urdf_path).getroot()
    for link in root.findall("link"):
        for vis in link.findall("visual"):
            link.remove(vis)
    for m in root.iter("mesh"):
        fn = m.get("filename", "")
        if fn:
            m.set("filename", str(mujoco_mesh_file(_resolve(robot, fn))))
    locked = dict(robot.spec.locked_joints)
    for j in root.findall("joint"):
        name = j.get("name", "")
        if name in locked:
            if abs(float(locked[name])) > 0.0:
                raise RobotModelError(
                    f"locked joint {name!r} at {locked[name]} != 0 is not supported by the MJCF "
                    "generator (only joints locked at 0 become fixed)"
                )
            j.set("type", "fixed")
            for tag in ("mimic", "limit", "axis", "dynamics"):
                for el in j.findall(tag):
                    j.remove(el)
        if not options.joint_damping:
            for el in j.findall("dynamics"):
                j.remove(el)
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(mj, "compiler", {"fusestatic": "false", "discardvisual": "true",
                                   "balanceinertia": "true", "strippath": "false"})
    return ET.tostring(root, encoding="unicode")


def _rpy_quat(rpy: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw (rad; R = Rz(y)·Ry(p)·Rx(r)) as a MuJoCo quaternion (w, x, y, z)."""
    r, p, y = (0.5 * float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def _fmt(v: np.ndarray) -> str:
    return " ".join(repr(float(a)) for a in v)


def _exact_body_frames(root: ET.Element, urdf_path: str) -> None:
    """Overwrite body pos/quat and joint axes with full-precision values from the URDF.

    ``mj_saveLastXML`` writes 6 significant digits, which puts MuJoCo's forward kinematics ~1e-6
    off the URDF's; the joint origins are re-derived here so both agree to machine precision.
    """
    urdf = ET.parse(urdf_path).getroot()
    frames: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray | None]] = {}
    for j in urdf.findall("joint"):
        child = j.find("child")
        if child is None:
            continue
        o = j.find("origin")
        xyz = np.fromstring(o.get("xyz", "0 0 0"), sep=" ") if o is not None else np.zeros(3)
        rpy = np.fromstring(o.get("rpy", "0 0 0"), sep=" ") if o is not None else np.zeros(3)
        ax = j.find("axis")
        axis = np.fromstring(ax.get("xyz", "1 0 0"), sep=" ") if ax is not None else None
        frames[child.get("link", "")] = (xyz, rpy, axis)
    for body in root.iter("body"):
        f = frames.get(body.get("name", ""))
        if f is None:
            continue
        xyz, rpy, axis = f
        body.set("pos", _fmt(xyz))
        body.set("quat", _fmt(_rpy_quat(rpy)))
        jel = body.find("joint")
        if jel is not None and axis is not None:
            jel.set("axis", _fmt(axis / np.linalg.norm(axis)))


def build_mjcf(
    robot: RobotModel,
    obstacles: Sequence[tuple[Sequence[float] | np.ndarray, float]] = (),
    options: MjcfOptions | None = None,
) -> str:
    """MJCF text of ``robot`` (collision meshes only) with sphere ``obstacles`` ((centre m, r m)).

    Joint order and limits are the URDF's (checked against the RobotModel by the tests).
    """
    import mujoco

    opt = options or MjcfOptions()
    urdf_xml = _rewrite_urdf(robot, opt)
    with tempfile.TemporaryDirectory() as tmp:
        src = os.path.join(tmp, "robot.urdf")
        Path(src).write_text(urdf_xml)
        try:
            m = mujoco.MjModel.from_xml_path(src)
        except ValueError as e:
            raise RobotModelError(f"MuJoCo could not compile {robot.urdf_path}: {e}") from e
        dst = os.path.join(tmp, "robot.xml")
        mujoco.mj_saveLastXML(dst, m)
        mjcf = Path(dst).read_text()
    root = ET.fromstring(mjcf)
    _exact_body_frames(root, str(robot.urdf_path))
    # options
    for el in root.findall("option"):
        root.remove(el)
    option = ET.Element("option", {
        "timestep": repr(float(opt.timestep)),
        "integrator": opt.integrator,
        "gravity": " ".join(repr(float(g)) for g in opt.gravity),
    })
    if not opt.contacts:
        ET.SubElement(option, "flag", {"contact": "disable"})
    root.insert(1, option)
    # SRDF disabled pairs → <exclude>
    bodies = {b.get("name") for b in root.iter("body")}
    contact = root.find("contact")
    if contact is None:
        contact = ET.SubElement(root, "contact")
    for a, b in sorted(robot.disabled_pairs):
        if a in bodies and b in bodies:
            ET.SubElement(contact, "exclude", {"body1": a, "body2": b})
    # obstacles: visual/contact-free marker geoms (ground truth is computed exactly elsewhere)
    world = root.find("worldbody")
    assert world is not None
    # lighting for offscreen rendering (no effect on the dynamics)
    world.insert(0, ET.Element("light", {"name": "key", "pos": "1 -1 3", "dir": "-0.3 0.3 -1",
                                         "directional": "true", "diffuse": "0.8 0.8 0.8"}))
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "headlight", {"ambient": "0.35 0.35 0.35", "diffuse": "0.4 0.4 0.4"})
    for k, (c, r) in enumerate(obstacles):
        cc = np.asarray(c, dtype=float).reshape(3)
        ET.SubElement(world, "geom", {
            "name": f"obstacle{k}", "type": "sphere", "size": repr(float(r)),
            "pos": " ".join(repr(float(v)) for v in cc), "rgba": "0.9 0.2 0.2 0.5",
            "contype": "0" if not opt.contacts else "1",
            "conaffinity": "0" if not opt.contacts else "1",
        })
    text = ET.tostring(root, encoding="unicode")
    return re.sub(r">\s*<", ">\n<", text)


def load_mujoco_model(
    robot: RobotModel,
    obstacles: Sequence[tuple[Sequence[float] | np.ndarray, float]] = (),
    options: MjcfOptions | None = None,
) -> Any:
    """Compiled ``mujoco.MjModel`` of :func:`build_mjcf` (mesh paths are absolute)."""
    import mujoco

    xml = build_mjcf(robot, obstacles, options)
    try:
        return mujoco.MjModel.from_xml_string(xml)
    except ValueError as e:
        raise RobotModelError(f"MuJoCo could not compile the generated MJCF: {e}") from e
