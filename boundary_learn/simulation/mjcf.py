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
    for j in root.findall("joint"):  # a mimic joint of a locked master is locked with it
        mim = j.find("mimic")
        if mim is not None and mim.get("joint") in locked:
            locked[j.get("name", "")] = (float(mim.get("multiplier", 1.0))
                                         * float(locked[str(mim.get("joint"))])
                                         + float(mim.get("offset", 0.0)))
    for j in root.findall("joint"):
        name = j.get("name", "")
        if name in locked:
            _fix_joint_at(j, float(locked[name]))
            j.set("type", "fixed")
            for tag in ("mimic", "limit", "axis", "dynamics"):
                for el in j.findall(tag):
                    j.remove(el)
        if not options.joint_damping:
            for el in j.findall("dynamics"):
                j.remove(el)
    _repair_inertias(root)
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(mj, "compiler", {"fusestatic": "false", "discardvisual": "true",
                                   "balanceinertia": "true", "strippath": "false"})
    return ET.tostring(root, encoding="unicode")


def _fix_joint_at(j: ET.Element, value: float) -> None:
    """Fold a locked joint's value into its ``<origin>`` (revolute/continuous: a rotation by
    ``value`` rad about the axis; prismatic: a translation by ``value`` m along it), so the
    joint can become ``fixed`` with the child where the locked value puts it."""
    if value == 0.0:
        return
    o = j.find("origin")
    if o is None:
        o = ET.SubElement(j, "origin")
    xyz = np.fromstring(o.get("xyz", "0 0 0"), sep=" ")
    rpy = np.fromstring(o.get("rpy", "0 0 0"), sep=" ")
    ax = j.find("axis")
    axis = np.fromstring(ax.get("xyz", "1 0 0"), sep=" ") if ax is not None else np.eye(3)[0]
    axis = axis / np.linalg.norm(axis)
    R = _rpy_matrix(rpy)
    if j.get("type") == "prismatic":
        xyz = xyz + R @ (axis * value)
    else:
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        Ra = np.eye(3) + np.sin(value) * K + (1 - np.cos(value)) * K @ K
        R = R @ Ra
    o.set("xyz", _fmt(xyz))
    o.set("rpy", _fmt(_matrix_rpy(R)))


def _rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw → rotation matrix, R = Rz(y)·Ry(p)·Rx(r)."""
    r, p, y = (float(a) for a in rpy)
    cx, sx, cy, sy, cz, sz = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return np.asarray(Rz @ Ry @ Rx)


def _matrix_rpy(R: np.ndarray) -> np.ndarray:
    """Rotation matrix → URDF roll-pitch-yaw (inverse of :func:`_rpy_matrix`)."""
    p = float(np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0])))
    if abs(np.cos(p)) < 1e-12:  # gimbal lock: put everything in yaw
        return np.array([0.0, p, float(np.arctan2(-R[0, 1], R[1, 1]))])
    return np.array([float(np.arctan2(R[2, 1], R[2, 2])), p,
                     float(np.arctan2(R[1, 0], R[0, 0]))])


#: Smallest principal moment of inertia (kg·m²) given to a body whose URDF inertia MuJoCo
#: rejects (relative to its largest moment; absolute floor for an all-zero tensor).
_INERTIA_REL_FLOOR = 1e-3
_INERTIA_ABS_FLOOR = 1e-9
#: Relative margin kept on the triangle inequality (MuJoCo rejects A + B = C to rounding: the
#: TIAGo's ``arm_1_link`` has A + B − C = 2e-12 kg·m²).
_TRIANGLE_SLACK = 1e-6


def _repair_inertias(root: ET.Element) -> list[str]:
    """Make every link's ``<inertial>`` one MuJoCo accepts, and say which were changed.

    MuJoCo refuses a body whose inertia tensor is not positive definite or whose principal
    moments violate the triangle inequality (TIAGo's ``base_antenna_left_link``: "inertia must
    have positive eigenvalues"; ``arm_1_link``: A + B ≥ C by 2e-12 only). Each such tensor is
    replaced by its principal moments clipped from below at 1e-3 × the largest, then raised to
    satisfy the triangle inequality with a relative slack of 1e-6, in the same principal
    axes (a tensor of zeros is a massless frame and stays). The controller's Pinocchio model
    keeps the URDF's values: the change is far below what moves an arm. One warning lists the
    repaired links."""
    repaired = []
    for link in root.findall("link"):
        inertial = link.find("inertial")
        if inertial is None:
            continue
        mass_el = inertial.find("mass")
        ine = inertial.find("inertia")
        if mass_el is None or ine is None:
            continue
        try:
            vals = {k: float(ine.get(k, "0")) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
        except ValueError:
            continue
        inertia = np.array([[vals["ixx"], vals["ixy"], vals["ixz"]],
                      [vals["ixy"], vals["iyy"], vals["iyz"]],
                      [vals["ixz"], vals["iyz"], vals["izz"]]])
        w, V = np.linalg.eigh(inertia)
        if not np.any(w > 0):  # no inertia at all: a frame (MuJoCo accepts it as such)
            continue
        floor = max(_INERTIA_REL_FLOOR * float(w.max()), _INERTIA_ABS_FLOOR)
        slack = 1 + _TRIANGLE_SLACK
        ok_tri = all(w[i] + w[(i + 1) % 3] >= w[(i + 2) % 3] * slack for i in range(3))
        if w.min() > 0 and ok_tri:
            continue
        w2 = np.maximum(w, floor)
        for _ in range(4):  # triangle inequality (with slack): each moment < the other two
            for i in range(3):
                others = w2[(i + 1) % 3] + w2[(i + 2) % 3]
                if w2[i] * slack > others:
                    w2[(i + 1) % 3] += 0.5 * (w2[i] * slack - others)
                    w2[(i + 2) % 3] += 0.5 * (w2[i] * slack - others)
        fixed = V @ np.diag(w2) @ V.T
        for k, (a, b) in {"ixx": (0, 0), "ixy": (0, 1), "ixz": (0, 2), "iyy": (1, 1),
                          "iyz": (1, 2), "izz": (2, 2)}.items():
            ine.set(k, repr(float(fixed[a, b])))
        repaired.append(f"{link.get('name')} (moments {', '.join(f'{x:.3g}' for x in w)} → "
                        f"{', '.join(f'{x:.3g}' for x in w2)} kg·m²)")
    if repaired:
        import warnings

        warnings.warn("MuJoCo plant: inertias MuJoCo rejects were made valid (smallest principal "
                      "moment raised, triangle inequality restored; the controller keeps the "
                      f"URDF's): {'; '.join(repaired)}", stacklevel=2)
    return repaired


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


def _exact_body_frames(root: ET.Element, urdf_xml: str) -> None:
    """Overwrite body pos/quat and joint axes with full-precision values from the URDF.

    ``mj_saveLastXML`` writes 6 significant digits, which puts MuJoCo's forward kinematics ~1e-6
    off the URDF's; the joint origins are re-derived here so both agree to machine precision.
    """
    urdf = ET.fromstring(urdf_xml)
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
    _exact_body_frames(root, urdf_xml)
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
