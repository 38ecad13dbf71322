"""JSDF data: exact signed distances from 3-D points to every link, as a function of q.

Γᵢ(q, x) is the signed distance (m, negative inside) from the world point x to the surface of
link body i with the robot at q. Each body is rigid, so Γᵢ(q, x) = sdfᵢ(Tᵢ(q)⁻¹ x) with sdfᵢ the
exact signed distance to its static collision mesh (:class:`~boundary_learn.geometry.MeshSDF`).

Bodies: every collision link, except that links attached by a *locked* joint (the Panda fingers,
fixed closed) are merged into their parent body (the hand); the distance to a merged body is the
minimum over its pieces (exact outside; inside, the depth in the deepest piece).

Meshes: a piece that is not watertight even after :func:`~boundary_learn.robot.model.repair_mesh`
(e.g. a non-manifold COLLADA export) has no inside, so its convex hull stands in for it in the
signed distance, with one warning naming the link and the file (:func:`jsdf_geometry_notes`;
recorded in the dataset manifest). ``JsdfSamplerConfig(unsigned=True)`` keeps every mesh as it
is and labels |d| (m, ≥ 0) instead; its ``inside`` share of points is then drawn uniformly in the
body's bounding box (there is no inside to test).

Query points, per configuration and per body (fractions configurable, recorded):
``inside`` the body; ``near`` the surface (|d| ≤ ``near_band_m``, denser close to it: offsets
along the surface normal with |offset| = band · u², u uniform); ``box`` in the body's bounding box
inflated by ``box_margin_m``; ``far`` uniform in the workspace box. Configurations are uniform in
the joint range widened by ``joint_margin`` (a fraction of the range).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from boundary_learn.dataset.store import DatasetWriter, load_dataset
from boundary_learn.dataset.summary import jsdf_histogram
from boundary_learn.errors import ConfigError
from boundary_learn.geometry import MeshNotWatertightError, MeshSDF, signed_distance_problem
from boundary_learn.robot.model import RobotModel, RobotSpec
from boundary_learn.sampling.backends import check_backend, check_same_robot, map_shards

WORKSPACE_BOX_M = ((-1.0, -1.0, -0.2), (1.0, 1.0, 1.3))


@dataclass(frozen=True)
class JsdfSamplerConfig:
    """What determines a JSDF dataset (copied into its manifest).

    Attributes:
        configs: number of configurations.
        points_per_config: query points per configuration (rows = configs × points).
        seed: master seed; shard i uses ``SeedSequence([seed, i])``.
        configs_per_shard: configurations per shard.
        joint_margin: widen each joint range by this fraction on both sides.
        frac_inside, frac_near, frac_box, frac_far: query-point mix (sums to 1).
        near_band_m: half-width of the near-surface band (m).
        box_margin_m: inflation of each body's bounding box (m).
        workspace_box_m: (low, high) corners of the far-point box (m, world frame).
        unsigned: label the unsigned distance |d| (m) to the meshes as they are, instead of the
            signed distance (open meshes replaced by their convex hull). Recorded in the
            manifest only when True (datasets made before the option are signed).
    """

    configs: int = 5000
    points_per_config: int = 1000
    seed: int = 0
    configs_per_shard: int = 100
    joint_margin: float = 0.05
    frac_inside: float = 0.10
    frac_near: float = 0.45
    frac_box: float = 0.25
    frac_far: float = 0.20
    near_band_m: float = 0.03
    box_margin_m: float = 0.10
    workspace_box_m: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        WORKSPACE_BOX_M
    )
    unsigned: bool = False

    def validate(self) -> None:
        if self.configs <= 0:
            raise ConfigError(f"--configs must be positive, got {self.configs}")
        if self.points_per_config <= 0:
            raise ConfigError(
                f"--points-per-config must be positive, got {self.points_per_config}"
            )
        if self.seed < 0:
            raise ConfigError(f"--seed must be >= 0, got {self.seed}")
        if self.configs_per_shard <= 0:
            raise ConfigError(f"--configs-per-shard must be positive, got {self.configs_per_shard}")
        fr = (self.frac_inside, self.frac_near, self.frac_box, self.frac_far)
        if min(fr) < 0 or abs(sum(fr) - 1.0) > 1e-9:
            raise ConfigError(f"point-mix fractions must be >= 0 and sum to 1, got {fr}")
        if not self.joint_margin >= 0:
            raise ConfigError(f"--joint-margin must be >= 0, got {self.joint_margin}")
        if not (self.near_band_m > 0 and self.box_margin_m >= 0):
            raise ConfigError(
                f"near band must be > 0 and box margin >= 0, got {self.near_band_m} m and "
                f"{self.box_margin_m} m"
            )
        lo, hi = np.asarray(self.workspace_box_m[0]), np.asarray(self.workspace_box_m[1])
        if np.any(hi <= lo):
            raise ConfigError("workspace box: high must exceed low on every axis")

    @property
    def n_shards(self) -> int:
        return -(-self.configs // self.configs_per_shard)

    def estimated_bytes(self, n_joints: int, n_bodies: int) -> int:
        """Size of the finished dataset on disk (rows × row size + shard headers + manifest)."""
        row = 8 * n_joints + 24 + 8 * n_bodies
        return self.configs * self.points_per_config * row + self.n_shards * 300 + 4096

    def shard_configs(self, index: int) -> int:
        return min(self.configs_per_shard, self.configs - index * self.configs_per_shard)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["workspace_box_m"] = [list(c) for c in self.workspace_box_m]
        if not self.unsigned:
            del d["unsigned"]  # the default, as in manifests written before the option
        return d


def jsdf_bodies(robot: RobotModel) -> dict[str, list[str]]:
    """Body name → collision links merged into it (locked-joint children join their parent)."""
    tree = robot.tree
    locked = set(robot.spec.locked_joints)
    bodies: dict[str, list[str]] = {}
    for name in robot.collision_links:
        i = tree.link_index(name)
        owner = name
        while tree.joint_names[i] in locked and tree.parent[i] >= 0:
            i = int(tree.parent[i])
            owner = tree.link_names[i]
        bodies.setdefault(owner, []).append(name)
    missing = [b for b in bodies if b not in robot.geometry]
    if missing:
        raise ConfigError(f"merged bodies without own geometry: {missing}")
    return bodies


@dataclass
class BodyGeometry:
    """One JSDF body in its own frame: SDF pieces, surface samples, bounding box."""

    name: str
    pieces: list[MeshSDF]
    mesh: trimesh.Trimesh
    surface: np.ndarray
    normals: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray
    piece_boxes: list[tuple[np.ndarray, np.ndarray]]

    def sdf(self, p: np.ndarray) -> np.ndarray:
        """Signed distance (m) of body-frame points: min over pieces, each evaluated only where
        it can lower the result (outside a piece's box, its distance is ≥ the box distance)."""
        d = np.asarray(self.pieces[0](p), dtype=np.float64)
        for s, (lo, hi) in zip(self.pieces[1:], self.piece_boxes[1:], strict=True):
            gap = np.maximum(np.maximum(lo - p, p - hi), 0.0)
            lb = np.where(np.all((p >= lo) & (p <= hi), axis=1), -np.inf,
                          np.linalg.norm(gap, axis=1))
            sel = lb < d
            if sel.any():
                d[sel] = np.minimum(d[sel], s(p[sel]))
        return d


def body_pieces(robot: RobotModel) -> dict[str, list[trimesh.Trimesh]]:
    """Body name → its collision pieces in the body frame (merged links re-expressed)."""
    return {owner: [p for _, _, p in items] for owner, items in _body_items(robot).items()}


def _body_items(robot: RobotModel) -> dict[str, list[tuple[str, str, trimesh.Trimesh]]]:
    """Body name → (link, source, piece in the body frame) for every collision piece."""
    out: dict[str, list[tuple[str, str, trimesh.Trimesh]]] = {}
    zero = np.zeros(robot.n_joints)
    for owner, members in jsdf_bodies(robot).items():
        t_owner_inv = np.linalg.inv(robot.fk(zero, [owner])[0])
        out[owner] = [
            (mname, src, piece.copy().apply_transform(t_owner_inv @ robot.fk(zero, [mname])[0]))
            for mname in members
            for piece, src in zip(robot.geometry[mname].pieces, robot.geometry[mname].sources,
                                  strict=True)
        ]
    return out


def _hull_note(link: str, source: str, why: str) -> str:
    return (f"link {link}: collision mesh {source} is not watertight after repair ({why}); "
            "its convex hull is used for the signed distance (JSDF) — pass unsigned=True "
            "(sample jsdf --unsigned) for the unsigned distance to the mesh itself")


def _unsignable(robot: RobotModel, signed: bool
                ) -> dict[str, list[tuple[str, str, trimesh.Trimesh, str | None]]]:
    """Body name → (link, source, piece, why :class:`MeshSDF` cannot sign it or None)."""
    return {
        owner: [(link, src, piece,
                 signed_distance_problem(piece.vertices, piece.faces) if signed else None)
                for link, src, piece in items]
        for owner, items in _body_items(robot).items()
    }


def _short(why: str) -> str:
    return why.removeprefix("mesh is not watertight: ").split(";")[0].split(" (")[0]


def sdf_pieces(robot: RobotModel, *, signed: bool = True
               ) -> tuple[dict[str, list[trimesh.Trimesh]], list[str]]:
    """Body name → the meshes its distance is computed to (body frame), and one note per
    substitution: with ``signed``, a piece :class:`MeshSDF` cannot sign (open or non-manifold
    after repair) is replaced by its convex hull. A piece whose hull has no volume (a flat
    mesh) is a :class:`MeshNotWatertightError` naming the link and the file."""
    out: dict[str, list[trimesh.Trimesh]] = {}
    notes: list[str] = []
    for owner, items in _unsignable(robot, signed).items():
        meshes = []
        for link, src, piece, why in items:
            if why is not None:
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")  # trimesh: 0/0 mass of a flat hull
                        hull = piece.convex_hull
                        flat = not hull.volume > 0.0
                        bad = signed_distance_problem(hull.vertices, hull.faces)
                        if bad is not None and not flat:
                            # qhull on tens of thousands of nearly coincident vertices can
                            # leave slivers (z1 GripperStator: 9 open edges); the hull of the
                            # vertices rounded to 1 µm is closed
                            hull = trimesh.convex.convex_hull(
                                np.unique(np.round(piece.vertices, 6), axis=0))
                            flat = not hull.volume > 0.0
                            bad = signed_distance_problem(hull.vertices, hull.faces)
                except Exception:  # qhull: flat or degenerate point sets
                    flat, bad = True, "qhull failed"
                if flat or bad is not None:
                    what = ("encloses no volume (a flat mesh?)" if flat
                            else f"is not a closed mesh either ({bad})")
                    raise MeshNotWatertightError(
                        f"link {link}: collision mesh {src} is not watertight after repair "
                        f"({_short(why)}) and its convex hull {what}; give the link a closed "
                        "collision mesh, or use the unsigned distance (unsigned=True, sample "
                        "jsdf --unsigned)")
                piece = hull
                notes.append(_hull_note(link, src, _short(why)))
            meshes.append(piece)
        out[owner] = meshes
    return out, notes


def jsdf_geometry_notes(robot: RobotModel, *, signed: bool = True) -> list[str]:
    """The convex-hull substitutions :func:`sdf_pieces` makes, one line each (empty for closed
    meshes); cheap (the hulls are not built)."""
    return [_hull_note(link, src, _short(why))
            for items in _unsignable(robot, signed).values()
            for link, src, _, why in items if why is not None]


_WARNED: set[str] = set()


def _warn_once(notes: list[str]) -> None:
    """One warning line per note, once per process."""
    for n in notes:
        if n not in _WARNED:
            _WARNED.add(n)
            warnings.warn(n, stacklevel=3)


def body_geometry(robot: RobotModel, n_threads: int = 1, n_surface: int = 20_000, *,
                  signed: bool = True, warn: bool = True) -> list[BodyGeometry]:
    """Geometry of every JSDF body, in the body frame (pieces of merged links re-expressed).

    ``signed=False``: unsigned distances (m, ≥ 0) to the meshes as they are. ``warn``: one
    warning line per convex-hull substitution (once per process; see :func:`sdf_pieces`).
    """
    out = []
    members = jsdf_bodies(robot)
    pieces, notes = sdf_pieces(robot, signed=signed)
    if warn:
        _warn_once(notes)
    for owner, meshes in pieces.items():
        merged = trimesh.util.concatenate(meshes) if len(meshes) > 1 else meshes[0]
        assert isinstance(merged, trimesh.Trimesh)
        rng = np.random.default_rng(0)
        pts, fidx = trimesh.sample.sample_surface(merged, n_surface, seed=rng)
        try:
            sdfs = [MeshSDF.from_trimesh(m, signed=signed, n_threads=n_threads) for m in meshes]
        except ValueError as e:  # MeshNotWatertightError, degenerate (e.g. flat) pieces
            srcs = [src for n in members[owner] for src in robot.geometry[n].sources]
            raise MeshNotWatertightError(
                f"JSDF body {owner} (collision geometry {', '.join(srcs)}): "
                + str(e).split(" Pass signed=False")[0]
                + " Repair the mesh file or give the link a closed collision mesh, or use the "
                "unsigned distance (unsigned=True, sample jsdf --unsigned)."
            ) from None
        out.append(BodyGeometry(
            name=owner,
            pieces=sdfs,
            mesh=merged,
            surface=np.asarray(pts),
            normals=np.asarray(merged.face_normals[fidx]),
            box_lo=merged.bounds[0].copy(),
            box_hi=merged.bounds[1].copy(),
            piece_boxes=[(m.bounds[0].copy(), m.bounds[1].copy()) for m in meshes],
        ))
    return out


@dataclass
class _Ctx:
    robot: RobotModel
    cfg: JsdfSamplerConfig
    bodies: list[BodyGeometry]
    body_idx: list[int]


def _init(spec: RobotSpec, cfg: JsdfSamplerConfig,
          expected_robot: dict[str, Any] | None = None) -> _Ctx:
    robot = RobotModel(spec)
    check_same_robot(robot, expected_robot)
    bodies = body_geometry(robot, signed=not cfg.unsigned, warn=False)
    return _Ctx(robot, cfg, bodies, [robot.tree.link_index(b.name) for b in bodies])


def _split(n: int, fracs: tuple[float, ...]) -> list[int]:
    counts = [int(np.floor(n * f)) for f in fracs]
    counts[1] += n - sum(counts)  # remainder to the near band
    return counts


def _local_points(cfg: JsdfSamplerConfig, b: BodyGeometry, n_in: int, n_near: int, n_box: int,
                  rng: np.random.Generator) -> np.ndarray:
    """(n_in + n_near + n_box, 3) points in the body frame: inside, near-surface, box."""
    parts = []
    if n_in and not b.pieces[0].signed:  # unsigned: no inside to test, uniform in the box
        parts.append(rng.uniform(b.box_lo, b.box_hi, size=(n_in, 3)))
    elif n_in:
        got: list[np.ndarray] = []
        have = 0
        while have < n_in:
            cand = rng.uniform(b.box_lo, b.box_hi, size=(max(256, 3 * (n_in - have)), 3))
            inside = cand[b.sdf(cand) < 0]
            got.append(inside)
            have += len(inside)
        parts.append(np.concatenate(got)[:n_in])
    if n_near:
        k = rng.integers(0, len(b.surface), size=n_near)
        mag = cfg.near_band_m * rng.random(n_near) ** 2
        sign = np.where(rng.random(n_near) < 0.5, -1.0, 1.0)
        parts.append(b.surface[k] + (sign * mag)[:, None] * b.normals[k])
    if n_box:
        m = cfg.box_margin_m
        parts.append(rng.uniform(b.box_lo - m, b.box_hi + m, size=(n_box, 3)))
    return np.concatenate(parts) if parts else np.empty((0, 3))


def generate_jsdf_shard(ctx: _Ctx, index: int) -> dict[str, np.ndarray]:
    """Rows of shard ``index``: every configuration's points and their distances to all bodies."""
    cfg, robot = ctx.cfg, ctx.robot
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, index]))
    n_c = cfg.shard_configs(index)
    q = robot.sample_uniform(rng, n_c, margin=cfg.joint_margin)
    tfs = robot.tree.forward(q, ctx.body_idx)  # (C, L, 4, 4)
    n_b = len(ctx.bodies)
    ppc = cfg.points_per_config
    per_body = [ppc // n_b + (1 if i < ppc % n_b else 0) for i in range(n_b)]
    pts = np.empty((n_c, ppc, 3))
    lo, hi = cfg.workspace_box_m
    start = 0
    for i, b in enumerate(ctx.bodies):
        n_in, n_near, n_box, n_far = _split(
            per_body[i], (cfg.frac_inside, cfg.frac_near, cfg.frac_box, cfg.frac_far)
        )
        k_loc = n_in + n_near + n_box
        loc = _local_points(cfg, b, n_c * n_in, n_c * n_near, n_c * n_box, rng)
        # Regroup so each configuration gets its share of every kind, then pose in the world.
        groups = np.split(loc, [n_c * n_in, n_c * (n_in + n_near)])
        loc_c = np.concatenate(
            [g.reshape(n_c, -1, 3) for g, k in zip(groups, (n_in, n_near, n_box), strict=True)
             if k], axis=1
        ) if k_loc else np.empty((n_c, 0, 3))
        r, t = tfs[:, i, :3, :3], tfs[:, i, :3, 3]
        pts[:, start : start + k_loc] = np.einsum("cij,cpj->cpi", r, loc_c) + t[:, None, :]
        pts[:, start + k_loc : start + per_body[i]] = rng.uniform(lo, hi, size=(n_c, n_far, 3))
        start += per_body[i]
    dist = np.empty((n_c, ppc, n_b))
    for i, b in enumerate(ctx.bodies):
        r, t = tfs[:, i, :3, :3], tfs[:, i, :3, 3]
        local = np.einsum("cki,cpk->cpi", r, pts - t[:, None, :])
        dist[:, :, i] = b.sdf(local.reshape(-1, 3)).reshape(n_c, -1)
    rows = n_c * ppc
    return {
        "q": np.repeat(q, ppc, axis=0),
        "points": pts.reshape(rows, 3),
        "distances": dist.reshape(rows, n_b),
    }


def jsdf_fields(robot: RobotModel, n_bodies: int, *, signed: bool = True
                ) -> list[dict[str, Any]]:
    return [
        {"name": "q", "dtype": "<f8", "shape": [robot.n_joints], "unit": "rad"},
        {"name": "points", "dtype": "<f8", "shape": [3], "unit": "m (world frame)"},
        {"name": "distances", "dtype": "<f8", "shape": [n_bodies],
         "unit": "m (signed, negative inside)" if signed else "m (unsigned, >= 0)"},
    ]




def sample_jsdf(
    robot: RobotModel,
    cfg: JsdfSamplerConfig,
    out: str | Path,
    *,
    workers: int = 1,
    on_shard: Callable[[int, int], None] | None = None,
    backend: str = "local",
    ray_address: str | None = None,
) -> dict[str, Any]:
    """Generate (or resume) a JSDF dataset in ``out``; return the summary.

    ``backend``/``ray_address``: where the shards are computed (see
    :func:`~boundary_learn.sampling.backends.map_shards`); the bytes do not depend on it.
    """
    cfg.validate()
    check_backend(backend, ray_address)  # before the directory is made
    bodies = list(jsdf_bodies(robot))
    notes = jsdf_geometry_notes(robot, signed=not cfg.unsigned)
    _warn_once(notes)
    writer = DatasetWriter(
        Path(out),
        kind="jsdf",
        robot=robot.identity(),
        config={"sampler": cfg.to_dict(), "bodies": jsdf_bodies(robot)},
        fields=jsdf_fields(robot, len(bodies), signed=not cfg.unsigned),
        n_shards=cfg.n_shards,
    )
    writer.manifest["link_names"] = bodies
    if notes:
        writer.manifest["geometry_notes"] = notes
    total = cfg.configs * cfg.points_per_config
    done = sum(s["rows"] for s in writer.manifest["shards"])
    if on_shard:
        on_shard(done, total)
    t0 = time.perf_counter()
    new = 0
    for index, cols in map_shards(generate_jsdf_shard, writer.pending(), init=_init,
                                  init_args=(robot.spec, cfg, robot.identity()),
                                  workers=workers,
                                  backend=backend, address=ray_address):
        writer.write_shard(index, cols)
        new += len(cols["q"])
        done += len(cols["q"])
        if on_shard:
            on_shard(done, total)
    elapsed = time.perf_counter() - t0
    ds = load_dataset(out, allow_incomplete=True, verify=False)
    hist = jsdf_histogram(np.asarray(ds.distances), bodies)
    counts = {"rows": len(ds), "configs": cfg.configs, "links": len(bodies),
              "distance_histogram_per_link": hist}
    writer.finish(counts)
    return {
        **counts, "out": str(out), "new_rows": new, "seconds": elapsed,
        "rows_per_second": new / elapsed if new and elapsed > 0 else None,
        "distances_per_second": new * len(bodies) / elapsed if new and elapsed > 0 else None,
        "backend": backend,
    }
