"""Architecture counts for issue 19: long function bodies and import cycles.

    python tools/arch_metrics.py [--all]

Function bodies are counted from the first statement after the docstring to the last line of the
body (signatures and docstrings not counted), nested functions separately. Imports are every
``import``/``from … import`` in a module, function-level ones included, resolved to the
``boundary_learn`` / ``boundary_learn_cli`` (``cli/``) module they name; a cycle is a strongly
connected component of more than one module in that graph. ``tests/test_architecture.py`` holds
the limits.
"""

from __future__ import annotations

import ast
import collections
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"boundary_learn": ROOT / "boundary_learn", "boundary_learn_cli": ROOT / "cli"}


def modules() -> dict[str, Path]:
    """{dotted module name: file} of every module of the two packages."""
    out = {}
    for pkg, root in PACKAGES.items():
        for p in sorted(root.rglob("*.py")):
            parts = [pkg, *p.relative_to(root).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = p
    return out


def function_sizes(mods: dict[str, Path] | None = None) -> list[tuple[int, str]]:
    """(body lines, "file:function") of every function and method."""
    out = []
    for p in (mods or modules()).values():
        for node in ast.walk(ast.parse(p.read_text())):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            body = node.body
            if (body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                    and isinstance(body[0].value.value, str)):
                body = body[1:]
            if body:
                n = (body[-1].end_lineno or body[-1].lineno) - body[0].lineno + 1
                name = p.relative_to(ROOT) if p.is_relative_to(ROOT) else p
                out.append((n, f"{name}:{node.name}"))
    return sorted(out, reverse=True)


def import_graph(mods: dict[str, Path] | None = None) -> dict[str, set[str]]:
    """{module: modules of the two packages it imports anywhere in its text}."""
    mods = mods or modules()

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    edges: dict[str, set[str]] = collections.defaultdict(set)
    for m, p in mods.items():
        is_pkg = p.name == "__init__.py"
        for node in ast.walk(ast.parse(p.read_text())):
            targets: list[str | None] = []
            if isinstance(node, ast.Import):
                targets = [resolve(a.name) for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = m.split(".") if is_pkg else m.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    full = ".".join(base + ([node.module] if node.module else []))
                else:
                    full = node.module or ""
                targets = [resolve(f"{full}.{a.name}") or resolve(full) for a in node.names]
            for t in targets:
                if t and t != m:
                    edges[m].add(t)
    return edges


def cycles(edges: dict[str, set[str]] | None = None) -> list[list[str]]:
    """Strongly connected components (Tarjan) of more than one module."""
    edges = import_graph() if edges is None else edges
    nodes = set(edges) | {w for ws in edges.values() for w in ws}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = 0

    def visit(v: str) -> None:
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for v in sorted(nodes):
        if v not in index:
            visit(v)
    return sorted(out)


def main() -> None:
    sizes = function_sizes()
    over50 = [s for s in sizes if s[0] > 50]
    over80 = [s for s in sizes if s[0] > 80]
    print(f"function bodies over 50 lines: {len(over50)}; over 80: {len(over80)}")
    for n, f in over50 if "--all" in sys.argv else over50[:20]:
        print(f"  {n:4d}  {f}")
    cyc = cycles()
    print(f"import cycles: {len(cyc)}")
    for c in cyc:
        print("  " + " <-> ".join(c))


if __name__ == "__main__":
    main()
