"""The dataset cards in datasets/ regenerate their data: the first shard, recomputed from the
card's config and seed, equals the stored sample (first 1000 rows of shard 0).

Configurations and collision labels must be identical. Distances are compared with a tolerance:
a change in float rounding (e.g. the order of FK operations between toolkit versions) moves poses
by ulps; our exact mesh SDF then moves by ~1e-15 m, while python-fcl's GJK (libccd) may stop at a
different iterate — measured here up to 0.8 mm on pairs several cm apart.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

CARDS = Path(__file__).resolve().parent.parent / "datasets"


def _regenerate(card: str, robot) -> tuple[dict, dict[str, np.ndarray]]:
    m = json.loads((CARDS / card / "manifest.json").read_text())
    sampler = m["config"]["sampler"]
    if m["kind"] == "self_collision":
        from boundary_learn.sampling.self_collision import (
            SelfCollisionSamplerConfig,
            _init_context,
            generate_shard,
        )

        kw = {k: v for k, v in sampler.items() if k != "distance_geometry"}
        kw["near_band_m"] = tuple(kw["near_band_m"])
        kw["perturb_sigma_rad"] = tuple(kw["perturb_sigma_rad"])
        kw["shard_size"] = 1000 if kw["strategy"] == "uniform" else kw["shard_size"]
        cfg = SelfCollisionSamplerConfig(**kw)
        return m, generate_shard(_init_context(robot.spec, cfg), 0)
    from boundary_learn.sampling.jsdf import JsdfSamplerConfig, _init, generate_jsdf_shard

    kw = dict(sampler)
    kw["workspace_box_m"] = tuple(tuple(c) for c in kw["workspace_box_m"])
    cfg = JsdfSamplerConfig(**kw)
    return m, generate_jsdf_shard(_init(robot.spec, cfg), 0)


@pytest.mark.parametrize("card", ["panda_sca_uniform_test", "panda_jsdf_test",
                                  "ur5_sca_uniform_test", "ur5_jsdf_test"])
def test_card_regenerates_its_sample(card):
    from boundary_learn.robot import RobotModel

    sample = np.load(CARDS / card / "sample.npy", allow_pickle=False)
    name = json.loads((CARDS / card / "manifest.json").read_text())["robot"]["name"]
    robot = RobotModel.from_preset(name)
    m, cols = _regenerate(card, robot)
    assert m["robot"]["urdf_sha256"] == robot.urdf_sha256
    assert m["robot"]["joint_names"] == list(robot.joint_names)
    if m["kind"] == "self_collision":
        assert [tuple(p) for p in m["config"]["allowed_pairs"]] == robot.allowed_pairs
    n = len(sample)
    np.testing.assert_array_equal(cols["q"][:n], sample["q"])
    if m["kind"] == "self_collision":
        np.testing.assert_array_equal(cols["collided"][:n], sample["collided"])
        err = np.abs(cols["min_distance"][:n] - sample["min_distance"])
        assert err.max() < 1e-3 and np.median(err) < 1e-9
    else:
        np.testing.assert_allclose(cols["points"][:n], sample["points"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(cols["distances"][:n], sample["distances"], rtol=0, atol=1e-9)


@pytest.mark.slow
def test_boundary_training_card_regenerates_its_sample(panda):
    sample = np.load(CARDS / "panda_sca_boundary" / "sample.npy", allow_pickle=False)
    _, cols = _regenerate("panda_sca_boundary", panda)
    n = len(sample)
    np.testing.assert_array_equal(cols["q"][:n], sample["q"])
    np.testing.assert_array_equal(cols["collided"][:n], sample["collided"])
    assert np.abs(cols["min_distance"][:n] - sample["min_distance"]).max() < 1e-3
