"""The experiment's place in the package graph: stages below the report and the application."""

from __future__ import annotations

import ast
from pathlib import Path

import agvtrack

SRC = Path(agvtrack.__file__).resolve().parent


def _imported_modules(path: Path) -> set[str]:
    """Every module ``path`` imports, function-local and TYPE_CHECKING imports included."""
    modules: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            modules |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            modules.add(node.module)
            modules |= {f"{node.module}.{alias.name}" for alias in node.names}
    return modules


def test_experiments_import_neither_the_report_nor_the_application() -> None:
    upward = {
        f"{path.relative_to(SRC)}: {module}"
        for path in (SRC / "experiments").rglob("*.py")
        for module in _imported_modules(path)
        if module.split(".")[:2] in (["agvtrack", "report"], ["agvtrack", "app"])
    }
    assert upward == set()


def test_the_scheduler_imports_nothing_of_agvtrack() -> None:
    # below every layer: anyone may import it
    assert {m for m in _imported_modules(SRC / "workers.py") if m.startswith("agvtrack")} == set()


def test_no_function_of_the_reproduce_pipeline_is_over_150_lines() -> None:
    files = [
        "experiments/paper.py",
        "report/figures.py",
        "report/reproduce.py",
        "cli/reproduce.py",
        "app/reproduce.py",
        "workers.py",
    ]
    long = {
        f"{name}: {node.name} ({node.end_lineno - node.lineno + 1} lines)"
        for name in files
        for node in ast.walk(ast.parse((SRC / name).read_text(encoding="utf-8")))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno - node.lineno + 1 > 150
    }
    assert long == set()
