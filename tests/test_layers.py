"""The import graph of analysis/, retarget/ and store/ has no cycle and points down the layers.

The graph is read from the source (every ``import`` statement, including those inside
functions, which run sooner or later), not from what happens to be imported at run time.
Imports under ``if TYPE_CHECKING:`` are left out: they never execute.  Importing
``a.b.c`` also runs ``a.b``'s ``__init__``, so an edge goes to every package on the
way (but not to the top-level packages, whose ``__init__`` the importer is already in).
"""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import REPO

LAYERS = ("analysis", "retarget", "store")  # each may import only those before it


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for top in LAYERS for p in sorted((REPO / top).rglob("*.py"))}


def _type_checking_lines(tree: ast.AST) -> set[int]:
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for sub in node.body:
                for n in ast.walk(sub):
                    if hasattr(n, "lineno"):
                        lines.add(n.lineno)
    return lines


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """Modules of ours that ``name`` imports (the deepest known module of each dotted name)."""
    tree = ast.parse(path.read_text(), str(path))
    skip = _type_checking_lines(tree)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    targets: list[str] = []
    for node in ast.walk(tree):
        if getattr(node, "lineno", None) in skip:
            continue
        if isinstance(node, ast.Import):
            targets += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets += [f"{mod}.{a.name}" for a in node.names] + [mod]
    out: set[str] = set()
    for t in targets:
        parts = t.split(".")
        # every package/module on the way, below the top level (``from x.y import z``
        # names module x.y.z if it exists, else the attribute z of x.y)
        for k in range(2, len(parts) + 1):
            prefix = ".".join(parts[:k])
            if prefix in known and not name.startswith(prefix + ".") and prefix != name:
                out.add(prefix)
        if parts[0] in LAYERS and parts[0] != name.split(".")[0]:
            out.add(parts[0])
    return out


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    known = set(mods)
    return {name: _imports(name, path, known) for name, path in mods.items()}


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state and (c := visit(m)):
                return c
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (c := visit(n)):
            return c
    return None


def test_graph_is_read():
    graph = _graph()
    # a few edges that must be there, so that an empty graph cannot pass
    assert "store.library" in graph["store.ingest._ingest"]
    assert "retarget._body" in graph["retarget._units"]
    assert "analysis" in graph["retarget._body"]
    assert "store.library._writer" in graph["store.library._catalog"]


def test_no_import_cycles():
    cycle = _find_cycle(_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_imports_point_down_the_layers():
    up = [(a, b) for a, targets in _graph().items() for b in targets
          if LAYERS.index(b.split(".")[0]) > LAYERS.index(a.split(".")[0])]
    assert not up, f"imports pointing up the layers analysis <- retarget <- store: {up}"


def test_cycle_finder_finds_cycles():
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
