"""The checked link-pair set as part of a robot's identity (SRDF / computed pairs).

Self-collision labels depend on which link pairs are checked, not only on the URDF: a model
trained with other allowed pairs than a dataset's silently scores badly on it (46 % accuracy in
the issue that introduced this check). Every robot identity block (``RobotModel.identity()``, in
dataset manifests and model files) therefore records

* ``allowed_pairs``: the checked pairs, each ``[link_a, link_b]`` with ``link_a < link_b``,
  sorted;
* ``pair_set_sha256``: :func:`pair_set_sha256` of that list.

Older artefacts lack both. A self-collision manifest still records the pairs in
``config.allowed_pairs`` (:func:`with_pair_set` fills the identity block from them when it is
read); an older model file records none, and then the check is skipped.

JSDF data (point–link distances) does not depend on the pair set: a ``jsdf`` manifest's robot
block leaves it out (:func:`identity_for_kind`) and JSDF models are not checked against it.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from typing import Any

__all__ = [
    "PAIR_FREE_KINDS",
    "identity_for_kind",
    "normalise_pairs",
    "pair_set_mismatch",
    "pair_set_sha256",
    "recorded_pairs",
    "with_pair_set",
]


#: Dataset / model kinds whose content does not depend on the checked link pairs.
PAIR_FREE_KINDS = ("jsdf",)

_PAIR_KEYS = ("allowed_pairs", "pair_set_sha256")


def identity_for_kind(robot: dict[str, Any], kind: str) -> dict[str, Any]:
    """The robot block an artefact of ``kind`` records: without the pair set for the
    :data:`PAIR_FREE_KINDS` (a new dict then), else ``robot`` itself."""
    if kind in PAIR_FREE_KINDS and any(k in robot for k in _PAIR_KEYS):
        return {k: v for k, v in robot.items() if k not in _PAIR_KEYS}
    return robot


def normalise_pairs(pairs: Iterable[Iterable[str]]) -> list[tuple[str, str]]:
    """Each pair ordered (a < b), duplicates dropped, the list sorted."""
    out = set()
    for p in pairs:
        a, b = (str(x) for x in p)
        out.add((a, b) if a <= b else (b, a))
    return sorted(out)


def pair_set_sha256(pairs: Iterable[Iterable[str]]) -> str:
    """SHA-256 (hex) of the pair set: ``json.dumps`` of the normalised list of ``[a, b]`` lists,
    compact separators (``","``, ``":"``), UTF-8. Independent of the input order."""
    data = json.dumps([list(p) for p in normalise_pairs(pairs)], separators=(",", ":"))
    return hashlib.sha256(data.encode()).hexdigest()


def recorded_pairs(
    robot: dict[str, Any], config: dict[str, Any] | None = None
) -> tuple[list[tuple[str, str]] | None, str | None]:
    """(pairs, sha256) an identity block records; from ``config["allowed_pairs"]`` when the
    block has none (older manifests); ``(None, None)`` when neither records a pair set.

    The pairs may be None with a hash present (a block that records only the hash).
    """
    pairs = robot.get("allowed_pairs")
    sha = robot.get("pair_set_sha256")
    if pairs is None and config is not None and config.get("allowed_pairs") is not None:
        pairs = config["allowed_pairs"]
    norm = None if pairs is None else normalise_pairs(pairs)
    if sha is None and norm is not None:
        sha = pair_set_sha256(norm)
    return norm, sha


def with_pair_set(manifest: dict[str, Any]) -> dict[str, Any]:
    """The manifest with its ``robot`` block carrying ``allowed_pairs`` and ``pair_set_sha256``
    (computed from ``config.allowed_pairs`` for manifests written before they were recorded).
    A new robot dict is made when fields are added; the input is not modified."""
    robot = manifest.get("robot")
    if not isinstance(robot, dict) or "pair_set_sha256" in robot:
        return manifest
    pairs, sha = recorded_pairs(robot, manifest.get("config") or {})
    if sha is None:
        return manifest
    out = dict(manifest)
    out["robot"] = {**robot, "allowed_pairs": [list(p) for p in pairs or []],
                    "pair_set_sha256": sha}
    return out


def _fmt(pairs: list[tuple[str, str]], limit: int = 6) -> str:
    if not pairs:
        return "none"
    shown = ", ".join(f"{a}–{b}" for a, b in pairs[:limit])
    return shown + (f" (+{len(pairs) - limit} more)" if len(pairs) > limit else "")


def pair_set_mismatch(
    stored: dict[str, Any], current: dict[str, Any], *, what: str, other: str,
    stored_config: dict[str, Any] | None = None,
) -> str | None:
    """One-line description of how the pair sets of two identity blocks differ, or None when
    they agree or either records no pair set (older model files: nothing to compare)."""
    p1, h1 = recorded_pairs(stored, stored_config)
    p2, h2 = recorded_pairs(current)
    if h1 is None or h2 is None or h1 == h2:
        return None
    if p1 is not None and p2 is not None:
        s1, s2 = set(p1), set(p2)
        detail = (f"only {what} checks {_fmt(sorted(s1 - s2))}; only {other} checks "
                  f"{_fmt(sorted(s2 - s1))}")
    else:
        detail = "one side records only the hash, so the differing pairs are unknown"
    return (
        f"{what} was made with another set of checked link pairs than {other} (pair-set "
        f"sha256 {h1[:12]}… vs {h2[:12]}…): {detail}. Self-collision labels depend on the "
        "pairs: load the robot with the SRDF (or computed pairs) the artefact was made with, "
        "or regenerate the dataset / retrain the model with this robot"
    )


