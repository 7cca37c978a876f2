"""The house of shared/DESIGN.md: imports between armplan's packages point
one way, down to ``scenes``.

    transport ──► planner ──► collision ──► scenes
        └───────► driver ───────────────────► scenes

Every import counts, the lazy ones inside functions too. A new upward import
fails here with the two modules named, and so does a cycle between modules
(a module that, through the modules it imports, imports itself).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

MAY_IMPORT: dict[str, frozenset[str]] = {
    "scenes": frozenset(),
    "collision": frozenset({"scenes"}),
    "planner": frozenset({"scenes", "collision"}),
    "driver": frozenset({"scenes"}),
    "transport": frozenset({"scenes", "collision", "planner", "driver"}),
}


def upward_imports(root: Path) -> list[str]:
    """Every import in ``root``'s packages that its layer does not allow."""
    found = []
    for package, allowed in MAY_IMPORT.items():
        for path in sorted((root / package).rglob("*.py")):
            module = ".".join(path.relative_to(root).with_suffix("").parts)
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Import):
                    targets = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    targets = [node.module]
                else:
                    continue
                for target in targets:
                    top = target.split(".")[0]
                    if top in MAY_IMPORT and top != package and top not in allowed:
                        found.append(
                            f"{module} (line {node.lineno}) imports {target}: "
                            f"{package} may import only {sorted(allowed) or 'nothing of ours'}"
                        )
    return found


def _module_imports(root: Path) -> dict[str, set[str]]:
    """Module -> the modules of ours it imports (``from a import b`` names
    module ``a.b`` when that is a module, else ``a``), lazy imports too."""
    modules = {".".join(path.relative_to(root).with_suffix("").parts).removesuffix(".__init__"):
               path for package in MAY_IMPORT for path in sorted((root / package).rglob("*.py"))}
    graph: dict[str, set[str]] = {}
    for module, path in modules.items():
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets |= {alias.name for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                targets |= {f"{node.module}.{alias.name}" if f"{node.module}.{alias.name}"
                            in modules else node.module for alias in node.names}
        graph[module] = {t for t in targets if t in modules and t != module}
    return graph


def module_cycles(root: Path) -> list[list[str]]:
    """Every set of modules that import each other in a loop (Tarjan's
    strongly connected components of more than one module), sorted."""
    graph = _module_imports(root)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(module: str) -> None:
        index[module] = low[module] = len(index)
        stack.append(module)
        for target in sorted(graph[module]):
            if target not in index:
                visit(target)
                low[module] = min(low[module], low[target])
            elif target in stack:
                low[module] = min(low[module], index[target])
        if low[module] == index[module]:
            component = []
            while True:
                member = stack.pop()
                component.append(member)
                if member == module:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for module in sorted(graph):
        if module not in index:
            visit(module)
    return sorted(cycles)


def test_no_module_imports_itself_through_others():
    assert module_cycles(REPO) == []


def _empty_packages(root: Path) -> None:
    for package in MAY_IMPORT:
        (root / package).mkdir()
        (root / package / "__init__.py").write_text("")


def test_a_module_cycle_is_caught_and_named(tmp_path):
    _empty_packages(tmp_path)
    (tmp_path / "planner" / "a.py").write_text("from planner.b import f\n")
    (tmp_path / "planner" / "b.py").write_text("def f():\n    from planner import c\n")
    (tmp_path / "planner" / "c.py").write_text("import planner.a\n")
    (tmp_path / "planner" / "d.py").write_text("from planner.a import x\n")  # into it, not in it
    assert module_cycles(tmp_path) == [["planner.a", "planner.b", "planner.c"]]


def test_every_import_points_down():
    assert upward_imports(REPO) == []


def test_an_upward_import_is_caught_and_named(tmp_path):
    _empty_packages(tmp_path)
    (tmp_path / "scenes" / "model.py").write_text("def f():\n    from planner.plan import P\n")
    (tmp_path / "driver" / "bus.py").write_text("import transport.keys\nfrom scenes import x\n")
    assert upward_imports(tmp_path) == [
        "scenes.model (line 2) imports planner.plan: scenes may import only nothing of ours",
        "driver.bus (line 1) imports transport.keys: driver may import only ['scenes']",
    ]


@pytest.mark.parametrize("package", sorted(MAY_IMPORT))
def test_each_package_says_what_lives_there_and_what_it_may_import(package):
    doc = ast.get_docstring(ast.parse((REPO / package / "__init__.py").read_text()))
    assert doc, f"{package}/__init__.py has no docstring"
    assert "May import" in doc, f"{package}/__init__.py does not say what it may import"
    for other in MAY_IMPORT[package]:
        assert other in doc.split("May import", 1)[1], (package, other)
