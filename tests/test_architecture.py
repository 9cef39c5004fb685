"""The tree shows the design: imports only point down, no module or package is in an import
circle, modules and functions stay small, every public function says what it does.

The import graph is built with :mod:`ast` from every ``import`` in ``canfftune/``, including the
lazy ones inside functions (only ``if TYPE_CHECKING:`` imports are left out: they never run).
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "canfftune"

#: the layers, lowest first; a package (or top-level module) may import only from its own layer
#: or a lower one. ``canfftune`` is the package's ``__init__``.
LAYERS: tuple[frozenset[str], ...] = (
    frozenset({"canfftune", "errors"}),  # the one exception tree
    frozenset({"planning", "identify"}),  # pure math: S-curves and programs; the fit, SI gains
    frozenset({"config", "traces"}),  # profile, [csp], machine files; trace files, atomic writes
    frozenset({"bus"}),  # python-can / canopen set-up, the one SDO exchange, the clock
    frozenset({"drive"}),  # objects, CiA 402, DriveUnits, program table + recorder
    frozenset({"motion"}),  # the MotionPath protocol and its paths (table, CSP)
    frozenset({"workflow"}),  # tune, machine, scan, backup/restore, rollback, report
    frozenset({"cli", "__main__"}),  # one module per command; the only place that prints
)
LAYER_OF = {name: i for i, layer in enumerate(LAYERS) for name in layer}

#: modules may have up to this many lines, functions (with their docstring) this many
MAX_MODULE_LINES = 450
MAX_FUNCTION_LINES = 60
#: justified exceptions: none
LONG_MODULES: dict[str, str] = {}
LONG_FUNCTIONS: dict[str, str] = {}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(ROOT.rglob("*.py"))}
PACKAGES = {m for m, p in MODULES.items() if p.name == "__init__.py"}


def _component(module: str) -> str:
    """``canfftune.drive.units`` -> ``drive``; ``canfftune`` -> ``canfftune``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def _package(module: str) -> str:
    """The package a module belongs to (itself for a package's ``__init__``)."""
    return module if module in PACKAGES else module.rsplit(".", 1)[0]


def _type_checking_only(node: ast.AST, parents: dict[ast.AST, ast.AST]) -> bool:
    while node in parents:
        node = parents[node]
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            return True
    return False


def _resolve(module: str, node: ast.ImportFrom) -> str:
    base = module if module in PACKAGES else module.rsplit(".", 1)[0]
    for _ in range(node.level - 1):
        base = base.rsplit(".", 1)[0]
    if node.level == 0:
        return node.module or ""
    return f"{base}.{node.module}" if node.module else base


@dataclass(frozen=True)
class Edge:
    src: str
    dst: str
    line: int


def _targets(module: str, tree: ast.Module) -> Iterator[tuple[str, int]]:
    parents = {c: p for p in ast.walk(tree) for c in ast.iter_child_nodes(p)}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(module, node)
            names = [
                (f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base, node.lineno)
                for a in node.names
            ]
        else:
            continue
        if _type_checking_only(node, parents):
            continue
        yield from ((n, line) for n, line in names if n.split(".")[0] == "canfftune")


def _edges() -> list[Edge]:
    out = []
    for module, path in MODULES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for dst, line in _targets(module, tree):
            while dst not in MODULES and "." in dst:  # an attribute of a module
                dst = dst.rsplit(".", 1)[0]
            if dst != module:
                out.append(Edge(module, dst, line))
    return out


