"""The examples in the package's docstrings run and show what they print.

Every module of ``src/agvtrack`` whose source holds a ``>>>`` prompt is found here, so an
example added to a new module runs without an edit to this file. Examples marked
``# doctest: +SKIP`` (ones that need a run folder or an environment built elsewhere) are
parsed but not run.
"""

from __future__ import annotations

import doctest
import importlib
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "agvtrack"

#: Optional extras a module's examples import, beyond what the module itself needs.
EXTRAS_OF_EXAMPLES: dict[str, tuple[str, ...]] = {
    "agvtrack.env.policy": ("gymnasium",),
    "agvtrack.export.onnx": ("onnx", "onnxruntime"),
    "agvtrack.export.control": ("control.statesp",),  # not "control": tests/control
}


def _modules_with_examples() -> list[str]:
    names = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if ">>>" in path.read_text(encoding="utf-8"):
            parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            names.append(".".join(parts))
    return names


MODULES = _modules_with_examples()


def test_the_modules_with_examples_are_found() -> None:
    # the search itself works: modules known to carry examples are among those found
    assert {"agvtrack.metrics", "agvtrack.fractional.oustaloup", "agvtrack.sim.scenario"} <= set(
        MODULES
    )


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name: str) -> None:
    for extra in EXTRAS_OF_EXAMPLES.get(name, ()):
        pytest.importorskip(extra)
    module = importlib.import_module(name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(
        optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, verbose=False
    )
    tests = finder.find(module, name)
    assert sum(len(test.examples) for test in tests) > 0, f"no examples found in {name}"
    for test in tests:
        runner.run(test)
    results = runner.summarize(verbose=False)
    assert results.failed == 0, f"{results.failed} of {results.attempted} examples failed in {name}"
