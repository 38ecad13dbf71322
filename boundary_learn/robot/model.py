"""The robot model: joints, limits, link collision geometry, forward kinematics, allowed pairs.

:class:`RobotModel` is read from a URDF (+ optional SRDF) and is the single description of the
robot that every other stage uses. Units: metres, radians, N·m. Joint order is the URDF order of
the actuated (non-fixed, non-mimic, non-locked) joints and is written into every artefact.

Two FK implementations are provided and cross-checked in the tests:
``fk`` (numpy, torch-free, used by the labelers and exported models) and ``fk_torch``
(pytorch-kinematics, float32/float64, batched on CPU or GPU, used by the trainers).
"""

from __future__ import annotations

import contextlib
import io
import logging
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import trimesh

from boundary_learn.errors import RobotModelError, SrdfError
from boundary_learn.robot.assets import require_file, resolve_uri, sha256_file
from boundary_learn.robot.kinematics import FIXED, PRISMATIC, REVOLUTE, KinematicTree
from boundary_learn.robot.srdf import DisabledPair, pair_key, read_srdf

if TYPE_CHECKING:
    import torch


@dataclass(frozen=True)
class RobotSpec:
    """Everything needed to rebuild a :class:`RobotModel` (picklable; sent to worker processes).

    Attributes:
        urdf: URDF path.
        srdf: SRDF path with ``disable_collisions``; ``None`` means every pair of collision links
            is checked unless ``disabled_pairs`` is given.
        name: robot name (default: the URDF's ``<robot name=>``).
        locked_joints: joint name → fixed value (rad or m); those joints are not in q.
        end_effector: task-space frame name (default: last link of the actuated chain).
        package_dirs: extra ``package://NAME`` → folder mappings.
        auto_disable: disable (and report in ``RobotModel.auto_disabled_pairs``) pairs of links
            that are rigidly attached (fixed or locked joints only between them) and in contact —
            they would be "collided" in every configuration — unless the SRDF lists them.
        extra_disabled: further ``(link1, link2, reason)`` pairs to exclude (e.g. found always in
            contact by :func:`~boundary_learn.intake.pairs.always_colliding_pairs`).
    """

    urdf: str
    srdf: str | None = None
    name: str | None = None
    locked_joints: dict[str, float] = field(default_factory=dict)
    end_effector: str | None = None
    package_dirs: dict[str, str] = field(default_factory=dict)
    auto_disable: bool = True
    extra_disabled: tuple[tuple[str, str, str], ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class LinkGeometry:
    """Collision geometry of one link, in the link frame (metres).

    Attributes:
        name: link name.
        pieces: one closed triangle mesh per URDF ``<collision>`` element (primitives meshed:
            boxes exactly, spheres and cylinders as fine tessellations).
        sources: where each piece came from (mesh path or primitive description).
    """

    name: str
    pieces: list[trimesh.Trimesh]
    sources: list[str]

    @cached_property
    def mesh(self) -> trimesh.Trimesh:
        """All pieces concatenated into one mesh (link frame)."""
        if len(self.pieces) == 1:
            return self.pieces[0]
        merged = trimesh.util.concatenate(self.pieces)
        assert isinstance(merged, trimesh.Trimesh)
        return merged

    @cached_property
    def convex_pieces(self) -> list[trimesh.Trimesh]:
        """Convex hull of each piece (GJK/EPA geometry)."""
        return [p.convex_hull for p in self.pieces]


#: name → :class:`RobotModel` of a bundled robot (:meth:`RobotModel.from_preset`), installed by
#: :mod:`boundary_learn.robot.profile` (the last one installed is used).
PRESET_READERS: list[Callable[[str], RobotModel]] = []


class RobotModel:
    """A robot read from URDF (+ SRDF). See the module docstring.

    Attributes:
        name: robot name.
        spec: the :class:`RobotSpec` it was built from.
        urdf_sha256 / srdf_sha256: identity of the robot description files.
        joint_names: actuated joints, in q order.
        lower, upper: (n,) position limits (rad or m); effort (N·m or N), velocity (rad/s or m/s).
            A ``continuous`` joint (no position limit; any URDF ``<limit lower/upper>`` on it is
            ignored) gets [−π, π]: the range every sampler draws it from and the learned
            models cover (FK is 2π-periodic in it, so that is every pose).
        tree: the torch-free :class:`KinematicTree`.
        geometry: collision link name → :class:`LinkGeometry`, in tree order.
        disabled_pairs: SRDF ``disable_collisions`` entries (sorted pair → reason), plus the
            automatically disabled ones.
        auto_disabled_pairs: pairs disabled on load although no SRDF lists them (pair → why):
            rigidly attached links in contact (MoveIt: "Adjacent" / "Always"), and
            ``spec.extra_disabled``.
        allowed_pairs: collision-link pairs that are checked (all pairs minus disabled), sorted.
    """

    def __init__(self, spec: RobotSpec) -> None:
        self.spec = spec
        urdf_path = Path(spec.urdf)
        if not urdf_path.is_file():
            from boundary_learn.robot.assets import missing_file_message

            raise RobotModelError(missing_file_message("URDF", urdf_path))
        self.urdf_path = urdf_path.resolve()
        self.urdf_sha256 = sha256_file(urdf_path)
        try:
            self._urdf_text = urdf_path.read_text()
        except UnicodeDecodeError:
            raise RobotModelError(
                f"{urdf_path} is not a URDF (not UTF-8 text; a mesh file?); pass the robot's "
                ".urdf file"
            ) from None
        robot = _parse_urdf(urdf_path)
        self.name: str = spec.name or robot.name
        self._build_tree(robot)
        self._load_geometry(robot)
        self.srdf_path = Path(spec.srdf).resolve() if spec.srdf else None
        if self.srdf_path is not None and not self.srdf_path.is_file():
            raise SrdfError(f"SRDF file not found: {spec.srdf}")
        self.srdf_sha256 = sha256_file(self.srdf_path) if self.srdf_path else None
        self.disabled_pairs: dict[tuple[str, str], str] = {}
        if self.srdf_path is not None:
            for dp in read_srdf(self.srdf_path, known_links=self.tree.link_names):
                self.disabled_pairs[dp.key] = dp.reason
        self.auto_disabled_pairs: dict[tuple[str, str], str] = {}
        for a, b, reason in spec.extra_disabled:
            key = pair_key(a, b)
            if key not in self.disabled_pairs:
                self.disabled_pairs[key] = reason
                self.auto_disabled_pairs[key] = reason
        if spec.auto_disable:
            for key, why in self._rigid_contacts().items():
                self.disabled_pairs[key] = "Always"
                self.auto_disabled_pairs[key] = why
            for key, why in self._always_contact_pairs().items():
                self.disabled_pairs[key] = "Always"
                self.auto_disabled_pairs[key] = why
            for key, why in self._constant_distance_pairs().items():
                self.disabled_pairs[key] = "Never"
                self.auto_disabled_pairs[key] = why
        self.end_effector = spec.end_effector or self._default_end_effector()
        # hull_unreliable_pairs: allowed pairs whose convex hulls overlap while the meshes are
        # apart in most random configurations; the convex labeler measures their distance on the
        # meshes there. housings: adjacent links (nearly) touching in most configurations.
        housings, self.hull_unreliable_pairs = self._sampled_pair_checks()
        if spec.auto_disable:
            for key, why in housings.items():
                self.disabled_pairs[key] = "Adjacent"
                self.auto_disabled_pairs[key] = why

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_preset(cls, name: str) -> RobotModel:
        """A bundled robot (``panda``, ``ur5``, …): its profile's URDF/SRDF, locked joints and
        end effector (``boundary_learn/robot/profiles/<name>.toml``; the profile module, which
        owns them and is imported with :mod:`boundary_learn.robot`, installs the reader in
        :data:`PRESET_READERS`, so this module needs nothing above it)."""
        if not PRESET_READERS:
            raise RobotModelError("no bundled robot profiles are installed: import "
                                  "boundary_learn.robot (it installs them)")
        return PRESET_READERS[-1](name)

    @classmethod
    def from_urdf(
        cls,
        urdf: str | Path,
        srdf: str | Path | None = None,
        *,
        locked_joints: dict[str, float] | None = None,
        name: str | None = None,
        end_effector: str | None = None,
    ) -> RobotModel:
        """Any URDF (+ optional SRDF)."""
        return cls(
            RobotSpec(
                urdf=str(urdf),
                srdf=str(srdf) if srdf else None,
                name=name,
                locked_joints=dict(locked_joints or {}),
                end_effector=end_effector,
            )
        )

    def _build_tree(self, robot: Any) -> None:
        urdf = self.spec.urdf
        joints_by_child, order = _link_order(robot, urdf)
        locked = dict(self.spec.locked_joints)
        _check_joints(robot, locked)
        actuated = _actuated_joints(robot, order[0], locked)
        self.joint_names: tuple[str, ...] = tuple(j.name for j in actuated)
        self.lower, self.upper, self.effort, self.velocity = _joint_limits(actuated, urdf)
        self.tree = _tree(order, joints_by_child, self.joint_names, locked)

    def _load_geometry(self, robot: Any) -> None:
        base = self.urdf_path.parent
        pkg = {k: Path(v) for k, v in self.spec.package_dirs.items()}
        geom: dict[str, LinkGeometry] = {}
        by_name = {lk.name: lk for lk in robot.links}
        for name in self.tree.link_names:
            link = by_name[name]
            pieces: list[trimesh.Trimesh] = []
            sources: list[str] = []
            for col in link.collisions or []:
                g = col.geometry
                tf = np.eye(4) if col.origin is None else np.asarray(col.origin, dtype=np.float64)
                if g.mesh is not None:
                    path = resolve_uri(g.mesh.filename, base_dir=base, package_dirs=pkg)
                    require_file(path, f"link {name}: collision mesh {g.mesh.filename!r}")
                    m = _load_mesh(path)
                    if g.mesh.scale is not None:
                        m.apply_scale(np.asarray(g.mesh.scale, dtype=np.float64))
                    src = str(path)
                elif g.box is not None:
                    m = trimesh.creation.box(extents=np.asarray(g.box.size, dtype=np.float64))
                    src = f"box{tuple(float(s) for s in g.box.size)}"
                elif g.sphere is not None:
                    m = trimesh.creation.icosphere(subdivisions=3, radius=float(g.sphere.radius))
                    src = f"sphere({g.sphere.radius})"
                elif g.cylinder is not None:
                    m = trimesh.creation.cylinder(
                        radius=float(g.cylinder.radius),
                        height=float(g.cylinder.length),
                        sections=48,
                    )
                    src = f"cylinder({g.cylinder.radius}, {g.cylinder.length})"
                else:
                    continue
                m.apply_transform(tf)
                pieces.append(m)
                sources.append(src)
            if pieces:
                geom[name] = LinkGeometry(name, pieces, sources)
        if len(geom) < 2:
            raise RobotModelError("URDF has fewer than two links with collision geometry")
        self.geometry: dict[str, LinkGeometry] = geom

    def rigid_body_of(self, link: str) -> str:
        """The link that carries ``link`` rigidly (up through fixed and locked joints)."""
        tree = self.tree
        i = tree.link_index(link)
        while tree.parent[i] >= 0 and (
            tree.joint_type[i] == FIXED
            or (tree.q_index[i] < 0 and tree.mimic_index[i] < 0)
        ):
            i = int(tree.parent[i])
        return tree.link_names[i]

    def _rigid_contacts(self) -> dict[tuple[str, str], str]:
        """Collision-link pairs not disabled yet whose relative pose is constant and that touch.

        Such a pair is in contact in every configuration, so it would label everything
        "collided" (e.g. the UR5's ``ee_link`` on ``wrist_3_link``). Checked once, at q = 0,
        with the meshes and with their convex hulls (the two label geometries).
        """
        import fcl

        from boundary_learn.geometry.fcl_shapes import fcl_bvh, fcl_convex

        body = {n: self.rigid_body_of(n) for n in self.collision_links}
        cand = [p for p in self.all_pairs if body[p[0]] == body[p[1]]
                and p not in self.disabled_pairs]
        if not cand:
            return {}
        idx = [self.tree.link_index(n) for n in self.collision_links]
        poses = dict(zip(self.collision_links,
                         self.tree.forward(np.zeros((1, self.n_joints)), idx)[0], strict=True))

        def objs(name: str, convex: bool) -> list[Any]:
            t = fcl.Transform(poses[name][:3, :3], poses[name][:3, 3])
            g = self.geometry[name]
            shapes = [fcl_convex(p) for p in g.pieces] if convex else [fcl_bvh(g.mesh)]
            return [fcl.CollisionObject(sh, t) for sh in shapes]

        out: dict[tuple[str, str], str] = {}
        for a, b in cand:
            for convex in (False, True):
                hit = any(fcl.collide(oa, ob, fcl.CollisionRequest(), fcl.CollisionResult()) > 0
                          for oa in objs(a, convex) for ob in objs(b, convex))
                if hit:
                    out[(a, b)] = (
                        f"rigidly attached to {body[a]} (fixed/locked joints only) and in contact "
                        f"({'convex hulls' if convex else 'meshes'}): in collision in every "
                        "configuration; the SRDF does not list the pair"
                    )
                    break
        return out

    def _always_contact_pairs(self, n_samples: int = 24, seed: int = 0
                              ) -> dict[tuple[str, str], str]:
        """Allowed pairs whose meshes are in contact in every one of ``n_samples`` uniform
        configurations (e.g. the Kinova's joint rings, overlapping around the joint axis
        whatever the angle): they would label every configuration "collided".

        Each sample is checked with the convex hulls first (no hull contact ⇒ no mesh contact)
        and the meshes (BVH) only where the hulls touch; a pair leaves at its first free sample.
        """
        import fcl

        from boundary_learn.geometry.fcl_shapes import fcl_bvh, fcl_convex

        alive = [p for p in self.all_pairs if p not in self.disabled_pairs]
        if not alive or self.n_joints == 0:
            return {}
        rng = np.random.default_rng([seed, 1])
        q = self.sample_uniform(rng, n_samples)
        idx = [self.tree.link_index(n) for n in self.collision_links]
        poses = self.tree.forward(q, idx)
        li = {n: i for i, n in enumerate(self.collision_links)}
        hulls: dict[str, list[Any]] = {}
        bvhs: dict[str, Any] = {}

        def touch(a: str, b: str, k: int, mesh: bool) -> bool:
            def objs(n: str) -> list[Any]:
                t = fcl.Transform(poses[k, li[n]][:3, :3], poses[k, li[n]][:3, 3])
                if mesh:
                    if n not in bvhs:
                        bvhs[n] = fcl_bvh(self.geometry[n].mesh)
                    return [fcl.CollisionObject(bvhs[n], t)]
                if n not in hulls:
                    hulls[n] = [fcl_convex(p) for p in self.geometry[n].pieces]
                return [fcl.CollisionObject(sh, t) for sh in hulls[n]]

            return any(fcl.collide(oa, ob, fcl.CollisionRequest(), fcl.CollisionResult()) > 0
                       for oa in objs(a) for ob in objs(b))

        for k in range(n_samples):
            alive = [(a, b) for a, b in alive if touch(a, b, k, False) and touch(a, b, k, True)]
            if not alive:
                return {}
        return {
            p: (f"meshes in contact in every one of {n_samples} random configurations (e.g. "
                "overlapping joint housings): it would label every configuration collided; the "
                "SRDF does not list the pair")
            for p in alive
        }

    def _constant_distance_pairs(
        self, n_samples: int = 24, tol_m: float = 1e-3, seed: int = 0
    ) -> dict[tuple[str, str], str]:
        """Allowed pairs whose (convex-hull) distance is the same, and positive, in every one of
        ``n_samples`` uniform configurations (range < ``tol_m``).

        Such a pair cannot collide (e.g. the UR5's 1-cm ``ee_link`` box sits on the wrist-3 axis,
        2.0 cm from ``wrist_2_link`` whatever q is), but it would be the closest pair in most
        configurations and make every signed-distance label (and the boundary sampler's near
        band) a constant. MoveIt's setup assistant disables these as "Never"; the SRDF does not
        list them.
        """
        import fcl

        from boundary_learn.geometry.fcl_shapes import fcl_bvh, fcl_convex

        cand = [p for p in self.all_pairs if p not in self.disabled_pairs]
        if not cand or self.n_joints == 0:
            return {}
        rng = np.random.default_rng(seed)
        span = self.upper - self.lower
        q = self.lower + rng.random((n_samples, self.n_joints)) * np.where(
            np.isfinite(span), span, 2 * np.pi)
        q = np.where(np.isfinite(self.lower), q, rng.uniform(-np.pi, np.pi, q.shape))
        idx = [self.tree.link_index(n) for n in self.collision_links]
        poses = self.tree.forward(q, idx)
        li = {n: i for i, n in enumerate(self.collision_links)}
        shapes = {n: [fcl_convex(p) for p in self.geometry[n].pieces] for n in self.collision_links}
        dmin = {p: np.inf for p in cand}
        dmax = {p: -np.inf for p in cand}
        req = fcl.DistanceRequest(enable_signed_distance=True)
        for k in range(n_samples):
            objs = {n: [fcl.CollisionObject(sh, fcl.Transform(poses[k, li[n]][:3, :3],
                                                               poses[k, li[n]][:3, 3]))
                        for sh in shapes[n]] for n in self.collision_links}
            for p in cand:
                if p not in dmin:
                    continue
                d = min(fcl.distance(oa, ob, req, fcl.DistanceResult())
                        for oa in objs[p[0]] for ob in objs[p[1]])
                dmin[p] = min(dmin[p], d)
                dmax[p] = max(dmax[p], d)
                if dmax[p] - dmin[p] >= tol_m:
                    del dmin[p]
        # a constant *negative* hull distance: the hulls overlap the same way in every
        # configuration; a pair whose meshes never touch there is just as unable to collide
        overlap = [p for p in dmin if dmin[p] <= 0]
        if overlap:
            bvh = {n: fcl_bvh(self.geometry[n].mesh) for p in overlap for n in p}
            for p in overlap:
                for k in range(n_samples):
                    ta, tb = (poses[k, li[n]] for n in p)
                    oa = fcl.CollisionObject(bvh[p[0]], fcl.Transform(ta[:3, :3], ta[:3, 3]))
                    ob = fcl.CollisionObject(bvh[p[1]], fcl.Transform(tb[:3, :3], tb[:3, 3]))
                    if fcl.collide(oa, ob, fcl.CollisionRequest(), fcl.CollisionResult()) > 0:
                        del dmin[p]
                        break
        out = {
            p: (f"convex hulls overlap by {-1000 * dmin[p]:.1f} mm in every one of "
                f"{n_samples} random configurations while the meshes never touch: the links "
                "cannot approach each other, and the hull distance (the signed-distance labels) "
                "would be a negative constant; the SRDF does not list the pair")
            for p in dmin if dmin[p] <= 0
        }
        return out | {
            p: (f"distance {1000 * dmin[p]:.1f} mm in every one of {n_samples} random "
                "configurations (the links cannot approach each other): never in collision, and "
                "as the closest pair it would make every distance label a constant; the SRDF "
                "does not list the pair")
            for p in dmin if dmin[p] > 0
        }

    def _sampled_pair_checks(
        self, n_samples: int = 24, seed: int = 1, fraction: float = 0.5
    ) -> tuple[dict[tuple[str, str], str], dict[tuple[str, str], str]]:
        """Two checks of the allowed pairs over one set of ``n_samples`` uniform configurations,
        returned as (joint housings, hull-unreliable pairs), pair → why:

        * joint housings: links joined by one joint whose meshes are within 1 mm (or touching)
          in more than ``fraction`` of the samples (MoveIt disables adjacent links as
          "Adjacent"; the Kinova's SRDF leaves ``link_4``–``link_5`` enabled);
        * hull-unreliable: pairs (housings excepted) whose convex hulls overlap while their
          meshes do not touch in more than ``fraction`` of the samples. Their hull distance is
          no distance at all (the Kinova's ``link_4``–``link_5``, before it was found to be a
          housing: hulls 1.8–3.7 cm deep in every sample, meshes in contact in 7 %, so every
          free configuration had a negative signed distance and the boundary sampler's near
          band could never be filled); the convex labeler uses the exact mesh distance for
          these pairs whenever the meshes are apart."""
        import fcl

        from boundary_learn.geometry.fcl_shapes import fcl_bvh, fcl_convex

        pairs = self.allowed_pairs
        if not pairs or self.n_joints == 0:
            return {}, {}
        rng = np.random.default_rng(seed)
        q = self.sample_uniform(rng, n_samples)
        idx = [self.tree.link_index(n) for n in self.collision_links]
        poses = self.tree.forward(q, idx)
        li = {n: i for i, n in enumerate(self.collision_links)}
        hulls = {n: [fcl_convex(p) for p in self.geometry[n].pieces] for n in self.collision_links}
        req = fcl.DistanceRequest(enable_signed_distance=True)
        adjacent = adjacent_pairs(self) & set(pairs)
        bad = {p: 0 for p in pairs}
        near = {p: 0 for p in adjacent}  # adjacent pairs with meshes < 1 mm apart (or touching)
        bvh: dict[str, Any] = {}
        for k in range(n_samples):
            tf = {n: fcl.Transform(poses[k, li[n]][:3, :3], poses[k, li[n]][:3, 3])
                  for n in self.collision_links}
            for a, b in pairs:
                d = min(fcl.distance(fcl.CollisionObject(ha, tf[a]), fcl.CollisionObject(hb, tf[b]),
                                     req, fcl.DistanceResult())
                        for ha in hulls[a] for hb in hulls[b])
                if d > 0:
                    if (a, b) in near and d < 1e-3:
                        near[(a, b)] += 1
                    continue
                for n in (a, b):
                    if n not in bvh:
                        bvh[n] = fcl_bvh(self.geometry[n].mesh)
                ma, mb = fcl.CollisionObject(bvh[a], tf[a]), fcl.CollisionObject(bvh[b], tf[b])
                hit = fcl.collide(ma, mb, fcl.CollisionRequest(), fcl.CollisionResult()) > 0
                bad[(a, b)] += not hit
                if (a, b) in near and (hit or fcl.distance(
                        ma, mb, fcl.DistanceRequest(), fcl.DistanceResult()) < 1e-3):
                    near[(a, b)] += 1
        housings = {
            p: (f"joined by one joint and within 1 mm of each other (or touching) in {c} of "
                f"{n_samples} random configurations: the joint housing, not a collision; the "
                "SRDF does not list the pair")
            for p, c in near.items() if c > fraction * n_samples
        }
        unreliable = {
            p: (f"convex hulls overlap while the meshes are apart in {c} of {n_samples} random "
                "configurations: distances of this pair are measured on the meshes when they "
                "do not touch")
            for p, c in bad.items()
            if c > fraction * n_samples and (p not in housings or not self.spec.auto_disable)
        }
        return housings, unreliable

    def _default_end_effector(self) -> str:
        # The deepest link moved by the last actuated joint, a frame without collision geometry
        # first (a fixed tool/end-effector frame below the last link wins over the link itself:
        # Kinova j2s6s200_end_effector, not j2s6s200_link_6); ties go to the first in tree order.
        last_q = len(self.joint_names) - 1
        moved = np.zeros(self.tree.n_links, dtype=bool)
        for i in range(self.tree.n_links):  # topological order: parents first
            par = int(self.tree.parent[i])
            moved[i] = self.tree.q_index[i] == last_q or (par >= 0 and bool(moved[par]))
        idx = [i for i in range(self.tree.n_links) if moved[i]]
        if not idx:
            return self.tree.link_names[-1]

        def depth(i: int) -> int:
            d = 0
            while self.tree.parent[i] >= 0:
                i = int(self.tree.parent[i])
                d += 1
            return d

        # prefer a pure frame (no collision geometry: a tool/TCP frame) over a body
        frames = [i for i in idx if self.tree.link_names[i] not in self.geometry]
        best = max(frames or idx, key=lambda i: (depth(i), -i))
        return self.tree.link_names[best]

    # ------------------------------------------------------------------ properties
    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def collision_links(self) -> list[str]:
        """Links with collision geometry, in tree order."""
        return list(self.geometry)

    @property
    def all_pairs(self) -> list[tuple[str, str]]:
        links = self.collision_links
        return sorted(pair_key(a, b) for i, a in enumerate(links) for b in links[i + 1 :])

    @property
    def allowed_pairs(self) -> list[tuple[str, str]]:
        """Pairs that self-collision checking uses (SRDF-disabled pairs removed)."""
        return [p for p in self.all_pairs if p not in self.disabled_pairs]

    def with_disabled_pairs(self, pairs: list[DisabledPair]) -> RobotModel:
        """Return this model with ``disabled_pairs`` replaced (e.g. computed by ``pairs``)."""
        import copy

        m = copy.copy(self)
        m.disabled_pairs = {p.key: p.reason for p in pairs}
        return m

    @property
    def pair_set_sha256(self) -> str:
        """SHA-256 of the checked link pairs (:attr:`allowed_pairs` as a sorted JSON list of
        ``[a, b]``): the SRDF / computed-pairs part of the robot's identity, which
        self-collision datasets and models are checked against
        (:mod:`boundary_learn.dataset.identity`)."""
        from boundary_learn.dataset.identity import pair_set_sha256

        return pair_set_sha256(self.allowed_pairs)

    def identity(self) -> dict[str, Any]:
        """What every dataset manifest and model file records about the robot (``allowed_pairs``
        and ``pair_set_sha256``: the checked link pairs, see :attr:`pair_set_sha256`)."""
        return {
            "name": self.name,
            "urdf_sha256": self.urdf_sha256,
            "srdf_sha256": self.srdf_sha256,
            "allowed_pairs": [list(p) for p in self.allowed_pairs],
            "pair_set_sha256": self.pair_set_sha256,
            "joint_names": list(self.joint_names),
            "lower": self.lower.tolist(),
            "upper": self.upper.tolist(),
            "locked_joints": dict(self.spec.locked_joints),
            "units": {"position": "rad (revolute) / m (prismatic)", "distance": "m"},
        }

    # ------------------------------------------------------------------ kinematics
    def check_q(self, q: np.ndarray) -> np.ndarray:
        """Validate shape and finiteness of q; return float64 (B, n)."""
        q = np.asarray(q, dtype=np.float64)
        qb = q[None] if q.ndim == 1 else q
        if qb.ndim != 2 or qb.shape[1] != self.n_joints:
            raise ValueError(
                f"q must have shape (n,) or (B, n) with n={self.n_joints}, got {q.shape}"
            )
        if not np.all(np.isfinite(qb)):
            raise ValueError(f"q has {int((~np.isfinite(qb)).any(axis=1).sum())} non-finite rows")
        return qb

    def fk(self, q: np.ndarray, links: list[str] | None = None) -> np.ndarray:
        """World poses (B, L, 4, 4) of ``links`` (default: collision links) — numpy, float64."""
        names = self.collision_links if links is None else links
        idx = [self.tree.link_index(n) for n in names]
        single = np.asarray(q).ndim == 1
        out = self.tree.forward(self.check_q(q), idx)
        return out[0] if single else out

    @cached_property
    def _pk_chain(self) -> Any:
        import pytorch_kinematics as pk

        buf = io.StringIO()
        logging.getLogger("pytorch_kinematics").setLevel(logging.ERROR)
        with (
            warnings.catch_warnings(),
            contextlib.redirect_stdout(buf),
            contextlib.redirect_stderr(buf),
            _quiet_fd(2),
        ):
            warnings.simplefilter("ignore")
            chain = pk.build_chain_from_urdf(self._urdf_text.encode())
        return chain

    def fk_torch(self, q: torch.Tensor, links: list[str] | None = None) -> torch.Tensor:
        """World poses (B, L, 4, 4) with pytorch-kinematics, in q's dtype and device."""
        import torch

        chain = self._pk_chain.to(dtype=q.dtype, device=q.device)
        names = self.collision_links if links is None else links
        qb = q[None] if q.ndim == 1 else q
        full_names = chain.get_joint_parameter_names()
        cols = []
        jidx = {n: i for i, n in enumerate(self.joint_names)}
        tjn = list(self.tree.joint_names)
        for jn in full_names:
            if jn in jidx:
                cols.append(qb[:, jidx[jn]])
            else:
                li = tjn.index(jn)
                v = float(self.tree.offset[li])
                col = torch.full_like(qb[:, 0], v)
                if self.tree.mimic_index[li] >= 0:
                    col = col + self.tree.mimic_multiplier[li] * qb[:, self.tree.mimic_index[li]]
                cols.append(col)
        th = torch.stack(cols, dim=1)
        tfs = chain.forward_kinematics(th)
        out = torch.stack([tfs[n].get_matrix() for n in names], dim=1)
        return out[0] if q.ndim == 1 else out

    def sample_uniform(self, rng: np.random.Generator, n: int, margin: float = 0.0) -> np.ndarray:
        """(n, dof) configurations uniform in [lower, upper], widened by ``margin``·range."""
        span = self.upper - self.lower
        lo, hi = self.lower - margin * span, self.upper + margin * span
        return lo + rng.random((n, self.n_joints)) * (hi - lo)


def _check_lock(j: Any, value: float, locked: dict[str, float]) -> None:
    """A locked joint must be movable (revolute, continuous or prismatic) and held at a finite
    value inside its URDF limits (continuous joints: any angle); a mimic joint only together
    with its master, at the value the master's gives it (the Panda's two fingers)."""
    if not isinstance(value, int | float) or not np.isfinite(value):
        raise RobotModelError(f"locked joint {j.name}: value must be a finite number (rad or m), "
                              f"got {value!r}")
    if j.type not in ("revolute", "continuous", "prismatic"):
        raise RobotModelError(f"locked joint {j.name} is a {j.type} joint: only revolute, "
                              "continuous and prismatic joints can be locked; remove it from the "
                              "locked joints")
    if j.mimic is not None:
        master = j.mimic.joint
        mult = float(j.mimic.multiplier if j.mimic.multiplier is not None else 1.0)
        off = float(j.mimic.offset if j.mimic.offset is not None else 0.0)
        if master not in locked:
            raise RobotModelError(f"locked joint {j.name} follows {master} (mimic): lock "
                                  f"{master} instead")
        want = mult * float(locked[master]) + off
        if abs(float(value) - want) > 1e-9:
            raise RobotModelError(f"locked joint {j.name} = {value:g} disagrees with its master "
                                  f"{master} = {locked[master]:g} (mimic: {want:g}); lock "
                                  f"{master} only")
    lim = j.limit
    if j.type != "continuous" and lim is not None and lim.lower is not None \
            and lim.upper is not None:
        lo, hi = float(lim.lower), float(lim.upper)
        if not lo - 1e-9 <= float(value) <= hi + 1e-9:
            unit = "m" if j.type == "prismatic" else "rad"
            raise RobotModelError(f"locked joint {j.name} = {value:g} {unit} is outside its "
                                  f"limits [{lo:g}, {hi:g}] {unit}; give a value inside them")


@contextlib.contextmanager
def _quiet_fd(fd: int) -> Any:
    """Silence a C-level file descriptor (pytorch-kinematics' URDF parser prints to fd 2)."""
    import os
    import sys

    try:
        sys.stderr.flush()
        saved = os.dup(fd)
    except OSError:  # no real fd (e.g. captured by a notebook): nothing to silence
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


def _parse_urdf(path: Path) -> Any:
    import yourdfpy

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            urdf = yourdfpy.URDF.load(
                str(path),
                build_scene_graph=False,
                build_collision_scene_graph=False,
                load_meshes=False,
                load_collision_meshes=False,
            )
    except Exception as e:  # yourdfpy raises a variety of parser errors
        raise RobotModelError(f"could not parse URDF {path}: {e}") from None
    return urdf.robot


def _load_mesh(path: Path) -> trimesh.Trimesh:
    """Read a collision mesh (any format trimesh reads: STL, OBJ, DAE, ...), metres as stored.

    A mesh that is not watertight is repaired where that needs no guessing
    (:func:`repair_mesh`); a mesh that stays open is returned as repaired (the collision
    checkers take triangle soups; the signed-distance stage substitutes its convex hull).
    """
    try:
        m = trimesh.load(str(path), force="mesh", process=True)
    except Exception as e:
        raise RobotModelError(f"could not read mesh {path}: {e}") from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise RobotModelError(f"mesh {path} has no triangles")
    if not m.is_watertight:
        m = repair_mesh(m)
    return m


def repair_mesh(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """A repaired copy of ``mesh`` (same surface; units unchanged).

    Steps, in order: merge vertices at the same position whatever their normals or texture
    coordinates (exporters such as COLLADA's split vertices per face normal, which leaves every
    edge open), drop degenerate and duplicate faces, fill holes bounded by one triangle or quad,
    make the winding consistent and the normals point outwards. Non-manifold meshes (an edge
    shared by three or more faces) stay not watertight.
    """
    m = mesh.copy()
    m.merge_vertices(merge_tex=True, merge_norm=True)
    m.update_faces(m.nondegenerate_faces())
    m.update_faces(m.unique_faces())
    m.remove_unreferenced_vertices()
    if not m.is_watertight:
        trimesh.repair.fill_holes(m)
    trimesh.repair.fix_winding(m)
    if m.is_watertight:
        trimesh.repair.fix_inversion(m)
    return m


def _link_order(robot: Any, urdf: str | Path) -> tuple[dict[str, Any], list[str]]:
    """({child link: its joint}, the links depth first from the one root)."""
    links = [lk.name for lk in robot.links]
    joints_by_child = {j.child: j for j in robot.joints}
    roots = [n for n in links if n not in joints_by_child]
    if len(roots) != 1:
        raise RobotModelError(
            f"URDF {urdf} must have exactly one root link, found {roots or 'none'}"
            " (is it a URDF?)"
        )
    children: dict[str, list[str]] = {n: [] for n in links}
    for j in robot.joints:
        if j.parent not in children or j.child not in children:
            raise RobotModelError(f"joint {j.name} connects unknown links")
        children[j.parent].append(j.child)
    order: list[str] = []
    stack = [roots[0]]
    while stack:
        n = stack.pop(0)
        order.append(n)
        stack = children[n] + stack
    return joints_by_child, order


def _check_joints(robot: Any, locked: dict[str, float]) -> None:
    """Refuse locks of joints the URDF lacks or out of their range, and unsupported types."""
    known_joints = {j.name for j in robot.joints}
    unknown = sorted(set(locked) - known_joints)
    if unknown:
        raise RobotModelError(f"locked joints not in the URDF: {', '.join(unknown)}")
    by_name = {j.name: j for j in robot.joints}
    for name, val in locked.items():
        _check_lock(by_name[name], val, locked)
    for j in robot.joints:
        if j.type not in ("revolute", "continuous", "prismatic", "fixed"):
            raise RobotModelError(f"joint {j.name}: type {j.type!r} is not supported")


def _actuated_joints(robot: Any, root: str, locked: dict[str, float]) -> list[Any]:
    """The joints in q, in q order: depth first with each link's child joints in name order —
    the order Pinocchio's URDF reader gives (one order for every back-end; on a serial chain it
    is simply the URDF's). Mimic and locked joints are not in q."""
    child_joints: dict[str, list[Any]] = {lk.name: [] for lk in robot.links}
    for j in robot.joints:
        child_joints[j.parent].append(j)
    actuated: list[Any] = []
    jstack = sorted(child_joints[root], key=lambda jj: jj.name)
    while jstack:
        j = jstack.pop(0)
        if (j.type in ("revolute", "continuous", "prismatic") and j.mimic is None
                and j.name not in locked):
            actuated.append(j)
        jstack = sorted(child_joints[j.child], key=lambda jj: jj.name) + jstack
    return actuated


def _joint_limits(actuated: list[Any], urdf: str | Path
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(lower, upper, effort, velocity) of the joints in q (continuous: ±π; no effort or
    velocity limit: inf), refusing a URDF without movable joints and empty or non-finite
    ranges."""
    lo, hi, eff, vel = [], [], [], []
    for j in actuated:
        lim = j.limit
        if j.type == "continuous" or lim is None or lim.lower is None or lim.upper is None:
            lo.append(-np.pi)
            hi.append(np.pi)
        else:
            lo.append(float(lim.lower))
            hi.append(float(lim.upper))
        eff.append(float(lim.effort) if lim is not None and lim.effort is not None else np.inf)
        vel.append(
            float(lim.velocity) if lim is not None and lim.velocity is not None else np.inf
        )
    if not actuated:
        raise RobotModelError(
            f"URDF {urdf} has no movable joints (revolute, continuous or prismatic "
            "that are neither locked nor mimic): there is no joint space to learn"
        )
    for j, a, b in zip(actuated, lo, hi, strict=True):
        if not (np.isfinite(a) and np.isfinite(b)):
            raise RobotModelError(
                f"URDF {urdf}: joint {j.name} has non-finite limits "
                f"[{a}, {b}]; give finite lower/upper values"
            )
        if not a < b:
            raise RobotModelError(
                f"URDF {urdf}: joint {j.name} has lower limit {a} >= upper limit "
                f"{b} (inverted or empty range); swap them, or make the joint fixed"
            )
    return np.array(lo), np.array(hi), np.array(eff), np.array(vel)


def _tree(order: list[str], joints_by_child: dict[str, Any], joint_names: tuple[str, ...],
          locked: dict[str, float]) -> KinematicTree:
    """The numpy kinematic tree of the links in ``order``: per link its parent, joint type,
    origin, axis, q index (−1: not in q), constant offset (locked joints, mimic offsets) and
    mimic master."""
    qi = {name: i for i, name in enumerate(joint_names)}
    n_l = len(order)
    parent = np.full(n_l, -1, dtype=np.int64)
    jtype = np.zeros(n_l, dtype=np.int64)
    origin = np.tile(np.eye(4), (n_l, 1, 1))
    axis = np.tile(np.array([0.0, 0.0, 1.0]), (n_l, 1))
    q_index = np.full(n_l, -1, dtype=np.int64)
    offset = np.zeros(n_l)
    mimic_index = np.full(n_l, -1, dtype=np.int64)
    mimic_mult = np.zeros(n_l)
    jnames = [""]
    for i, n in enumerate(order[1:], start=1):
        j = joints_by_child[n]
        jnames.append(j.name)
        parent[i] = order.index(j.parent)
        if j.origin is not None:
            origin[i] = np.asarray(j.origin, dtype=np.float64)
        if j.type == "fixed":
            jtype[i] = FIXED
            continue
        jtype[i] = PRISMATIC if j.type == "prismatic" else REVOLUTE
        ax = np.asarray(j.axis if j.axis is not None else [1.0, 0.0, 0.0], dtype=np.float64)
        axis[i] = ax / np.linalg.norm(ax)
        if j.name in qi:
            q_index[i] = qi[j.name]
        elif j.name in locked:
            offset[i] = float(locked[j.name])
        elif j.mimic is not None:
            master = j.mimic.joint
            mult = float(j.mimic.multiplier if j.mimic.multiplier is not None else 1.0)
            off = float(j.mimic.offset if j.mimic.offset is not None else 0.0)
            if master in qi:
                mimic_index[i] = qi[master]
                mimic_mult[i] = mult
                offset[i] = off
            elif master in locked:
                offset[i] = mult * float(locked[master]) + off
            else:
                raise RobotModelError(f"mimic joint {j.name} follows unsupported {master}")
    return KinematicTree(
        link_names=tuple(order),
        parent=parent,
        joint_names=tuple(jnames),
        joint_type=jtype,
        origin=origin,
        axis=axis,
        q_index=q_index,
        offset=offset,
        mimic_index=mimic_index,
        mimic_multiplier=mimic_mult,
    )


def adjacent_pairs(robot: RobotModel) -> set[tuple[str, str]]:
    """Pairs of collision links joined by a joint (through geometry-less links)."""
    tree = robot.tree
    has_geom = set(robot.collision_links)
    out: set[tuple[str, str]] = set()
    for i, name in enumerate(tree.link_names):
        if name not in has_geom:
            continue
        p = int(tree.parent[i])
        while p >= 0 and tree.link_names[p] not in has_geom:
            p = int(tree.parent[p])
        if p >= 0:
            out.add(pair_key(name, tree.link_names[p]))
    return out
