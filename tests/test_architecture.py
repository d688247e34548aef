"""The house, checked on the source without importing it (docs/architecture.md): imports run one
way between the layers, the import graph has no circle, and no module outgrows about 600 lines."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "selfcontact_retarget"
PACKAGE_DIR = ROOT / PACKAGE

MAX_LINES = 600
"""The most lines a module may have."""

LAYERS: dict[str, frozenset[str]] = {
    "core.conventions": frozenset(),
    "core.compiled": frozenset(),
    "core.folded_log": frozenset(),
    "core.kernels": frozenset({"core.conventions", "core.compiled"}),
    "core.geometry": frozenset({"core.conventions", "core.compiled", "core.kernels"}),
    "core.model": frozenset({"core.conventions", "core.compiled", "core.kernels",
                             "core.geometry"}),
    "core.formats": frozenset({"core.conventions", "core.compiled", "core.kernels",
                               "core.geometry", "core.model"}),
    "core.retarget": frozenset({"core.conventions", "core.compiled", "core.kernels",
                                "core.geometry", "core.model", "core.formats"}),
    "calibration": frozenset({"core", "devices"}),
    "simulation": frozenset({"core"}),
    "devices": frozenset({"core", "simulation"}),
    "production": frozenset({"core", "calibration", "simulation", "devices"}),
}
"""What each layer may import of the project (a layer may always import itself). Any layer may
import ``version`` and ``core.folded_log``; ``blender``, ``cli`` and the package's other top
modules sit on top and may import anything."""

ANYWHERE = frozenset({"version", "core.folded_log"})


def module_name(path: Path, root: Path = PACKAGE_DIR) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules(root: Path = PACKAGE_DIR) -> dict[str, Path]:
    return {module_name(p, root): p for p in sorted(root.rglob("*.py"))}


def imports_of(path: Path, modules: dict[str, Path], root: Path = PACKAGE_DIR) -> set[str]:
    """The project modules ``path`` imports anywhere in it (lazy imports inside functions
    included): ``from a import b`` names module ``a.b`` where that is a module, else ``a``."""
    name = module_name(path, root)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name in modules)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                if f"{target}.{alias.name}" in modules:
                    found.add(f"{target}.{alias.name}")
                elif target in modules:
                    found.add(target)
    found.discard(name)
    return found


def import_graph(root: Path = PACKAGE_DIR) -> dict[str, set[str]]:
    modules = project_modules(root)
    return {name: imports_of(path, modules, root) for name, path in modules.items()}


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def layer_of(module: str) -> str | None:
    """The longest key of :data:`LAYERS` that ``module`` (without the package prefix) is in."""
    inner = module.removeprefix(PACKAGE + ".")
    best = None
    for layer in LAYERS:
        if (inner == layer or inner.startswith(layer + ".")) and (best is None
                                                                  or len(layer) > len(best)):
            best = layer
    return best


def layer_breaches(graph: dict[str, set[str]]) -> list[str]:
    breaches = []
    for module, imported in sorted(graph.items()):
        layer = layer_of(module)
        if layer is None:
            continue
        for other in sorted(imported):
            inner = other.removeprefix(PACKAGE + ".")
            allowed = LAYERS[layer] | {layer} | ANYWHERE
            if inner == PACKAGE or not any(inner == a or inner.startswith(a + ".")
                                           for a in allowed):
                breaches.append(f"{module} imports {other}")
    return breaches


def test_the_import_graph_has_no_circle() -> None:
    assert circles(import_graph()) == []


def test_imports_run_one_way_between_the_layers() -> None:
    assert layer_breaches(import_graph()) == []


def _line_count(path: Path) -> int:
    return len(path.read_text(encoding="utf-8").splitlines())


@pytest.mark.parametrize("path", sorted(PACKAGE_DIR.rglob("*.py")),
                         ids=lambda p: str(p.relative_to(PACKAGE_DIR)))
def test_no_module_outgrows_the_limit(path: Path) -> None:
    relative = path.relative_to(PACKAGE_DIR).as_posix()
    assert _line_count(path) <= MAX_LINES, (
        f"{relative} has {_line_count(path)} lines (at most {MAX_LINES}): split it by stage or "
        "by kind")


def _write(root: Path, files: dict[str, str]) -> Path:
    for relative, text in files.items():
        path = root / PACKAGE / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    return root / PACKAGE


def test_the_checks_catch_a_circle_and_an_upward_import(tmp_path: Path) -> None:
    root = _write(tmp_path, {
        "__init__.py": "",
        "core/__init__.py": "",
        "core/model/__init__.py": "",
        "core/model/a.py": "from . import b\n",
        "core/model/b.py": "def f():\n    from .a import x\n",
        "core/geometry/__init__.py": "",
        "core/geometry/c.py": "from ..model.a import y\n",
    })
    graph = import_graph(root)
    assert circles(graph) == [[f"{PACKAGE}.core.model.a", f"{PACKAGE}.core.model.b"]]
    assert layer_breaches(graph) == [
        f"{PACKAGE}.core.geometry.c imports {PACKAGE}.core.model.a"]
