"""The package's shape: imports point down the layers, no cycle, no function over 150 lines.

Every import counts, function-local and ``TYPE_CHECKING`` ones too: a deferred import still
ties the two modules together. The layers are those of ``docs/architecture.md``.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "agvtrack"

#: Top to bottom; an import may point to its own layer or one below it, never above.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("cli", "__main__"),
    ("app",),
    ("report",),
    ("experiments",),
    ("config", "tuning"),
    ("export",),
    ("env",),
    ("sim",),
    ("control",),
    ("nn", "optim"),
    (
        "vehicle",
        "trajectory",
        "metrics",
        "fractional",
        "io",
        "_validate",
        "errors",
        "defaults",
        "stats",
        "progress",
        "_interrupts",
        "workers",
        "_env_registration",
    ),
)
LONGEST_FUNCTION = 150  # lines, decorators excluded, docstring included


@dataclass(frozen=True)
class Import:
    """One import: the importing file (relative to the package) and the module it loads."""

    source: str
    module: str  # dotted, e.g. "agvtrack.control.base"
    line: int

    @property
    def source_package(self) -> str:
        return _top(self.source)

    @property
    def target_package(self) -> str:
        parts = self.module.split(".")
        return parts[1] if len(parts) > 1 else ""


def _top(relative: str) -> str:
    """``sim/kernels.py`` -> ``sim``; ``config.py`` -> ``config``."""
    return relative.split("/")[0].removesuffix(".py")


def _is_module(dotted: str) -> bool:
    path = PACKAGE.parent.joinpath(*dotted.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def _sources() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def _dotted(path: Path) -> list[str]:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return parts[:-1] if parts[-1] == "__init__" else parts


def _imported_modules(path: Path, node: ast.Import | ast.ImportFrom) -> Iterator[str]:
    if isinstance(node, ast.Import):
        yield from (alias.name for alias in node.names)
        return
    if node.level:  # relative: resolve against the importing module's package
        package = _dotted(path) if path.name == "__init__.py" else _dotted(path)[:-1]
        base = package[: len(package) - (node.level - 1)]
        module = ".".join(base + ([node.module] if node.module else []))
    else:
        module = node.module or ""
    yield module
    for alias in node.names:  # `from agvtrack.control import pid` loads a module too
        if _is_module(f"{module}.{alias.name}"):
            yield f"{module}.{alias.name}"


@cache
def imports() -> tuple[Import, ...]:
    """Every import of an ``agvtrack`` module in the package, wherever it stands."""
    found = []
    for path in _sources():
        relative = path.relative_to(PACKAGE).as_posix()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import | ast.ImportFrom):
                for module in _imported_modules(path, node):
                    if module == "agvtrack" or module.startswith("agvtrack."):
                        found.append(Import(relative, module, node.lineno))
    return tuple(found)


def package_graph() -> dict[str, set[str]]:
    """Subpackage (or top-level module) -> the others it imports."""
    graph: dict[str, set[str]] = {}
    for item in imports():
        source, target = item.source_package, item.target_package
        if target and target != source and source != "__init__":
            graph.setdefault(source, set()).add(target)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one member (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for other in sorted(graph.get(node, ())):
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    nodes = set(graph) | {t for targets in graph.values() for t in targets}
    for node in sorted(nodes):
        if node not in index:
            visit(node)
    return found


def _offending(source_package: str, forbidden: tuple[str, ...]) -> list[str]:
    return sorted(
        f"{item.source}:{item.line} imports {item.module}"
        for item in imports()
        if item.source_package == source_package and item.target_package in forbidden
    )


# ------------------------------------------------------------------ the checker itself
def test_the_checker_sees_function_local_and_type_checking_imports(tmp_path: Path) -> None:
    source = (
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from agvtrack.sim import SimResult\n"
        "def f():\n    from agvtrack.report import html\n    import agvtrack.control.pid\n"
    )
    path = PACKAGE / "fractional" / "probe.py"  # never written: parsed from `source`
    nodes = [n for n in ast.walk(ast.parse(source)) if isinstance(n, ast.Import | ast.ImportFrom)]
    modules = [m for node in nodes for m in _imported_modules(path, node) if "agvtrack" in m]
    assert modules == [
        "agvtrack.sim",
        "agvtrack.report",
        "agvtrack.report.html",
        "agvtrack.control.pid",
    ]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_every_package_has_a_layer() -> None:
    layered = {name for layer in LAYERS for name in layer}
    present = {_top(p.relative_to(PACKAGE).as_posix()) for p in _sources()} - {"__init__"}
    assert present - layered == set(), "add the new package to LAYERS and docs/architecture.md"


# ------------------------------------------------------------------ the shape
def test_the_package_graph_has_no_cycle() -> None:
    assert cycles(package_graph()) == []


def test_imports_point_down_the_layers() -> None:
    level = {name: i for i, layer in enumerate(LAYERS) for name in layer}
    upward = sorted(
        f"{item.source}:{item.line} imports {item.module}"
        for item in imports()
        if item.source_package in level
        and item.target_package in level
        and level[item.target_package] < level[item.source_package]
    )
    assert upward == []


def test_sim_imports_no_concrete_controller() -> None:
    concrete = sorted(
        f"{item.source}:{item.line} imports {item.module}"
        for item in imports()
        if item.source_package == "sim"
        and item.target_package == "control"
        and item.module != "agvtrack.control.base"
    )
    assert concrete == []


def test_the_scenario_imports_only_the_controller_protocol() -> None:
    scenario = [i for i in imports() if i.source == "sim/scenario.py"]
    controls = {i.module for i in scenario if i.target_package == "control"}
    assert controls == {"agvtrack.control.base"}
    assert {i.target_package for i in scenario} <= {"control", "sim", "trajectory", "vehicle"}


def test_experiments_import_no_report_and_no_app() -> None:
    assert _offending("experiments", ("report", "app")) == []


def test_config_imports_no_experiments() -> None:
    assert _offending("config", ("experiments", "report", "app", "cli")) == []


def test_the_core_imports_nothing_above_it() -> None:
    core = LAYERS[-1]
    for package in core:
        above = tuple(name for layer in LAYERS[:-1] for name in layer)
        assert _offending(package, above) == [], package


def _long_functions(path: Path) -> list[str]:
    long = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            length = node.end_lineno - node.lineno + 1
            if length > LONGEST_FUNCTION:
                long.append(f"{node.name} ({length} lines)")
    return long


@pytest.mark.parametrize("path", _sources(), ids=lambda path: path.relative_to(PACKAGE).as_posix())
def test_no_function_is_over_150_lines(path: Path) -> None:
    assert _long_functions(path) == []
