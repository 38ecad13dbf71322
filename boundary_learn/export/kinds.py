"""The registry of model forms: what reads a model file, how its card shows its metrics, and
which C generator writes it — one entry per (kind, form) of a file's metadata.

A model file names its ``kind`` (``sca``, ``sca_svm``, ``jsdf``) and, within a kind, its
``form`` (``pairwise``, ``pairwise_sdf``, ``structured``, …). :func:`model_form` finds the
entry for a file's metadata: (kind, form) first, then the kind's default entry (form None).
A new model form is its trainer, its evaluator with a ``*_from_file(meta, arrays, path)``
reader, and one :func:`register_model_form` line here (plus a C generator, optional);
:func:`~boundary_learn.export.evaluators.load_model`, the model card and ``export c`` then
handle it. Readers are named as ``"module:function"`` and imported only when a file of that
form is read, so an SCA-only controller never imports the JSDF's mesh stack.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from boundary_learn.export.modelfile import ModelFileError

__all__ = ["MODEL_FORMS", "ModelForm", "model_form", "register_model_form"]


@dataclass(frozen=True)
class ModelForm:
    """One registered form of model file.

    Attributes:
        kind: the file's ``meta["kind"]``.
        form: its ``meta["form"]``; None: the kind's default (any form not registered apart).
        reader: ``"module:function"``, the function ``(meta, arrays, path) → evaluator``.
        card: how the model card reports its metrics: ``"sca"`` (classification and
            distance-band rows) or ``"jsdf"`` (per-link distance errors).
        c_generator: the :data:`~boundary_learn.export.c.generator.GENERATORS` key that
            writes its C code, a function ``(form) → key`` (the JSDF's depends on the form),
            or None where there is none yet.
        description: one line, for listings and errors.
    """

    kind: str
    form: str | None
    reader: str
    card: str
    c_generator: str | Callable[[str], str] | None
    description: str

    def read(self, meta: dict[str, Any], arrays: dict[str, Any], path: Path) -> Any:
        """The evaluator of a file of this form."""
        module, _, func = self.reader.partition(":")
        return getattr(importlib.import_module(module), func)(meta, arrays, path)

    def c_key(self, form: str) -> str | None:
        """The C generator key for a model of this form (``form``: the model's own)."""
        g = self.c_generator
        return g(form) if callable(g) else g


#: {(kind, form or None): entry}, in registration order.
MODEL_FORMS: dict[tuple[str, str | None], ModelForm] = {}


def register_model_form(entry: ModelForm) -> ModelForm:
    """Register ``entry`` under (kind, form); a different entry under a taken key raises
    ``ValueError``. Returns the entry."""
    key = (entry.kind, entry.form)
    if MODEL_FORMS.get(key, entry) != entry:
        raise ValueError(f"model form {key} is already registered")
    MODEL_FORMS[key] = entry
    return entry


def model_form(meta: dict[str, Any], path: str | Path = "") -> ModelForm:
    """The registered entry for a file's metadata (its kind and form). Raises
    :class:`ModelFileError` naming the registered forms for one that is not."""
    kind, form = meta.get("kind"), meta.get("form")
    entry = MODEL_FORMS.get((str(kind), form)) or MODEL_FORMS.get((str(kind), None))
    if entry is None:
        known = ", ".join(f"{k}" + (f"/{f}" if f else "") for k, f in MODEL_FORMS)
        raise ModelFileError(f"{path}: unknown model kind {kind!r}"
                             + (f" (form {form!r})" if form else "")
                             + f"; this toolkit reads {known}")
    return entry


register_model_form(ModelForm(
    "sca", None, "boundary_learn.export.evaluators:sca_from_file", "sca", "sca_mlp",
    "self-collision boundary, one Tanh MLP (classification or distance form)"))
register_model_form(ModelForm(
    "sca", "pairwise", "boundary_learn.export.pairwise:pairwise_from_file", "sca",
    "sca_pairwise", "self-collision boundary, one Tanh head per link pair on joint angles"))
register_model_form(ModelForm(
    "sca", "pairwise_sdf", "boundary_learn.export.pairwise_sdf:pairwise_sdf_from_file", "sca",
    None, "self-collision boundary, per-pair distance from the links' JSDF surface points"))
register_model_form(ModelForm(
    "sca_svm", None, "boundary_learn.export.svm:svm_from_file", "sca", "sca_svm",
    "self-collision boundary, an RBF SVM (the seed paper's baseline)"))
register_model_form(ModelForm(
    "jsdf", None, "boundary_learn.export.jsdf:jsdf_from_file", "jsdf",
    lambda form: f"jsdf_{form}", "per-link signed distance Γᵢ(q, x), structured or monolithic"))
