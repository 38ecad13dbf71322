"""Proofs that an allowed pair never collides in the joint range (issue 18):
:mod:`boundary_learn.robot.never_pairs`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from boundary_learn.robot import RobotModel
from boundary_learn.robot.never_pairs import (
    NeverPairProof,
    PairDistanceBound,
    never_colliding_pairs,
    path_joints,
    possibly_colliding_pairs,
    prove_never_colliding,
    prove_pair,
)

FINGER_PAIRS = [("panda_leftfinger", "panda_link5"), ("panda_link5", "panda_rightfinger")]

# ------------------------------------------------------------------ a toy with known answers
#: sphere radius, arm radius (m)
_R_S, _R_ARM = 0.05, 0.5


def _toy_urdf(folder: Path, arm_lower: float) -> Path:
    """base: spheres at (0.5, 0, 0) and (0.3, 0, 1); ``arm`` (revolute z, [arm_lower, π]) with
    a sphere at (0.5, 0, 0); ``slider`` (prismatic x, [−0.6, 0.05]) with a sphere at (0, 0, 1);
    ``twin`` (mimic of the arm joint, ×2, 0.3 m up) with a sphere at (0.5, 0, 0). Radii 5 cm."""
    def sphere(xyz: str) -> str:
        return (f'<collision><origin xyz="{xyz}"/><geometry><sphere radius="{_R_S}"/>'
                "</geometry></collision>")

    lim = 'effort="1" velocity="1"'
    text = f"""<?xml version="1.0"?>
<robot name="toy">
  <link name="base">{sphere("0.5 0 0")}{sphere("0.3 0 1")}</link>
  <link name="arm">{sphere(f"{_R_ARM} 0 0")}</link>
  <link name="slider">{sphere("0 0 1")}</link>
  <link name="twin">{sphere(f"{_R_ARM} 0 0")}</link>
  <joint name="j_arm" type="revolute"><parent link="base"/><child link="arm"/>
    <axis xyz="0 0 1"/><limit lower="{arm_lower}" upper="{math.pi}" {lim}/></joint>
  <joint name="j_slide" type="prismatic"><parent link="base"/><child link="slider"/>
    <axis xyz="1 0 0"/><limit lower="-0.6" upper="0.05" {lim}/></joint>
  <joint name="j_twin" type="revolute"><parent link="base"/><child link="twin"/>
    <origin xyz="0 0 0.3"/><axis xyz="0 0 1"/><limit lower="-7" upper="7" {lim}/>
    <mimic joint="j_arm" multiplier="2"/></joint>
