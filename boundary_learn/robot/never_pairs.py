r"""Proofs that an allowed link pair cannot collide anywhere in the joint range.

Some checked (SRDF-allowed) pairs never come into contact within the robot's joint limits — the
Franka Panda's two fingers and ``panda_link5`` (fingers locked) come no closer than a few
millimetres whatever joints 6 and 7 do. A learned self-collision boundary gains nothing from them
(they are never the closest pair in contact). Sampling cannot show that a pair never collides;
this module *proves* it, for pairs moved relative to each other by few joints, by branch and
bound over the joint box with a Lipschitz bound on the pair's distance.

**Which joints.** Let *c* be the nearest common ancestor link of the pair (a, b) in the
kinematic tree. Only the joints on the tree paths c → a and c → b change the relative pose of a
and b; joints above c move both links rigidly together, and joints on other branches move
neither. Of those path joints, fixed joints and locked joints have constant values and do not
count; a mimic joint counts through the actuated coordinate it follows (value
θ_j = m_j·q_{s(j)} + offset). The pair's *coordinates* are the distinct actuated coordinates
q_i that drive some path joint; the proof grids their box [lower_i, upper_i]
(``robot.lower`` / ``robot.upper``: the URDF limits, [−π, π] for a continuous joint — every pose
of it). Every other coordinate is held at an arbitrary value: it does not change the distance.

**The bound.** Write d(q) for the pair's distance (metres) and take a cell of the box with
centre c and half-widths h_i/2. Go from c to any q in the cell one *tree joint* at a time,
on each side of the path from the common ancestor outwards (proximal joints first). While path
joint j turns by Δθ_j, only the points of the link on its side (the *moving* link: the one
farther from the common ancestor along the path through j) move, each on a circle about
joint j's axis, so each point moves by at most r_j·|Δθ_j| with

    r_j = max over the vertices v of the moving link of  dist(v, axis_j)      (revolute)
    r_j = 1                                                                   (prismatic, m/m)

— the maximum over the link's (convex hull) vertices is the maximum over the link's mesh and
its convex hull, a distance to a line being convex. The joints on the same side that are closer
to the common ancestor have already moved when joint j turns, but they carry axis j and the
moving link rigidly together, so the distance of the link from axis j does not change; the
joints farther out are still at their values at the centre. So r_j is the distance measured
*at the centre configuration* c: one forward-kinematics evaluation per cell, no supremum over
the cell. Moving every point of one of two sets by at most δ changes the distance between the
sets by at most δ, hence

    |d(q) − d(c)| ≤ Σ_j r_j(c)·|Δθ_j| = Σ_j r_j(c)·|m_j|·|Δq_{s(j)}| ≤ Σ_i L_i(c)·h_i/2,
    L_i(c) = Σ_{j : s(j) = i} |m_j|·r_j(c)          (m per rad, or m per m),

and the cell's lower bound is  d(q) ≥ d(c) − ε − Σ_i L_i(c)·h_i/2  for every q in the cell, where
ε (``distance_tolerance_m``, default 10 µm) covers the distance solver's tolerance. When
every cell of a partition of the box has a lower bound above ``clearance_m`` (default 0), the
pair is **proved** never closer than that (and so never in collision) anywhere in the joint
range; the proof's ``bound_m`` is the smallest cell bound. A uniform grid of cell centres with
spacing h_i is this argument with equal cells (every q is within h_i/2 of a node per joint).

**Branch and bound.** The box starts as ``initial_cells`` cells per coordinate; a cell whose
bound is not above the clearance is halved along every coordinate, until every cell is proven
(``never``), a centre is found at a distance ≤ the clearance (``reaches``: the pair does come
that close, a witness configuration is kept; ≤ 0 means it collides), or ``max_evaluations``
distance evaluations are spent (``undecided``). Pairs with more than ``max_joints``
coordinates are not tried (``skipped``).

**Distance.** d(c) is the project's labeler distance (:class:`SelfCollisionLabeler`, convex
mode): the exact distance of the links' convex hulls (GJK) where they are apart, else — where
the hulls touch but the meshes do not — the exact distance of the meshes (≤ 0: the meshes
intersect, and the cell is not proven). Where it is positive it is at most the mesh distance,
and the argument applies to the hulls and to the meshes alike (point sets of the same link,
their farthest points from an axis among the same vertices): a hull distance h at c gives hulls
at least h − δ apart in the cell, a mesh distance m at c meshes at least m − δ apart. So
``bound_m`` bounds the pair's **mesh** distance from below everywhere in the range (and the
hull distance too where the hulls were apart at every centre, always on convex-ish links like
the Panda's): the pair's mesh collision label — the reference label — is "free" everywhere,
and so is the sign of every convex-mode distance label. Collision geometry is as the model
reads it (URDF spheres and cylinders as tessellations); a proof is about that geometry.

Use :func:`never_colliding_pairs` (cached on disk) and :func:`possibly_colliding_pairs` (the
allowed pairs minus the proven ones: the pairs a pairwise boundary model needs).
``robot.allowed_pairs`` and the pair-set hash are not changed by any of this.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from boundary_learn.robot.kinematics import FIXED, PRISMATIC
from boundary_learn.robot.model import RobotModel
from boundary_learn.robot.srdf import pair_key

Status = Literal["never", "reaches", "undecided", "skipped"]


@dataclass(frozen=True)
class PathJoint:
    """A tree joint on the path between the two links of a pair that changes their relative pose.

    Attributes:
        link: tree index of the joint's child link (the joint is ``tree.joint_names[link]``).
        name: URDF joint name.
        coordinate: index into q of the actuated coordinate driving it (itself, or the joint a
            mimic joint follows).
        multiplier: θ_joint = multiplier·q[coordinate] + offset (1 unless mimic).
        prismatic: prismatic (else revolute / continuous).
        moves: the link of the pair this joint moves relative to the other one.
    """

    link: int
    name: str
    coordinate: int
    multiplier: float
    prismatic: bool
    moves: str


@dataclass(frozen=True)
class NeverPairProof:
    """A proof that a pair of links is never closer than ``bound_m`` in the joint range.

    Attributes:
        pair: the link pair (sorted).
        joints: the actuated joints (q names) that move one link relative to the other — the
            gridded coordinates; every other joint does not change the pair's distance.
        lower, upper: the box proven (the joints' limits; rad or m).
        initial_grid: cells per joint of the starting grid.
        cells: cells of the final partition (each one proven).
        evaluations: distance evaluations (cell centres) in all.
        finest_cell: smallest cell width per joint (rad or m).
        min_grid_distance_m: smallest distance at any cell centre (m).
        lipschitz: per joint, the largest L_i(c) over the proof's cells (m per joint unit).
        units: per joint, its unit (``rad`` or ``m``).
        bound_m: the proven lower bound of the pair's distance over the whole box (m).
        clearance_m: the clearance proven (bound_m > clearance_m).
        seconds: time taken.
    """

    pair: tuple[str, str]
    joints: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    initial_grid: tuple[int, ...]
    cells: int
    evaluations: int
    finest_cell: tuple[float, ...]
    min_grid_distance_m: float
    lipschitz: tuple[float, ...]
    units: tuple[str, ...]
    bound_m: float
    clearance_m: float
    seconds: float

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["pair"] = list(self.pair)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> NeverPairProof:
        kw: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(**kw)

    def line(self) -> str:
        """One line for a report."""
        lips = ", ".join(f"{x:.3f} m/{u}" for x, u in zip(self.lipschitz, self.units,
                                                         strict=True)) or "—"
        return (f"{self.pair[0]} — {self.pair[1]}: never closer than {1000 * self.bound_m:.2f} mm "
                f"over {', '.join(self.joints) or 'no joint (rigid)'} (min grid distance "
                f"{1000 * self.min_grid_distance_m:.2f} mm, {self.cells} cells, "
                f"{self.evaluations} evaluations, Lipschitz {lips})")


@dataclass(frozen=True)
class PairVerdict:
    """What :func:`prove_pair` found for one pair.

    Attributes:
        pair: the link pair.
        status: ``never`` (proved: ``proof``), ``reaches`` (a configuration in range with
            distance ≤ the clearance: ``witness_q``, ``witness_distance_m``; ≤ 0 = collision),
            ``undecided`` (evaluation budget spent) or ``skipped`` (more joints than
            ``max_joints``).
        joints: the actuated joints that move one link relative to the other.
        proof: the proof, when ``status == "never"``.
        witness_q: full configuration (q order) of the witness, when ``reaches``.
        witness_distance_m: the pair's distance there.
        evaluations: distance evaluations spent.
        seconds: time taken.
    """

    pair: tuple[str, str]
    status: Status
    joints: tuple[str, ...]
    proof: NeverPairProof | None = None
    witness_q: tuple[float, ...] | None = None
    witness_distance_m: float | None = None
    evaluations: int = 0
    seconds: float = 0.0


# ----------------------------------------------------------------------------- kinematic path
def _ancestors(robot: RobotModel, link: int) -> list[int]:
    """``link`` and its ancestors up to the root, in that order."""
    out = [link]
    while robot.tree.parent[out[-1]] >= 0:
        out.append(int(robot.tree.parent[out[-1]]))
    return out


def path_joints(robot: RobotModel, a: str, b: str) -> list[PathJoint]:
    """The joints on the tree path between links ``a`` and ``b`` whose values vary with q
    (actuated, or mimic of an actuated joint), each side ordered from the common ancestor
    outwards (side ``a`` first)."""
    tree = robot.tree
    ia, ib = tree.link_index(a), tree.link_index(b)
    up_a, up_b = _ancestors(robot, ia), _ancestors(robot, ib)
    common = set(up_a) & set(up_b)
    out: list[PathJoint] = []
    for name, up in ((a, up_a), (b, up_b)):
        side = [i for i in up if i not in common]  # the link itself … the child of the ancestor
        for i in reversed(side):
            if tree.joint_type[i] == FIXED:
                continue
            if tree.q_index[i] >= 0:
                coord, mult = int(tree.q_index[i]), 1.0
            elif tree.mimic_index[i] >= 0:
                coord, mult = int(tree.mimic_index[i]), float(tree.mimic_multiplier[i])
            else:  # locked
                continue
            if mult == 0.0:
                continue
            out.append(PathJoint(link=i, name=tree.joint_names[i], coordinate=coord,
                                 multiplier=mult, prismatic=bool(tree.joint_type[i] == PRISMATIC),
                                 moves=name))
    return out


def _unit(robot: RobotModel, coordinate: int) -> str:
    """``m`` for a prismatic actuated joint, else ``rad``."""
    i = int(np.flatnonzero(robot.tree.q_index == coordinate)[0])
    return "m" if robot.tree.joint_type[i] == PRISMATIC else "rad"


def pair_coordinates(robot: RobotModel, a: str, b: str) -> tuple[int, ...]:
    """Sorted indices into q of the actuated joints that move ``a`` relative to ``b``."""
    return tuple(sorted({j.coordinate for j in path_joints(robot, a, b)}))


# ----------------------------------------------------------------------------- the bound
class PairDistanceBound:
    """The pair's distance at cell centres and the cell lower bounds of the module docstring.

    Args:
        robot: the robot.
        pair: two collision links.
        labeler: a convex :class:`SelfCollisionLabeler` whose ``pairs`` include ``pair``
            (default: one built for it).

    Attributes:
        joints: the path joints (:func:`path_joints`).
        coords: the pair's coordinates (indices into q), sorted.
        lower, upper: their limits (the box).
    """

    def __init__(self, robot: RobotModel, pair: tuple[str, str], labeler: Any = None) -> None:
        from boundary_learn.robot.pairs import default_configuration
        from boundary_learn.sampling.labeler import SelfCollisionLabeler

        key = pair_key(*pair)
        if labeler is None or key not in labeler.pairs:
            labeler = SelfCollisionLabeler(robot, "convex", pairs=[key])
        self.robot = robot
        self.pair = key
        self.labeler = labeler
        self.pair_index = labeler.pairs.index(key)
        self.joints = path_joints(robot, *key)
        self.coords = tuple(sorted({j.coordinate for j in self.joints}))
        self.lower = robot.lower[list(self.coords)].astype(np.float64)
        self.upper = robot.upper[list(self.coords)].astype(np.float64)
        self.base_q = default_configuration(robot)
        tree = robot.tree
        self._col = {c: k for k, c in enumerate(self.coords)}
        # vertices of each link of the pair (its convex hull's, link frame): the farthest point
        # of the mesh or the hull from an axis is one of them
        self._verts: dict[str, np.ndarray] = {}
        for n in key:
            g = robot.geometry[n]
            try:
                v = np.asarray(g.mesh.convex_hull.vertices, dtype=np.float64)
            except Exception:  # degenerate (flat) geometry: every vertex
                v = np.asarray(g.mesh.vertices, dtype=np.float64)
            self._verts[n] = v
        self._link_idx = sorted({j.link for j in self.joints} | {tree.link_index(n) for n in key})
        self._pos = {li: k for k, li in enumerate(self._link_idx)}

    def full_q(self, x: np.ndarray) -> np.ndarray:
        """(B, n) configurations with the pair's coordinates set to ``x`` (B, k), the others at
        the default configuration (they do not change the pair's distance)."""
        x = np.asarray(x, dtype=np.float64)
        if not self.coords:  # no moving joint between the links: one configuration per row
            rows = x.shape[0] if x.ndim == 2 else 1
            return np.repeat(self.base_q[None], rows, axis=0)
        x = x.reshape(-1, len(self.coords))
        q = np.repeat(self.base_q[None], len(x), axis=0)
        q[:, list(self.coords)] = x
        return q

    def distance(self, q: np.ndarray) -> np.ndarray:
        """(B,) the pair's labeler distance (m) at full configurations ``q``."""
        return np.asarray(self.labeler.pair_distance(q, self.pair_index))

    def lipschitz(self, q: np.ndarray) -> np.ndarray:
        """(B, k) L_i at each configuration: Σ over the path joints driven by coordinate i of
        |multiplier| · (largest distance of the moving link's vertices from the joint's axis;
        1 for a prismatic joint)."""
        tree = self.robot.tree
        q = self.robot.check_q(q)
        out = np.zeros((len(q), len(self.coords)))
        world = tree.forward(q, self._link_idx)  # (B, n, 4, 4)
        for j in self.joints:
            col = self._col[j.coordinate]
            if j.prismatic:
                out[:, col] += abs(j.multiplier)
                continue
            wj = world[:, self._pos[j.link]]
            o = wj[:, :3, 3]
            u = wj[:, :3, :3] @ tree.axis[j.link]  # the axis is fixed by its own rotation
            wm = world[:, self._pos[tree.link_index(j.moves)]]
            v = self._verts[j.moves]
            pts = np.einsum("bij,vj->bvi", wm[:, :3, :3], v) + wm[:, None, :3, 3]
            rel = pts - o[:, None]
            along = np.einsum("bvi,bi->bv", rel, u)
            perp = rel - along[..., None] * u[:, None]
            out[:, col] += abs(j.multiplier) * np.sqrt((perp ** 2).sum(-1)).max(axis=1)
        return out

    def cells(self, centres: np.ndarray, half: np.ndarray, distance_tolerance_m: float = 0.0
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For cells ``centre ± half`` (B, k) of the pair's coordinates: (distance at the
        centre, L (B, k), lower bound d − tolerance − Σ_i L_i·half_i) — every configuration of
        the cell has its (mesh) distance at least the lower bound when that is positive."""
        q = self.full_q(centres)
        d = self.distance(q)
        lip = self.lipschitz(q)
        lb = d - distance_tolerance_m - (lip * np.asarray(half).reshape(lip.shape)).sum(axis=1)
        return d, lip, lb


def _initial_grid(lo: np.ndarray, hi: np.ndarray, initial_cells: int
                  ) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The branch and bound's first cells: ``initial_cells`` per coordinate of the box
    [lo, hi] (one cell without coordinates) — (cells per axis, cell widths, centres (m, k),
    half-widths (m, k), the 2^k child offsets in half-widths)."""
    k = len(lo)
    n0 = max(1, int(initial_cells)) if k else 1
    width0 = (hi - lo) / n0
    axes = [lo[i] + (np.arange(n0) + 0.5) * width0[i] for i in range(k)]
    centres = (np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, k) if k
               else np.zeros((1, 0)))
    half = np.repeat((0.5 * width0)[None], len(centres), axis=0)
    children = np.array(np.meshgrid(*([[-0.5, 0.5]] * k), indexing="ij")).reshape(k, -1).T \
        if k else np.zeros((1, 0))
    return n0, width0, centres, half, children


def prove_pair(
    robot: RobotModel,
    pair: tuple[str, str],
    *,
    max_joints: int = 2,
    clearance_m: float = 0.0,
    initial_cells: int = 16,
    max_evaluations: int = 50_000,
    tighten: float = 0.5,
    distance_tolerance_m: float = 1e-5,
    labeler: Any = None,
    batch: int = 4096,
) -> PairVerdict:
    """Try to prove that ``pair`` is never within ``clearance_m`` (never in collision, with the
    default 0) anywhere in the joint range (the module docstring has the math).

    Args:
        robot: the robot.
        pair: two collision links (any pair of links with geometry, allowed or not).
        max_joints: pairs moved by more actuated joints are ``skipped`` (the cost is
            ``initial_cells ** k`` evaluations at least).
        clearance_m: the distance to prove (m); a proof means the distance stays above it.
        initial_cells: cells per joint of the starting grid.
        max_evaluations: distance evaluations before giving up (``undecided``; ~35 µs each
            on the Panda).
        tighten: a proven cell is split further while its bound is below
            ``clearance_m + tighten · (smallest centre distance − clearance_m)`` (0: stop at
            the first proof, however thin), as long as ``max_evaluations`` allows.
        distance_tolerance_m: subtracted from every distance evaluated (solver tolerance).
        labeler: a convex :class:`SelfCollisionLabeler` whose ``pairs`` include ``pair``
            (default: one built for it).
        batch: cell centres evaluated at a time.
    """
    t0 = time.perf_counter()
    key = pair_key(*pair)
    coords = pair_coordinates(robot, *key)
    names = tuple(robot.joint_names[c] for c in coords)
    if len(coords) > max_joints:
        return PairVerdict(key, "skipped", names, seconds=time.perf_counter() - t0)
    pb = PairDistanceBound(robot, key, labeler)
    k = len(coords)
    lo, hi = pb.lower, pb.upper
    n0, width0, centres, half, children = _initial_grid(lo, hi, initial_cells)
    evaluations, cells, bound, dmin = 0, 0, np.inf, np.inf
    lips = np.zeros(k)
    finest = width0.copy()

    def accept(lb: np.ndarray, lip: np.ndarray, h: np.ndarray) -> None:
        nonlocal cells, bound, lips, finest
        if len(lb):
            cells += len(lb)
            bound = min(bound, float(lb.min()))
            lips = np.maximum(lips, lip.max(axis=0))
            finest = np.minimum(finest, 2 * h.min(axis=0))

    # the cells split last round only to tighten the bound (already proven): their bounds
    parents: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    parents_proven = True
    while len(centres):
        if evaluations + len(centres) > max_evaluations:
            if not parents_proven:
                return PairVerdict(key, "undecided", names, evaluations=evaluations,
                                   seconds=time.perf_counter() - t0)
            for lb, lip, h in parents:  # proven, if not as tightly as asked
                accept(lb, lip, h)
            break
        next_c, next_h = [], []
        parents, parents_proven = [], True
        for s in range(0, len(centres), batch):
            c, h = centres[s:s + batch], half[s:s + batch]
            d, lip, lb = pb.cells(c, h, distance_tolerance_m)
            evaluations += len(c)
            dmin = min(dmin, float(d.min()))
            hit = np.flatnonzero(d <= clearance_m)
            if hit.size:
                w = int(hit[np.argmin(d[hit])])
                return PairVerdict(key, "reaches", names,
                                   witness_q=tuple(pb.full_q(c[w])[0].tolist()),
                                   witness_distance_m=float(d[w]), evaluations=evaluations,
                                   seconds=time.perf_counter() - t0)
            proven = lb > clearance_m
            ok = proven & (lb >= clearance_m + tighten * (dmin - clearance_m))
            accept(lb[ok], lip[ok], h[ok])
            split = np.flatnonzero(~ok)
            if split.size:
                hs = h[split]
                if k == 0 or np.any(hs < 1e-12):  # nothing left to split
                    return PairVerdict(key, "undecided", names, evaluations=evaluations,
                                       seconds=time.perf_counter() - t0)
                parents.append((lb[split], lip[split], hs))
                parents_proven = parents_proven and bool(proven[split].all())
                # 2^k children per cell: centres c ± h/2 per coordinate, half-widths h/2
                next_c.append((c[split][:, None, :] + children[None] * hs[:, None, :])
                              .reshape(-1, k))
                next_h.append(np.repeat(0.5 * hs, len(children), axis=0))
        centres = np.concatenate(next_c) if next_c else np.zeros((0, k))
        half = np.concatenate(next_h) if next_h else np.zeros((0, k))
    seconds = time.perf_counter() - t0
    proof = NeverPairProof(
        pair=key, joints=names, lower=tuple(lo.tolist()), upper=tuple(hi.tolist()),
        initial_grid=(n0,) * k, cells=cells, evaluations=evaluations,
        finest_cell=tuple(finest.tolist()), min_grid_distance_m=dmin,
        lipschitz=tuple(lips.tolist()),
        units=tuple(_unit(robot, c) for c in coords),
        bound_m=bound, clearance_m=float(clearance_m),
        seconds=seconds)
    return PairVerdict(key, "never", names, proof=proof, evaluations=evaluations,
                       seconds=seconds)


def prove_pairs(
    robot: RobotModel,
    pairs: Sequence[tuple[str, str]] | None = None,
    *,
    max_joints: int = 2,
    clearance_m: float = 0.0,
    **kw: Any,
) -> list[PairVerdict]:
    """:func:`prove_pair` for each of ``pairs`` (default: ``robot.allowed_pairs``), one labeler
    shared; the verdict of every pair, in the order given."""
    from boundary_learn.sampling.labeler import SelfCollisionLabeler

    keys = [pair_key(*p) for p in (robot.allowed_pairs if pairs is None else pairs)]
    todo = [p for p in keys if len(pair_coordinates(robot, *p)) <= max_joints]
    lab = SelfCollisionLabeler(robot, "convex", pairs=todo) if todo else None
    return [prove_pair(robot, p, max_joints=max_joints, clearance_m=clearance_m, labeler=lab,
                       **kw) for p in keys]


def prove_never_colliding(
    robot: RobotModel,
    pairs: Sequence[tuple[str, str]] | None = None,
    *,
    max_joints: int = 2,
    clearance_m: float = 0.0,
    **kw: Any,
) -> list[NeverPairProof]:
    """Proofs for the pairs of ``pairs`` (default: ``robot.allowed_pairs``) that are proven
    never closer than ``clearance_m`` in the joint range (at most ``max_joints`` joints
    between the links; keyword arguments of :func:`prove_pair`). Not cached: see
    :func:`never_colliding_pairs`."""
    return [v.proof for v in prove_pairs(robot, pairs, max_joints=max_joints,
                                         clearance_m=clearance_m, **kw)
            if v.proof is not None]


# ----------------------------------------------------------------------------- cached API
#: Bumped when the proof's rules or defaults change (part of the cache key).
_NEVER_CACHE_VERSION = "1"


def _cache_key(robot: RobotModel, pairs: list[tuple[str, str]], params: dict[str, Any]) -> str:
    import hashlib
    import json

    from boundary_learn.robot.assets import sha256_file

    meshes = sorted({sha256_file(src) for g in robot.geometry.values() for src in g.sources
                     if Path(src).is_file()})
    return hashlib.sha256(json.dumps({
        "urdf": robot.urdf_sha256, "meshes": meshes, "name": robot.name,
        "locked": sorted((k, float(v)) for k, v in robot.spec.locked_joints.items()),
        "joints": list(robot.joint_names), "lower": robot.lower.tolist(),
        "upper": robot.upper.tolist(), "pairs": [list(p) for p in pairs], "params": params,
        "version": _NEVER_CACHE_VERSION,
    }, sort_keys=True).encode()).hexdigest()


def never_colliding_pairs(
    robot: RobotModel,
    *,
    max_joints: int = 2,
    clearance_m: float = 0.0,
    cache_dir: str | Path | None = None,
    use_cache: bool = True,
) -> list[NeverPairProof]:
    """The allowed pairs of ``robot`` proven never in collision (distance > ``clearance_m``)
    anywhere in its joint range, with their proofs (:func:`prove_never_colliding`, default
    settings), sorted by pair.

    Cached in ``cache_dir`` (default ``<pairs cache>/never``, see
    :func:`~boundary_learn.intake.pairs.pairs_cache_dir`) as ``<key>.json``, ``key`` = SHA-256
    of the URDF's and every collision mesh's content, robot name, locked joints, joint limits,
    the allowed pairs, the settings and the rules' version; an unwritable cache is skipped.
    """
    import json
    import os
    import tempfile

    from boundary_learn.intake.pairs import pairs_cache_dir

    pairs = list(robot.allowed_pairs)
    params = {"max_joints": int(max_joints), "clearance_m": float(clearance_m)}
    folder = Path(cache_dir) if cache_dir is not None else pairs_cache_dir() / "never"
    path = folder / f"{_cache_key(robot, pairs, params)[:32]}.json"
    if use_cache and path.is_file():
        try:
            data = json.loads(path.read_text())
            return [NeverPairProof.from_dict(d) for d in data["proofs"]]
        except (OSError, ValueError, KeyError, TypeError):
            pass  # unreadable: recompute (and rewrite)
    proofs = sorted(prove_never_colliding(robot, pairs, max_joints=max_joints,
                                          clearance_m=clearance_m), key=lambda p: p.pair)
    if use_cache:
        try:
            folder.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
            with os.fdopen(fd, "w") as f:
                json.dump({"robot": robot.name, "params": params,
                           "proofs": [p.to_dict() for p in proofs]}, f, indent=1)
            os.replace(tmp, path)
        except OSError:
            pass  # a read-only cache only costs the recomputation
    return proofs


def possibly_colliding_pairs(
    robot: RobotModel, *, max_joints: int = 2, clearance_m: float = 0.0,
    cache_dir: str | Path | None = None,
) -> list[tuple[str, str]]:
    """``robot.allowed_pairs`` minus the pairs proven never in collision
    (:func:`never_colliding_pairs`), in ``allowed_pairs``' order: the pairs a pairwise
    self-collision model has to learn. ``robot.allowed_pairs`` (and the pair-set hash that
    datasets and models record) is unchanged."""
    never = {p.pair for p in never_colliding_pairs(robot, max_joints=max_joints,
                                                   clearance_m=clearance_m,
                                                   cache_dir=cache_dir)}
    return [p for p in robot.allowed_pairs if p not in never]
