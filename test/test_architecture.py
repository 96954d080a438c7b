"""The package's layout: layers import only downwards, no import cycles, cohesive files.

The import graph is read from the sources (every ``import``, also those inside
functions), so a lazy import that hides a cycle or an upward dependency fails
here too.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

SRC = pathlib.Path(__file__).resolve().parents[1] / "src"
PKG = SRC / "pbctune"

#: The layers in data-flow order. A module may import from its own subpackage and from lower layers.
LAYERS = [
    ("pbctune._errors", "pbctune._config", "pbctune._version"),
    ("pbctune._util", "pbctune._rigorous"),
    ("pbctune._loop",),
    ("pbctune.models",),
    ("pbctune._simulate",),
    ("pbctune._certify",),
    ("pbctune._tune", "pbctune._interop"),
    ("pbctune._paper", "pbctune._sweep"),
    ("pbctune.cli",),
    ("pbctune",),
]


def _module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, pathlib.Path]:
    return {_module_name(p): p for p in PKG.rglob("*.py")}


def _unit(mod: str) -> str:
    """The layer unit of a module: its top-level subpackage (or the module itself)."""
    parts = mod.split(".")
    return ".".join(parts[:2]) if len(parts) > 1 else mod


def _layer(mod: str) -> int:
    unit = _unit(mod)
    for i, names in enumerate(LAYERS):
        if unit in names:
            return i
    raise AssertionError(f"module {mod} belongs to no layer: add its subpackage to LAYERS in {__file__}")


def _imports(mod: str, path: pathlib.Path, modules: dict[str, pathlib.Path]) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    package = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "pbctune"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "pbctune":
                continue
            for a in node.names:  # `from . import models` imports a module
                sub = f"{target}.{a.name}"
                out.add(sub if sub in modules else target)
    return {m for m in out if m in modules and m != mod}


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    modules = _modules()
    return {m: _imports(m, p, modules) for m, p in modules.items()}


def test_every_module_has_a_layer(graph):
    for mod in graph:
        _layer(mod)


def test_no_upward_or_sideways_imports(graph):
    bad = []
    for mod, deps in graph.items():
        for dep in deps:
            if _unit(dep) == _unit(mod) or mod == "pbctune":
                continue
            if _layer(dep) >= _layer(mod):
                bad.append(f"{mod} (layer {_layer(mod)}) imports {dep} (layer {_layer(dep)})")
    assert not bad, "imports that go up or sideways:\n" + "\n".join(sorted(bad))


def test_no_import_cycles(graph):
    # Tarjan's strongly connected components; any component of size > 1 is a cycle.
    index, low, stack, on, comps = {}, {}, [], set(), []

    def visit(v, counter=[0]):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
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
            comps.append(comp)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    cycles = [sorted(c) for c in comps if len(c) > 1]
    assert not cycles, f"import cycles: {cycles}"


def test_the_graph_reader_sees_lazy_and_relative_imports(tmp_path):
    # The reader must not be blind: it resolves relative imports and sees imports inside functions.
    modules = _modules()
    src = "from .._loop import _pid\n\ndef f():\n    from ._rates import _Mu\n    import pbctune._util._linalg\n"
    p = tmp_path / "fake.py"
    p.write_text(src)
    deps = _imports("pbctune._certify._fake", p, modules)
    assert deps == {"pbctune._loop._pid", "pbctune._certify._rates", "pbctune._util._linalg"}


def test_files_are_cohesive():
    long = {str(p.relative_to(SRC)): n for p in PKG.rglob("*.py") if (n := len(p.read_text().splitlines())) > 600}
    assert not long, f"files over 600 lines (split them by concept): {long}"


#: The most lines of code (the docstring not counted) one function may have.
MAX_FUNCTION_LINES = 120


def _function_lengths(tree):
    """``(name, first line, code lines)`` of every function in a module's syntax tree."""
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            has_doc = isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant)
            first = body[1] if has_doc and len(body) > 1 else body[0]
            yield node.name, node.lineno, node.end_lineno - first.lineno + 1


def test_functions_are_short():
    long = {
        f"{p.relative_to(SRC)}:{line} {name}": n
        for p in PKG.rglob("*.py")
        for name, line, n in _function_lengths(ast.parse(p.read_text()))
        if n > MAX_FUNCTION_LINES
    }
    assert not long, f"functions over {MAX_FUNCTION_LINES} code lines (split them by step): {long}"


def test_the_length_reader_skips_docstrings_and_sees_methods():
    src = 'class A:\n    def f(self):\n        """Doc\n\n        more."""\n        x = 1\n        return x\n'
    assert list(_function_lengths(ast.parse(src))) == [("f", 2, 2)]