</robot>
"""
    path = folder / f"toy_{arm_lower:+.4f}.urdf"
    path.write_text(text)
    return path


#: the arm's lower limit at which its sphere comes 2 cm from the base's: chord 2R·sin(α/2) = 12 cm
_ALPHA = 2 * math.asin((2 * _R_S + 0.02) / (2 * _R_ARM))


@pytest.fixture(scope="module")
def toy(tmp_path_factory: pytest.TempPathFactory) -> RobotModel:
    return RobotModel.from_urdf(_toy_urdf(tmp_path_factory.mktemp("toy"), _ALPHA))


def test_toy_minimum_distances_known_analytically(toy: RobotModel) -> None:
    # the icosphere's hull lies inside the sphere: hull distances are the analytic ones + < 0.5 mm
    want = {
        ("arm", "base"): 2 * _R_ARM * math.sin(_ALPHA / 2) - 2 * _R_S,  # at θ = α: 2 cm
        ("base", "slider"): 0.3 - 0.05 - 2 * _R_S,  # slider at its upper limit: 15 cm
        ("base", "twin"): 0.3 - 2 * _R_S,  # twin angle 2θ = 2π: straight above the sphere
        ("arm", "slider"): 1.0 - 2 * _R_S,  # θ = π and x = −0.5
        ("arm", "twin"): math.hypot(2 * _R_ARM * math.sin(_ALPHA / 2), 0.3) - 2 * _R_S,
        ("slider", "twin"): 0.7 - 2 * _R_S,  # twin at 2θ = π, slider at x = −0.5
    }
    assert sorted(want) == toy.allowed_pairs
    proofs = {p.pair: p for p in prove_never_colliding(toy)}
    assert sorted(proofs) == sorted(want)
    for pair, d in want.items():
        p = proofs[pair]
        assert d - 1e-9 <= p.min_grid_distance_m, pair
        assert 0.5 * d - 1e-3 <= p.bound_m <= d + 5e-4, (pair, p.bound_m, d)  # tighten = 0.5
    # which joints: the slider's pair one prismatic joint (L = 1 m/m exactly); the arm's pair
    # with the base its joint, L = max distance of its sphere from the axis ≈ R + r
    assert proofs[("base", "slider")].joints == ("j_slide",)
    assert proofs[("base", "slider")].lipschitz == pytest.approx((1.0,))
    assert proofs[("base", "slider")].units == ("m",)
    assert proofs[("arm", "base")].joints == ("j_arm",)
    assert _R_ARM + 0.95 * _R_S <= proofs[("arm", "base")].lipschitz[0] <= _R_ARM + _R_S + 1e-9
    # two sides (revolute and prismatic): both coordinates
    assert proofs[("arm", "slider")].joints == ("j_arm", "j_slide")
    # mimic: the twin turns 2θ, so its distance from the base changes at most 2(R + r) per rad
    twin = path_joints(toy, "base", "twin")
    assert [(j.name, j.multiplier) for j in twin] == [("j_twin", 2.0)]
    assert proofs[("base", "twin")].joints == ("j_arm",)
    assert proofs[("base", "twin")].lipschitz[0] == pytest.approx(2 * (_R_ARM + _R_S), rel=0.03)


def test_toy_pair_that_collides_in_range_is_not_proven(tmp_path: Path) -> None:
    m = RobotModel.from_urdf(_toy_urdf(tmp_path, -0.5))  # θ = 0 in range: the spheres overlap
    v = prove_pair(m, ("arm", "base"))
    assert v.status == "reaches" and v.proof is None
    assert v.witness_distance_m is not None and v.witness_distance_m < 0
    assert v.witness_q is not None and m.lower[0] <= v.witness_q[0] <= m.upper[0]
    # analytically: the sphere centres are 2R·|sin(θ/2)| apart
    theta = v.witness_q[0]
    assert 2 * _R_ARM * abs(math.sin(theta / 2)) < 2 * _R_S
    assert ("arm", "base") not in {p.pair for p in prove_never_colliding(m)}
    # a clearance larger than the minimum distance is not proven either
    m2 = RobotModel.from_urdf(_toy_urdf(tmp_path, _ALPHA))
    assert prove_pair(m2, ("arm", "base"), clearance_m=0.03).status == "reaches"
    assert prove_pair(m2, ("arm", "base"), clearance_m=0.005).status == "never"


# ------------------------------------------------------------------ the Panda
def test_panda_finger_link5_pairs_proven(panda: RobotModel) -> None:
    verdicts = {p: prove_pair(panda, p) for p in FINGER_PAIRS}
    for p, v in verdicts.items():
        assert v.status == "never", (p, v)
        assert v.proof is not None
        assert v.joints == ("panda_joint6", "panda_joint7")
        # a 241×241 grid over joints 6 and 7 finds 3.5 mm at the least: the bound is below
        assert 0.0015 < v.proof.bound_m < 0.0036, v.proof
        assert v.seconds < 10
    # every other allowed pair of the Panda has three or more joints between its links
    assert {p.pair for p in prove_never_colliding(panda)} == set(FINGER_PAIRS)


def test_panda_pairs_that_collide_with_two_joints_between_are_not_proven(panda: RobotModel
                                                                         ) -> None:
    from boundary_learn.sampling.labeler import SelfCollisionLabeler

    # hand — link5 (SRDF-disabled "Default": in contact in the default pose), joints 6 and 7
    pair = ("panda_hand", "panda_link5")
    v = prove_pair(panda, pair)
    assert v.status == "reaches" and v.joints == ("panda_joint6", "panda_joint7")
    assert v.witness_q is not None and v.witness_distance_m is not None
    assert v.witness_distance_m < 0
    hit = SelfCollisionLabeler(panda, "mesh", pairs=[pair]).collided_pairs(
        np.array(v.witness_q))
    assert hit[0, 0]  # the meshes collide there too
    # more joints than max_joints: not tried
    assert prove_pair(panda, ("panda_link2", "panda_link5")).status == "skipped"


def test_labeler_pair_distance_is_pair_distances_column(panda: RobotModel) -> None:
    from boundary_learn.sampling.labeler import SelfCollisionLabeler

    lab = SelfCollisionLabeler(panda, "convex")
    q = panda.sample_uniform(np.random.default_rng(3), 30)
    full = lab.pair_distances(q)
    for i in (0, lab.pairs.index(FINGER_PAIRS[0]), len(lab.pairs) - 1):
        np.testing.assert_array_equal(lab.pair_distance(q, i), full[:, i])


def test_cell_bound_holds_at_sampled_configurations(panda: RobotModel, toy: RobotModel) -> None:
    """The true distance anywhere in a cell (random points and the corners) is at least the
    cell's lower bound, whenever the bound is positive; and the bound is not vacuous."""
    rng = np.random.default_rng(0)
    cases = [(panda, p) for p in (*FINGER_PAIRS, ("panda_hand", "panda_link5"))]
    cases += [(toy, p) for p in (("arm", "base"), ("arm", "twin"), ("arm", "slider"))]
    for robot, pair in cases:
        pb = PairDistanceBound(robot, pair)
        k = len(pb.coords)
        n_pos, used = 0, 0.0
        for _ in range(40):
            hw = np.exp(rng.uniform(np.log(0.003), np.log(0.2), k))
            c = rng.uniform(pb.lower + hw, pb.upper - hw)
            d, _, lb = pb.cells(c[None], hw[None])
            corners = np.array(np.meshgrid(*([[-1.0, 1.0]] * k), indexing="ij")
                               ).reshape(k, -1).T
            x = c + np.vstack([rng.uniform(-1, 1, (20, k)), corners]) * hw
            dq = pb.distance(pb.full_q(x))
            if lb[0] > 0:
                n_pos += 1
                assert dq.min() >= lb[0], (pair, c, hw, dq.min(), lb[0])
                used = max(used, float((d[0] - dq.min()) / (d[0] - lb[0])))
        assert n_pos >= 10, pair
        assert used > 0.2, (pair, used)  # the bound is reached to a good part


