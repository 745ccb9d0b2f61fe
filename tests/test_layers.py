"""The layers of docs/architecture.md, checked against the imports the code really makes.

The import graph is read with `ast` from the packages' own source: every ``import`` and
``from … import``, at the top of a module, under ``if TYPE_CHECKING`` or inside a function.
Three rules hold on it:

* a module imports only its own package and the packages of lower layers (`LAYERS`; the two
  packages of the bottom layer import neither each other);
* no import cycle between modules, whatever the depth of the imports;
* no import of a project module inside a function (that is how a cycle is dodged) except
  the few of `FUNCTION_LEVEL`, each with its reason.

Each rule is a function returning its violations, tried on the real tree and on a small
tree made to break it (`test_each_rule_finds_its_violation`).
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

LAYERS: tuple[tuple[str, ...], ...] = (
    ("fmus", "orchestrator"),
    ("cranking",),
    ("estimation",),
    ("testcell",),
    ("diagnosis",),
    ("crank",),
)
"""Bottom to top.  ``fmus``: physics and FMUs; ``orchestrator``: the master, which knows
nothing of batteries (and imports nothing of ``fmus``); ``cranking``: the cranking system
(Model 1/2 wiring, reference, simulation, step check); ``estimation``: records, fits,
stages; ``testcell``: the virtual test cell, which writes ``estimation``'s records;
``diagnosis``: on-board diagnosis on the estimation core and the test cell's start rules;
``crank``: the command line."""

LAYER_LINE = "fmus, orchestrator < cranking < estimation < testcell < diagnosis < crank"
"""`LAYERS` as docs/architecture.md states it (checked: the document stays the truth)."""

FUNCTION_LEVEL: dict[tuple[str, str], str] = {
    ("orchestrator.compiled_step", "orchestrator._step"): (
        "the optional compiled step (Cython, built by build_fmus.py): an ImportError means "
        "the Python step runs instead"
    ),
    ("crank.launch", "crank.cli"): (
        "the command's entry point installs its stop-signal handlers before the 1-3 s of "
        "imports, so that a Ctrl-C during them is one line, not a traceback"
    ),
    ("orchestrator.__main__", "orchestrator.cli"): (
        "python -m orchestrator's entry point, the same: its stop-signal handlers come before "
        "the imports (the package's __init__ loads its exports lazily, PEP 562, for this)"
    ),
}
"""(importer, imported) pairs allowed inside a function, and why.  Not for dodging a cycle."""


@dataclass(frozen=True)
class Import:
    importer: str
    imported: str
    in_function: bool
    line: int


def _modules(root: Path, packages: tuple[str, ...]) -> dict[str, Path | None]:
    """Module name -> source (None for a compiled extension's ``.pyx``, which is not read)."""
    found: dict[str, Path | None] = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
        for path in sorted((root / package).rglob("*.pyx")):
            found[".".join(path.relative_to(root).with_suffix("").parts)] = None
    return found


def _in_functions(tree: ast.AST) -> set[int]:
    inside: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            inside.update(id(sub) for sub in ast.walk(node) if sub is not node)
    return inside


def _targets(node: ast.Import | ast.ImportFrom, package: str) -> Iterator[str]:
    """Full names an import statement may refer to (a module, or a name in a module)."""
    if isinstance(node, ast.Import):
        yield from (alias.name for alias in node.names)
        return
    base = node.module or ""
    if node.level:
        parts = package.split(".")[: len(package.split(".")) - (node.level - 1)]
        base = ".".join([*parts, *([base] if base else [])])
    for alias in node.names:
        yield f"{base}.{alias.name}"


def import_graph(root: Path, packages: tuple[str, ...]) -> list[Import]:
    """Every import between modules of ``packages`` under ``root``."""
    modules = _modules(root, packages)
    edges = []
    for name, path in modules.items():
        if path is None:
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        inside = _in_functions(tree)
        for node in ast.walk(tree):
            if not isinstance(node, ast.Import | ast.ImportFrom):
                continue
            for target in _targets(node, package):
                while target and target not in modules:  # a name in a module: the module
                    target = target.rpartition(".")[0]
                if target and target != name:
                    edges.append(Import(name, target, id(node) in inside, node.lineno))
    return edges


def _layer(module: str, layers: tuple[tuple[str, ...], ...]) -> tuple[int, str]:
    package = module.partition(".")[0]
    for rank, members in enumerate(layers):
        if package in members:
            return rank, package
    raise AssertionError(f"{module}: package {package!r} is in no layer of LAYERS")


def layer_violations(edges: list[Import], layers: tuple[tuple[str, ...], ...]) -> list[str]:
    """Imports of a higher layer, or of another package of the same layer."""
    bad = []
    for e in edges:
        (rank_a, pkg_a), (rank_b, pkg_b) = _layer(e.importer, layers), _layer(e.imported, layers)
        if pkg_a != pkg_b and rank_b >= rank_a:
            bad.append(f"{e.importer}:{e.line} imports {e.imported} (layer {rank_b} >= {rank_a})")
    return bad


def cycles(edges: list[Import]) -> list[frozenset[str]]:
    """The strongly connected sets of more than one module (Tarjan, iteratively)."""
    graph: dict[str, set[str]] = {}
    for e in edges:
        graph.setdefault(e.importer, set()).add(e.imported)
        graph.setdefault(e.imported, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(frozenset(component))
    return found


def function_level(edges: list[Import], allowed: dict[tuple[str, str], str]) -> list[str]:
    """Imports of project modules inside functions that `FUNCTION_LEVEL` does not allow."""
    return [
        f"{e.importer}:{e.line} imports {e.imported} inside a function"
        for e in edges
        if e.in_function and (e.importer, e.imported) not in allowed
    ]


PACKAGES = tuple(p for layer in LAYERS for p in layer)


@pytest.fixture(scope="module")
def edges() -> list[Import]:
    return import_graph(ROOT, PACKAGES)


def test_every_package_is_in_a_layer() -> None:
    packages = {p.parent.name for p in ROOT.glob("*/__init__.py")}
    assert packages == set(PACKAGES), "declare the new package in LAYERS"


def test_architecture_states_the_layers() -> None:
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    assert LAYER_LINE in text
    assert " < ".join(", ".join(layer) for layer in LAYERS) == LAYER_LINE


def test_the_graph_is_read(edges: list[Import]) -> None:
    """Spot checks that the reader sees what the code does (top level, relative, package)."""
    seen = {(e.importer, e.imported) for e in edges}
    assert ("crank.cli", "cranking.simulate") in seen
    assert ("estimation.stage_inputs", "cranking.systems") in seen
    assert ("cranking.simulate", "cranking.artifacts") in seen  # from . import artifacts
    assert ("diagnosis.batch", "diagnosis") in seen  # from . import SENSORS
    assert len(edges) > 300


def test_no_module_imports_a_higher_layer(edges: list[Import]) -> None:
    assert layer_violations(edges, LAYERS) == []


def test_no_import_cycle(edges: list[Import]) -> None:
    assert cycles(edges) == []


def test_no_function_level_project_import(edges: list[Import]) -> None:
    assert function_level(edges, FUNCTION_LEVEL) == []
    used = {(e.importer, e.imported) for e in edges if e.in_function}
    assert set(FUNCTION_LEVEL) - used == set(), "an allowed import is gone: remove it"


def test_each_rule_finds_its_violation(tmp_path: Path) -> None:
    """A tree that breaks each rule once: an upward import, a cycle, a function-level import."""
    files = {
        "low/__init__.py": "",
        "low/a.py": "from high import b\n",  # upward
        "low/c.py": "from . import d\n",  # c <-> d: a cycle
        "low/d.py": "import low.c\n",
        "high/__init__.py": "",
        "high/b.py": "def f():\n    from low import c\n",  # inside a function
        "other/__init__.py": "import low\n",  # same layer as low
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    layers = (("low", "other"), ("high",))
    found = import_graph(tmp_path, ("low", "other", "high"))
    assert layer_violations(found, layers) == [
        "low.a:1 imports high.b (layer 1 >= 0)",
        "other:1 imports low (layer 0 >= 0)",
    ]
    assert cycles(found) == [frozenset({"low.c", "low.d"})]
    assert function_level(found, {}) == ["high.b:2 imports low.c inside a function"]
    assert function_level(found, {("high.b", "low.c"): "why"}) == []
