"""The house of shared/DESIGN.md: imports between armplan's packages point
one way, down to ``scenes``.

    transport ──► planner ──► collision ──► scenes
        └───────► driver ───────────────────► scenes

Every import counts, the lazy ones inside functions too. A new upward import
fails here with the two modules named.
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


def test_every_import_points_down():
    assert upward_imports(REPO) == []


def test_an_upward_import_is_caught_and_named(tmp_path):
    for package in MAY_IMPORT:
        (tmp_path / package).mkdir()
        (tmp_path / package / "__init__.py").write_text("")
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