def test_allowed_pairs_minus_never_and_cache(panda: RobotModel, tmp_path: Path) -> None:
    before = (list(panda.allowed_pairs), panda.pair_set_sha256)
    got = possibly_colliding_pairs(panda, cache_dir=tmp_path)
    assert got == [p for p in panda.allowed_pairs if p not in FINGER_PAIRS]
    assert len(got) == len(panda.allowed_pairs) - 2
    assert (list(panda.allowed_pairs), panda.pair_set_sha256) == before  # unchanged
    files = list(tmp_path.glob("*.json"))
    assert len(files) == 1
    cached = never_colliding_pairs(panda, cache_dir=tmp_path)
    assert [p.pair for p in cached] == FINGER_PAIRS
    fresh = never_colliding_pairs(panda, use_cache=False)
    assert [p.to_dict() | {"seconds": 0} for p in cached] == \
        [p.to_dict() | {"seconds": 0} for p in fresh]
    p = cached[0]
    assert NeverPairProof.from_dict(json.loads(json.dumps(p.to_dict()))) == p


def test_robot_info_reports_never_pairs(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from boundary_learn_cli.main import app

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    r = CliRunner().invoke(app, ["robot", "info", "--robot", "panda", "--json"])
    assert r.exit_code == 0, r.output
    never = json.loads(r.output)["never_colliding_pairs"]
    assert [tuple(p["pair"]) for p in never] == FINGER_PAIRS
    assert all(p["bound_m"] > 0 and p["joints"] == ["panda_joint6", "panda_joint7"]
               for p in never)
    r = CliRunner().invoke(app, ["robot", "info", "--robot", "panda"])
    assert r.exit_code == 0, r.output
    text = " ".join(r.output.split())
    assert "proven never in collision" in text
    assert "panda_leftfinger — panda_link5: never closer than" in text


def test_pair_with_no_moving_joint_between_is_proved_at_its_constant_distance(
        tmp_path: Path) -> None:
    """Locking the arm joint (and so its mimic) leaves arm–base with no moving joint: the pair's
    distance is a constant, proved from one configuration (Baxter's finger tips with the
    grippers locked once crashed `robot info` here)."""
    theta = 1.0
    m = RobotModel.from_urdf(_toy_urdf(tmp_path, _ALPHA), locked_joints={"j_arm": theta})
    assert ("arm", "base") in m.auto_disabled_pairs  # constant distance: disabled on load
    (p,) = prove_never_colliding(m, pairs=[("arm", "base")])
    assert p.joints == ()
    d = 2 * _R_ARM * math.sin(theta / 2) - 2 * _R_S
    assert d - 5e-4 <= p.bound_m <= d + 5e-4