EDGES = _edges()


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every set of nodes that reach each other (a circle), found by depth-first search."""
    reach: dict[str, set[str]] = {}

    def reachable(v: str) -> set[str]:
        if v not in reach:
            seen: set[str] = set()
            todo = list(graph.get(v, ()))
            while todo:
                w = todo.pop()
                if w not in seen:
                    seen.add(w)
                    todo.extend(graph.get(w, ()))
            reach[v] = seen
        return reach[v]

    nodes = sorted(set(graph) | {w for ws in graph.values() for w in ws})
    circles = {
        frozenset(w for w in nodes if v in reachable(w) and w in reachable(v)) for v in nodes
    }
    return sorted(sorted(c) for c in circles if len(c) > 1)


def test_the_graph_sees_lazy_imports():
    """The test would be blind without these: lazy and relative imports are edges too."""
    assert len(MODULES) > 30 and len(EDGES) > 100
    assert any(e.src.startswith("canfftune.cli") for e in EDGES)


def test_every_package_is_in_a_layer():
    missing = sorted({_component(m) for m in MODULES} - set(LAYER_OF))
    assert not missing, f"add these to LAYERS: {missing}"


def test_no_import_points_up():
    up = [
        f"{e.src} (line {e.line}) imports {e.dst}: layer {LAYER_OF[_component(e.src)]} -> "
        f"{LAYER_OF[_component(e.dst)]}"
        for e in EDGES
        if LAYER_OF[_component(e.dst)] > LAYER_OF[_component(e.src)]
    ]
    assert not up, "\n".join(up)


def test_no_cycle_between_modules():
    graph: dict[str, set[str]] = {}
    for e in EDGES:
        graph.setdefault(e.src, set()).add(e.dst)
    assert not _cycles(graph)


def test_no_cycle_between_packages():
    graph: dict[str, set[str]] = {}
    for e in EDGES:
        a, b = _package(e.src), _package(e.dst)
        # a package importing its own subpackage is the way down, not a circle
        if a != b and not b.startswith(a + "."):
            graph.setdefault(a, set()).add(b)
    assert not _cycles(graph)


def test_the_pure_math_imports_no_drive_or_config():
    pure = [e for e in EDGES if _component(e.src) in ("planning", "identify")]
    bad = [e for e in pure if _component(e.dst) not in ("planning", "identify", "errors")]
    assert not bad, bad


def test_the_simulated_drive_never_imports_canfftune():
    sim = Path(__file__).resolve().parents[1] / "sim"
    for p in sorted(sim.glob("*.py")):
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom) and node.level == 0
                else []
            )
            assert not any(n.split(".")[0] == "canfftune" for n in names), (p, names)


def _functions(
    tree: ast.Module, nested: bool = True
) -> Iterator[tuple[str, ast.FunctionDef | ast.AsyncFunctionDef]]:
    """Functions and methods by dotted name; with ``nested`` also those inside functions."""

    def walk(node: ast.AST, prefix: str) -> Iterator[tuple[str, ast.AST]]:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                yield f"{prefix}{child.name}", child
                if nested or isinstance(child, ast.ClassDef):
                    yield from walk(child, f"{prefix}{child.name}.")
            else:
                yield from walk(child, prefix)

    for name, node in walk(tree, ""):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            yield name, node


@pytest.mark.parametrize("module", sorted(MODULES))
def test_module_and_function_lengths(module):
    path = MODULES[module]
    text = path.read_text(encoding="utf-8")
    n = len(text.splitlines())
    if module not in LONG_MODULES:
        assert n <= MAX_MODULE_LINES, f"{path}: {n} lines"
    long = [
        f"{name} ({f.end_lineno - f.lineno + 1} lines)"
        for name, f in _functions(ast.parse(text))
        if f.end_lineno is not None
        and f.end_lineno - f.lineno + 1 > MAX_FUNCTION_LINES
        and f"{module}:{name}" not in LONG_FUNCTIONS
    ]
    assert not long, f"{path}: {long}"


def _public(name: str) -> bool:
    return all(not part.startswith("_") for part in name.split("."))


@pytest.mark.parametrize("module", sorted(MODULES))
def test_public_functions_are_documented(module):
    tree = ast.parse(MODULES[module].read_text(encoding="utf-8"))
    assert ast.get_docstring(tree), f"{module} has no module docstring"
    bare = [
        name
        for name, f in _functions(tree, nested=False)
        if _public(name) and not ast.get_docstring(f) and not _overrides(f)
    ]
    assert not bare, f"{module}: public functions without a docstring: {bare}"


def _overrides(f: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    """Dunder methods (``__init__`` is documented by its class)."""
    return f.name.startswith("__") and f.name.endswith("__")


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_assert_in_production_code(module):
    tree = ast.parse(MODULES[module].read_text(encoding="utf-8"))
    lines = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Assert)]
    assert not lines, f"{module}: assert at lines {lines} (raise the error that names the cause)"
