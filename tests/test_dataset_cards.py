"""The dataset cards in datasets/ reproduce their data bit for bit (first shard regenerated)."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from boundary_learn.dataset.store import sha256_bytes, structured_dtype

CARDS = Path(__file__).resolve().parent.parent / "datasets"


def _shard_bytes(manifest: dict, cols: dict[str, np.ndarray]) -> bytes:
    arr = np.empty(len(cols["q"]), dtype=structured_dtype(manifest["fields"]))
    for f in manifest["fields"]:
        arr[f["name"]] = cols[f["name"]]
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


@pytest.mark.parametrize("card", ["panda_sca_uniform_test", "panda_jsdf_test"])
def test_card_first_shard_reproduces(card, panda):
    m = json.loads((CARDS / card / "manifest.json").read_text())
    assert m["robot"]["urdf_sha256"] == panda.urdf_sha256
    assert m["robot"]["joint_names"] == list(panda.joint_names)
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
        cfg = SelfCollisionSamplerConfig(**kw)
        cols = generate_shard(_init_context(panda.spec, cfg), 0)
    else:
        from boundary_learn.sampling.jsdf import JsdfSamplerConfig, _init, generate_jsdf_shard

        kw = dict(sampler)
        kw["workspace_box_m"] = tuple(tuple(c) for c in kw["workspace_box_m"])
        cfg = JsdfSamplerConfig(**kw)
        cols = generate_jsdf_shard(_init(panda.spec, cfg), 0)
    shard0 = next(s for s in m["shards"] if s["index"] == 0)
    assert sha256_bytes(_shard_bytes(m, cols)) == shard0["sha256"]
