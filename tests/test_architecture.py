"""Limits on the architecture counts of issue 19 (``tools/arch_metrics.py``): no new import
cycle (function-level imports included), and no more long function bodies than today. Lower
the limits when a refactor lowers the counts; a change that raises them must split its
functions or break its cycle instead."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: The cycles still open (each a set of modules); any other cycle fails. None are left.
KNOWN_CYCLES: list[set[str]] = []
#: Function bodies (statements after the docstring) over 50 and over 80 lines, at most.
MAX_OVER_50 = 57
MAX_OVER_80 = 4


def _metrics():
    spec = importlib.util.spec_from_file_location("arch_metrics", ROOT / "tools" /
                                                  "arch_metrics.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("arch_metrics", mod)
    spec.loader.exec_module(mod)
    return mod


def test_no_new_import_cycles() -> None:
    m = _metrics()
    found = [set(c) for c in m.cycles(m.import_graph())]
    new = [sorted(c) for c in found if c not in KNOWN_CYCLES]
    assert not new, f"new import cycle(s): {new}"


def test_function_bodies_do_not_grow() -> None:
    sizes = _metrics().function_sizes()
    over50 = [f for n, f in sizes if n > 50]
    over80 = [f"{n} {f}" for n, f in sizes if n > 80]
    assert len(over50) <= MAX_OVER_50, f"{len(over50)} bodies over 50 lines: split the new one"
    assert len(over80) <= MAX_OVER_80, f"{len(over80)} bodies over 80 lines: {over80[:5]}"


def test_the_metrics_see_a_cycle_and_a_long_body(tmp_path: Path) -> None:
    """The counters are not vacuous: a two-module cycle and a 60-line body are found."""
    m = _metrics()
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("import boundary_learn.b\n\ndef f():\n    \"\"\"doc\"\"\"\n"
                 + "".join(f"    x{i} = {i}\n" for i in range(60)))
    b.write_text("def g():\n    from boundary_learn import a\n    return a\n")
    mods = {"boundary_learn.a": a, "boundary_learn.b": b}
    assert [set(c) for c in m.cycles(m.import_graph(mods))] == [set(mods)]
    assert max(n for n, _ in m.function_sizes(mods)) == 60
