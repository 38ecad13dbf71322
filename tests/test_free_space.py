"""The free space a boundary gives away at its margin (issue 18, item 4): the share of truly free
configurations a CBF h = Γ − ε ≥ 0 refuses, by band of true distance to collision — in the
metric itself, in certify (analytic toy), in evaluate (CLI, exact labels) and in the model card.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from test_certify import Disk, unit_disk_truth
from typer.testing import CliRunner

from boundary_learn import load_dataset, load_model
from boundary_learn.certify import certify
from boundary_learn.export.card import certification_lines
from boundary_learn.training.metrics import (
    FREE_SPACE_BANDS_M,
    describe_free_space,
    free_space_rejected,
)
from boundary_learn_cli.main import app


def test_metric_counts_by_band():
    d = np.array([0.005, 0.015, 0.03, 0.07, 0.2, 0.004, -0.002, -0.01])
    col = np.array([0, 0, 0, 0, 0, 0, 0, 1], dtype=bool)
    g = np.array([0.1, 0.1, 0.9, 0.1, 5.0, 2.0, 0.0, 9.0])
    fs = free_space_rejected(g, col, d, margin=0.5)
    # free rows: 7; refused (Γ ≤ 0.5): d = 0.005, 0.015, 0.07 and the hull-negative one
    assert fs["free"] == 7 and fs["rejected"] == 4
    assert fs["rejected_fraction"] == pytest.approx(4 / 7)
    assert fs["free_with_negative_distance"] == 1  # counted in the first band
    b = fs["by_band"]
    assert list(b) == ["0–1 cm", "1–2 cm", "2–5 cm", "5–10 cm", "> 10 cm"]
    assert b["0–1 cm"] == {"free": 3, "rejected": 2, "fraction": pytest.approx(2 / 3)}
    assert b["1–2 cm"] == {"free": 1, "rejected": 1, "fraction": 1.0}
    assert b["2–5 cm"] == {"free": 1, "rejected": 0, "fraction": 0.0}
    assert b["5–10 cm"]["fraction"] == 1.0 and b["> 10 cm"]["fraction"] == 0.0
    assert sum(v["free"] for v in b.values()) == fs["free"]
    assert "57.14 % of 7 free" in describe_free_space(fs)
    empty = free_space_rejected(g[-1:], col[-1:], d[-1:], 0.5)
    assert empty["rejected_fraction"] is None and empty["by_band"]["0–1 cm"]["fraction"] is None
    with pytest.raises(ValueError, match="differ"):
        free_space_rejected(g, col, d[:3], 0.5)
    assert FREE_SPACE_BANDS_M[0] == 0.0 and math.isinf(FREE_SPACE_BANDS_M[-1])


def test_certify_reports_the_free_space_at_each_level():
    # Disk toy: Γ = ‖q‖² − 0.8 refuses ‖q‖ ≤ √(0.8 + L); free iff ‖q‖ ≥ 1, true d = ‖q‖ − 1.
    # At L = 1 every free configuration with d ≤ √1.8 − 1 = 0.342 m is refused: the 0–10 cm
    # bands entirely, and overall the annulus 1 ≤ r ≤ √1.8 over the free area of the box.
    c = certify(Disk(), unit_disk_truth, level=1.0, n=200, seed=5, search=False,
                n_uniform=4000, n_near=0, chunk=500)
    fs = c.accuracy["uniform"]["at_level"]["free_space"]
    for band in ("0–1 cm", "1–2 cm", "2–5 cm", "5–10 cm"):
        v = fs["by_band"][band]
        assert v["free"] > 0 and v["fraction"] == 1.0, band
    want = 0.8 * math.pi / (16.0 - math.pi)
    assert fs["rejected_fraction"] == pytest.approx(want, abs=0.03)
    lines = certification_lines({**c.to_dict(), "accuracy": {
        "uniform": {"rows": 4000, "at_margin": c.accuracy["uniform"]["at_level"]}}})
    assert any("free space given away" in ln for ln in lines)
    json.dumps(c.to_dict())


def test_evaluate_reports_the_free_space_against_exact_labels(tmp_path):
    runner = CliRunner()
    data = tmp_path / "u"
    r = runner.invoke(app, ["sample", "self-collision", "--n", "400", "--strategy", "uniform",
                            "--distances", "--seed", "4", "--out", str(data), "--workers", "1",
                            "--shard-size", "400"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["evaluate", "panda_sca_paper_arch", "--data", str(data), "--json"])
    assert r.exit_code == 0, r.output
    fs = json.loads(r.output)["free_space_at_margin"]
    # recomputed independently: the model's margin, the dataset's exact labels
    m, ds = load_model("panda_sca_paper_arch"), load_dataset(data)
    g = m.value(np.asarray(ds.q))
    free = ~np.asarray(ds.collided, dtype=bool)
    assert fs["margin"] == pytest.approx(m.margin)
    assert fs["free"] == int(free.sum())
    assert fs["rejected"] == int((free & (g <= m.margin)).sum())
    r = runner.invoke(app, ["evaluate", "panda_sca_paper_arch", "--data", str(data)])
    assert r.exit_code == 0 and "free space given away" in r.output


def test_free_space_table_tool_covers_every_shipped_sca_model(tmp_path):
    """``tools/free_space_table.py`` (which writes ``models/free_space.md``) runs and has a row
    for every shipped SCA model of each robot, each safe at its margin on fresh uniform data."""
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    out = tmp_path / "fs.md"
    r = subprocess.run([sys.executable, str(repo / "tools" / "free_space_table.py"), "--n", "600",
                        "--seed", "2", "--workers", "1", "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    res = json.loads(out.with_suffix(".json").read_text())
    for block in res:
        names = {m["model"] for m in block["models"]}
        assert names == {p.name for p in (repo / "models").glob(f"{block['robot']}_sca*.npz")}
        for m in block["models"]:
            if m["margin_is_certified"]:
                assert m["false_accepts"] == 0, m["model"]
    assert "free refused" in out.read_text()
