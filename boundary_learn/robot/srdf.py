"""Reading and writing the collision part of an SRDF (``<disable_collisions>``).

Only what self-collision checking needs is read: the pairs of links whose collisions are
ignored, with their reason (``Adjacent``, ``Default``, ``Never``, ``Always``, ``User``).
"""

from __future__ import annotations

import contextlib
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from boundary_learn.errors import SrdfError


def pair_key(a: str, b: str) -> tuple[str, str]:
    """Canonical (sorted) key of an unordered link pair."""
    return (a, b) if a <= b else (b, a)


@dataclass(frozen=True)
class DisabledPair:
    """One ``<disable_collisions link1= link2= reason=/>`` entry."""

    link1: str
    link2: str
    reason: str

    @property
    def key(self) -> tuple[str, str]:
        return pair_key(self.link1, self.link2)


def read_srdf(path: str | Path, *, known_links: Iterable[str] | None = None) -> list[DisabledPair]:
    """Parse the ``disable_collisions`` entries of an SRDF file.

    Args:
        path: SRDF file.
        known_links: if given, every link named in the SRDF must be one of these; otherwise
            :class:`SrdfError` names the unknown links (a sign the SRDF is for another robot).
    """
    p = Path(path)
    if not p.is_file():
        raise SrdfError(f"SRDF file not found: {p}")
    try:
        root = ET.parse(p).getroot()
    except ET.ParseError as e:
        raise SrdfError(f"SRDF {p} is not valid XML: {e}") from None
    pairs: list[DisabledPair] = []
    for el in root.iter("disable_collisions"):
        a, b = el.get("link1"), el.get("link2")
        if not a or not b:
            raise SrdfError(f"SRDF {p}: <disable_collisions> without link1/link2")
        pairs.append(DisabledPair(a, b, el.get("reason", "User")))
    if known_links is not None:
        known = set(known_links)
        unknown = sorted({n for pr in pairs for n in (pr.link1, pr.link2)} - known)
        if unknown:
            raise SrdfError(
                f"SRDF {p} names links the URDF does not have: {', '.join(unknown)} "
                "(is it the SRDF of another robot?)"
            )
    return pairs


def write_srdf(
    path: str | Path,
    robot_name: str,
    pairs: Iterable[DisabledPair],
    *,
    comment: str | None = None,
) -> Path:
    """Write an SRDF with one ``<disable_collisions>`` per pair (sorted). Atomic replace."""
    p = Path(path)
    root = ET.Element("robot", {"name": robot_name})
    if comment:
        root.append(ET.Comment(f" {comment} "))
    for pr in sorted(pairs, key=lambda d: d.key):
        a, b = pr.key
        ET.SubElement(root, "disable_collisions", {"link1": a, "link2": b, "reason": pr.reason})
    ET.indent(root, space="    ")
    text = '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, "unicode") + "\n"
    atomic_write_text(p, text)
    return p


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder + ``os.replace``: a
    reader (or a crash) never sees a half-written file; the old file stays until the rename."""
    import os
    import tempfile

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
