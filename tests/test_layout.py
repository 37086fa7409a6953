"""The package layout (issue 24): imports run one way, from the application down to the model.

Every module of ``cdm_arm`` and ``viewer`` is parsed (its ``ast``, nothing is imported) and
each of its imports, at module level or inside a function, is resolved to the module it
names. The layers are those of the ``cdm_arm`` docstring; a module may import from its own
layer and the layers below, never from one above; the packages import each other without a
cycle, and so do the modules. Imports under ``if TYPE_CHECKING:`` are skipped (they never run).
No module is longer than :data:`MAX_LINES` lines, and each opens with a docstring.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

from .conftest import ROOT

#: Layer of each package (longest prefix wins); the cdm_arm docstring lists the same.
LAYERS: dict[str, int] = {
    "cdm_arm.errors": 0,
    "cdm_arm.names": 0,
    "cdm_arm.notices": 0,
    "cdm_arm.outdir": 0,
    "cdm_arm.atomic": 0,
    "cdm_arm.model": 1,
    "cdm_arm.plant": 2,
    "cdm_arm.signals": 3,
    "cdm_arm.control": 4,
    "cdm_arm.control.tuning": 5,
    "cdm_arm.simulation": 6,
    "cdm_arm.engine": 7,
    "cdm_arm.experiment": 8,
    "cdm_arm.runs": 9,
    "cdm_arm": 9.5,  # the package's own __init__: the public API, gathered from the layers
    "cdm_arm.cli": 10,
    "cdm_arm.cli_support": 10,
    "cdm_arm.scenario_doc": 10,
    "viewer": 10,
}
#: The library: it never imports the application (the CLI) nor the viewer.
LIBRARY_TOP = 9.5


def module_files() -> dict[str, Path]:
    """Module name -> file, for every .py file of cdm_arm/ and viewer/."""
    out = {}
    for top in ("cdm_arm", "viewer"):
        for path in sorted((ROOT / top).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


MODULES = module_files()


def package_of(module: str) -> str:
    """The layer package a module belongs to (the longest prefix in LAYERS)."""
    best = ""
    for name in LAYERS:
        if (module == name or module.startswith(name + ".")) and len(name) > len(best):
            best = name
    assert best, f"{module} is in no layer: add its package to LAYERS (and the docstring)"
    return best


def _type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _walk(node: ast.AST) -> Iterator[ast.AST]:
    """ast.walk without the bodies of ``if TYPE_CHECKING:``."""
    for child in ast.iter_child_nodes(node):
        if isinstance(child, ast.If) and _type_checking(child):
            for other in child.orelse:
                yield other
                yield from _walk(other)
            continue
        yield child
        yield from _walk(child)


def imports_of(module: str) -> list[tuple[int, str]]:
    """(line, imported module) of every import of ``module`` that names a module of ours."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in _walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            # `from pkg import sub`: the submodule, when it is one
            subs = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in MODULES]
            targets = subs or [target]
        else:
            continue
        for t in targets:
            while t and t not in MODULES:  # `import cdm_arm.x.y` -> the deepest module of ours
                t = t.rpartition(".")[0]
            if t and t != module:
                out.append((node.lineno, t))
    return out


EDGES = {m: imports_of(m) for m in MODULES}


def test_every_module_is_in_a_layer() -> None:
    for module in MODULES:
        package_of(module)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_upward_import(module: str) -> None:
    """A module imports from its own layer or below; the library never imports the CLI or
    the viewer."""
    here = LAYERS[package_of(module)]
    bad = [f"{MODULES[module].relative_to(ROOT)}:{line} imports {target} (layer "
           f"{LAYERS[package_of(target)]} > {here})"
           for line, target in EDGES[module] if LAYERS[package_of(target)] > here]
    assert not bad, "\n".join(bad)
    if here <= LIBRARY_TOP:
        for line, target in EDGES[module]:
            assert not target.startswith(("viewer", "cdm_arm.cli")), (module, line, target)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_cycle_between_packages() -> None:
    graph: dict[str, set[str]] = {}
    for module, edges in EDGES.items():
        a = package_of(module)
        graph.setdefault(a, set()).update(
            package_of(t) for _, t in edges if package_of(t) != a)
    assert _cycles(graph) == []


def test_no_cycle_between_modules() -> None:
    graph = {m: {t for _, t in edges} for m, edges in EDGES.items()}
    assert _cycles(graph) == []


def test_the_checks_see_an_upward_import_and_a_cycle() -> None:
    """The walk finds imports inside functions and resolves relative ones (the robust law
    imported the tuner lazily, plant.py and the engine's stepper imported each other)."""
    assert (package_of("cdm_arm.control.tuning"), package_of("cdm_arm.control.astmftsm")) == (
        "cdm_arm.control.tuning", "cdm_arm.control")
    lazy = [t for _, t in EDGES["cdm_arm.plant.flexible"]]
    assert "cdm_arm.plant.compiled_step" in lazy  # imported inside a method
    assert "cdm_arm.control" in [t for _, t in EDGES["cdm_arm.control.tuning.tune"]]  # `from ..`
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


#: The most lines a module of cdm_arm/ or viewer/ may have (issue 24: "no module over about
#: 500 lines"; no exceptions). A module that grows past it is cut along its concepts.
MAX_LINES = 550


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_module_over_the_line_limit(module: str) -> None:
    lines = MODULES[module].read_text(encoding="utf-8").count("\n")
    assert lines <= MAX_LINES, (f"{MODULES[module].relative_to(ROOT)} has {lines} lines, "
                                f"over {MAX_LINES}: split it")


@pytest.mark.parametrize("module", sorted(MODULES))
def test_every_module_opens_with_a_docstring(module: str) -> None:
    """Each file's opening docstring says what it holds."""
    doc = ast.get_docstring(ast.parse(MODULES[module].read_text(encoding="utf-8")))
    assert doc and len(doc.split()) >= 3, f"{MODULES[module].relative_to(ROOT)}: no docstring"

