"""MoveIt-style allowed-pair computation."""

from __future__ import annotations

import numpy as np

from boundary_learn.intake.pairs import compute_disabled_pairs
from boundary_learn.robot.model import adjacent_pairs
from boundary_learn.robot.pairs import default_configuration


def test_adjacent_pairs_contain_srdf_adjacent(panda):
    srdf_adjacent = {k for k, r in panda.disabled_pairs.items() if r == "Adjacent"}
    assert srdf_adjacent <= adjacent_pairs(panda)


def test_computed_disabled_pairs_panda(panda):
    rep = compute_disabled_pairs(panda, n_samples=3000, seed=1)
    got = {d.key: d.reason for d in rep.disabled}
    srdf_adjacent = {k for k, r in panda.disabled_pairs.items() if r == "Adjacent"}
    assert srdf_adjacent <= {k for k, r in got.items() if r == "Adjacent"}
    # The closed fingers touch in the default pose.
    assert got[("panda_leftfinger", "panda_rightfinger")] == "Default"
    # A pair that sometimes (not always) collides stays checked unless adjacent/default.
    for p, f in rep.contact_fraction.items():
        if 0.0 < f <= 0.95:
            assert got.get(p) in (None, "Adjacent", "Default"), (p, f, got.get(p))
        if f == 0.0:
            assert p in got
    # Computed pairs are a superset of the SRDF's disabled pairs here.
    assert set(panda.disabled_pairs) <= set(got)


def test_default_configuration_inside_limits(panda):
    q0 = default_configuration(panda)
    assert np.all(q0 >= panda.lower) and np.all(q0 <= panda.upper)
    assert q0[0] == 0.0 and q0[3] == 0.5 * (panda.lower[3] + panda.upper[3])
