"""The import graph of ``certify/``, built from the source with ``ast`` (nothing is imported).

:func:`import_graph` is the graph every structural test here reads: module → the certify
modules it imports, at module top and inside functions alike (both run).  The command line
sits on top of the library: no module outside ``certify.cli`` imports it, and no two modules
import each other, directly or round a longer cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent / "certify"


def module_name(path: Path, root: Path = ROOT) -> str:
    """``certify/cli/__init__.py`` → ``certify.cli``; ``certify/cli/check.py`` → ``certify.cli.check``."""
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST, typing: bool) -> list[ast.Import | ast.ImportFrom]:
    out: list[ast.Import | ast.ImportFrom] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test) and not typing:
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import | ast.ImportFrom):
            out.append(node)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return out


def import_graph(root: Path = ROOT, *, typing: bool = False) -> dict[str, set[str]]:
    """Every module of the package at ``root`` → the modules of that package it imports.

    ``from a.b import c`` is an edge to ``a.b.c`` when that is a module, else to ``a.b``;
    relative imports are resolved.  Imports under ``if TYPE_CHECKING:`` are left out unless
    ``typing`` (they never run).
    """
    package = root.name
    paths = sorted(root.rglob("*.py"))
    modules = {module_name(p, root): p for p in paths}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        is_pkg = path.name == "__init__.py"
        edges: set[str] = set()
        for node in _imports(ast.parse(path.read_text(encoding="utf-8"), str(path)), typing):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                base = node.module or ""
                if node.level:
                    anchor = name.split(".") if is_pkg else name.split(".")[:-1]
                    anchor = anchor[: len(anchor) - (node.level - 1)]
                    base = ".".join([*anchor, base] if base else anchor)
                targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                           for alias in node.names]
            for t in targets:
                if t == package or t.startswith(package + "."):
                    while t not in modules and "." in t:
                        t = t.rsplit(".", 1)[0]
                    if t in modules and t != name:
                        edges.add(t)
        graph[name] = edges
    return graph


def test_graph_sees_the_packages_modules() -> None:
    g = import_graph()
    assert {"certify", "certify.cli", "certify.cli.check", "certify._api"} <= set(g)
    assert "certify._api" in g["certify.cli.check"]
    assert "certify.conditions.registry" in g["certify._api"]


def _in_cli(m: str) -> bool:
    return m == "certify.cli" or m.startswith("certify.cli.")


def test_no_module_outside_the_cli_imports_it() -> None:
    # ``python -m certify`` is the command line's other door
    offenders = {m: sorted(filter(_in_cli, deps)) for m, deps in import_graph(typing=True).items()
                 if not _in_cli(m) and m != "certify.__main__" and any(map(_in_cli, deps))}
    assert offenders == {}, f"library modules importing certify.cli: {offenders}"


def test_the_library_names_no_command_module_by_string() -> None:
    """``importlib.import_module("certify.cli...")`` would hide an edge from the graph."""
    for path in ROOT.rglob("*.py"):
        if _in_cli(module_name(path)):
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                assert not node.value.startswith("certify.cli"), (path, node.value)


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles: strongly connected components of more than one module, or a module
    importing itself (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in graph:
                    continue
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1 or v in graph[v]:
                    out.append(sorted(comp))
    return out


def test_cycle_finder_finds_a_planted_cycle(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg.sub import b\n")
    # hidden in a function: still a cycle
    (pkg / "sub" / "b.py").write_text("def f():\n    from pkg import a\n")
    (pkg / "c.py").write_text("from pkg import a\n")
    assert cycles(import_graph(pkg)) == [["pkg.a", "pkg.sub.b"]]


def test_no_import_cycles() -> None:
    """Imports at module top and inside functions alike: no two modules need each other."""
    assert cycles(import_graph()) == []
