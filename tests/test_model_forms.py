"""The registry of model forms (``boundary_learn.export.kinds``): every shipped file's form is
registered and read through it; a new form is one reader plus one registration, after which
``load_model`` and the model card handle it; an unregistered kind names the registered ones."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from boundary_learn.export.c.generator import GENERATORS, form_key
from boundary_learn.export.kinds import MODEL_FORMS, ModelForm, model_form, register_model_form
from boundary_learn.export.modelfile import ModelFileError, read_model_file, write_model_file

REPO = Path(__file__).resolve().parents[1]
SHIPPED = sorted((REPO / "models").glob("*.npz"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_every_shipped_model_is_read_through_its_registered_form(path: Path) -> None:
    from boundary_learn import load_model

    meta, _ = read_model_file(path)
    entry = model_form(meta, path)
    m = load_model(path, check_limits="ignore")
    assert m.kind == meta["kind"] == entry.kind
    assert entry.card in ("sca", "jsdf") and entry.card == ("jsdf" if m.kind == "jsdf" else "sca")
    key = form_key(m)
    if meta.get("form") != "pairwise_sdf":  # the one form without a C generator yet
        assert key in GENERATORS, key


class ToyBoundary:
    """Γ(q) = 1 − ‖q‖² (a form of one's own, for the test)."""

    kind = "sca_toy"
    form = "ball"

    def __init__(self, radius: float) -> None:
        self.radius = radius
        self.check_limits = "warn"

    def check_robot(self, robot: Any = None, joint_names: Any = None) -> None:
        return None

    def value(self, q: np.ndarray) -> np.ndarray:
        return self.radius**2 - np.sum(np.atleast_2d(q) ** 2, axis=1)


def toy_from_file(meta: dict[str, Any], arrays: dict[str, Any], path: Path) -> ToyBoundary:
    return ToyBoundary(float(arrays["radius"]))


def test_a_new_form_is_one_reader_and_one_registration(tmp_path: Path) -> None:
    from boundary_learn import load_model
    from boundary_learn.export.card import model_card

    meta = {"kind": "sca_toy", "form": "ball", "robot": {"name": "toy", "urdf_sha256": "0",
                                                         "joint_names": ["a", "b"]}}
    f = write_model_file(tmp_path / "toy.npz", {"radius": np.array(0.5)}, meta)
    with pytest.raises(ModelFileError, match=r"unknown model kind 'sca_toy'.*sca/pairwise"):
        load_model(f)
    entry = register_model_form(ModelForm("sca_toy", None, "test_model_forms:toy_from_file",
                                          "sca", None, "a ball in joint space"))
    try:
        m = load_model(f)
        assert isinstance(m, ToyBoundary) and m.value(np.zeros(2))[0] == pytest.approx(0.25)
        assert "## Metrics" in model_card(f)
        assert form_key(m) == "sca_toy_ball"  # no C generator: refused where it is looked up
        assert register_model_form(entry) is entry
        with pytest.raises(ValueError, match="already registered"):
            register_model_form(ModelForm("sca_toy", None, "x:y", "jsdf", None, "other"))
    finally:
        MODEL_FORMS.pop(("sca_toy", None), None)
