"""The package's import graph has no cycle: every module's imports of detgn modules, read from its source
(module level, inside functions, and under ``if TYPE_CHECKING:``), never lead back to it.

An import inside a function or under ``TYPE_CHECKING`` is an edge like any other: moving an import there
hides a cycle from Python, not from the reader. The CLI's imports inside its ``run_*`` functions (which
keep torch out of ``detgn --help``) are edges too, and close no cycle because nothing imports the CLI but
``python -m detgn``. The implicit import of a module's parent packages is not an edge (a package's
``__init__`` that re-exports its modules would otherwise close a cycle with each of them).
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"


@dataclass(frozen=True)
class Edge:
    """``importer`` imports ``imported`` (both dotted module names) at ``path:line``; ``kind``: where the
    import statement is (``module``, ``function`` or ``type_checking``)."""

    importer: str
    imported: str
    kind: str
    path: Path
    line: int

    def __str__(self) -> str:
        return f"{self.importer} -> {self.imported} ({self.kind}, {self.path.name}:{self.line})"


def module_names(src: Path, package: str) -> dict[str, Path]:
    """``{dotted name: file}`` of every module of ``package`` under ``src``."""
    out = {}
    for path in sorted((src / package).rglob("*.py")):
        parts = path.relative_to(src).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(node: ast.AST, kind: str) -> Iterator[tuple[ast.Import | ast.ImportFrom, str]]:
    """Every import statement under ``node`` with where it is: a function body makes it ``function``, an
    ``if TYPE_CHECKING:`` body at module level ``type_checking``."""
    for child in ast.iter_child_nodes(node):
        if isinstance(child, ast.Import | ast.ImportFrom):
            yield child, kind
        elif isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            yield from _imports(child, "function")
        elif isinstance(child, ast.If) and _type_checking(child.test):
            for stmt in child.body:
                yield from _imports(ast.Module([stmt], []), "type_checking" if kind == "module" else kind)
            for stmt in child.orelse:
                yield from _imports(ast.Module([stmt], []), kind)
        else:
            yield from _imports(child, kind)


def import_edges(src: Path, package: str = "detgn") -> list[Edge]:
    """The imports of ``package``'s modules (under ``src``) of its own modules, one edge per imported
    name: ``from a.b import c`` is an edge to ``a.b.c`` when that is a module, else to ``a.b``."""
    modules = module_names(src, package)

    def resolve(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    edges = []
    for module, path in modules.items():
        here = module if path.name == "__init__.py" else module.rpartition(".")[0]
        for stmt, kind in _imports(ast.parse(path.read_text(), str(path)), "module"):
            if isinstance(stmt, ast.Import):
                targets = [a.name for a in stmt.names]
            else:
                base = stmt.module or ""
                if stmt.level:  # relative: ``from ..x import y``
                    up = here.split(".")[: len(here.split(".")) - stmt.level + 1]
                    base = ".".join([*up, *([base] if base else [])])
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in stmt.names]
            for target in targets:
                if target.split(".")[0] != package:
                    continue
                imported = resolve(target)
                if imported is not None and imported != module:
                    edges.append(Edge(module, imported, kind, path, stmt.lineno))
    return edges


def import_cycles(edges: list[Edge]) -> list[list[Edge]]:
    """The edges inside each set of modules that import one another in a circle (the strongly connected
    components of more than one module, Tarjan's algorithm), each sorted; ``[]``: no cycle."""
    graph: dict[str, set[str]] = {}
    for e in edges:
        graph.setdefault(e.importer, set()).add(e.imported)
        graph.setdefault(e.imported, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    components: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                components.append(component)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return [
        sorted((e for e in edges if e.importer in c and e.imported in c), key=str)
        for c in sorted(components, key=min)
    ]


def test_the_package_has_no_import_cycle() -> None:
    edges = import_edges(SRC)
    assert len({e.importer for e in edges}) > 50  # the whole package was read
    cycles = import_cycles(edges)
    report = "\n\n".join("\n".join(str(e) for e in cycle) for cycle in cycles)
    assert not cycles, f"import cycles (move the shared type to the module that owns it):\n{report}"


def test_no_module_imports_the_cli() -> None:
    """Configs that other modules need live in detgn.config; the CLI only parses and dispatches."""
    importers = {e.importer for e in import_edges(SRC) if e.imported == "detgn.cli"}
    assert importers == {"detgn.__main__"}


def _package(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / "pkg" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


@pytest.mark.parametrize(
    ("b_imports_a", "kind"),
    [
        ("from pkg.a import X\n", "module"),
        ("def f():\n    from pkg import a\n", "function"),
        ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .a import X\n", "type_checking"),
    ],
)
def test_a_cycle_is_found_wherever_its_import_hides(tmp_path: Path, b_imports_a: str, kind: str) -> None:
    src = _package(tmp_path, {"__init__.py": "", "a.py": "from pkg.b import Y\nX = 1\n", "b.py": b_imports_a})
    (cycle,) = import_cycles(import_edges(src, "pkg"))
    assert [(e.importer, e.imported, e.kind) for e in cycle] == [
        ("pkg.a", "pkg.b", "module"),
        ("pkg.b", "pkg.a", kind),
    ]


def test_parent_packages_and_outside_modules_are_no_edges(tmp_path: Path) -> None:
    src = _package(
        tmp_path,
        {
            "__init__.py": "from pkg.sub.c import Z\n",
            "sub/__init__.py": "",
            "sub/c.py": "import numpy\nfrom pkg.sub import d\nZ = d.W\n",
            "sub/d.py": "import os.path\nW = 2\n",
        },
    )
    edges = import_edges(src, "pkg")
    assert [(e.importer, e.imported) for e in edges] == [("pkg", "pkg.sub.c"), ("pkg.sub.c", "pkg.sub.d")]
    assert import_cycles(edges) == []
