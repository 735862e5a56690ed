"""Nothing below agvtrack.report loads matplotlib (issue: a controller needs no plotting stack),
and ``agvtrack --help`` loads none of the heavy stacks its commands use (issue: the help took
4.7-6.5x ``python -c "import numpy"``; see docs/benchmarks.md)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src"


def _loaded_after(code: str) -> list[str]:
    env = {**os.environ, "PYTHONPATH": f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    out = subprocess.run(
        [sys.executable, "-c", code + "\nimport sys\nprint(sorted(m for m in sys.modules))"],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    return eval(out.stdout.strip().splitlines()[-1])  # a list of module names printed above


@pytest.mark.slow
def test_core_packages_import_without_matplotlib() -> None:
    modules = _loaded_after(
        "import agvtrack.fractional, agvtrack.control, agvtrack.sim, agvtrack.experiments.paper\n"
        "import agvtrack.fractional.frequency"
    )
    assert "agvtrack.experiments.paper" in modules  # the imports did run from this tree
    assert [m for m in modules if m.split(".")[0] == "matplotlib"] == []


@pytest.mark.slow
def test_report_modules_do_not_switch_the_backend_at_import() -> None:
    modules = _loaded_after(
        "import matplotlib\n"
        "before = matplotlib.rcParams._get('backend')  # raw value, resolves nothing\n"
        "import agvtrack.report.figures, agvtrack.report.training_plots\n"
        "import agvtrack.report.robustness_plots, agvtrack.report.fractional_plots\n"
        "import agvtrack.report.reproduce, agvtrack.report.html, agvtrack.report.animation\n"
        "after = matplotlib.rcParams._get('backend')\n"
        "assert after is before, (before, after)\n"
    )
    assert "agvtrack.report.reproduce" in modules
    assert "matplotlib.pyplot" not in modules


#: What the command line's help needs none of: each is imported by a command when it runs.
HEAVY_FOR_HELP = ("pydantic", "scipy", "numba", "matplotlib", "numpy", "dask")


def _heavy(modules: list[str]) -> list[str]:
    return [m for m in modules if m.split(".")[0] in HEAVY_FOR_HELP or m == "agvtrack.config"]


@pytest.mark.slow
def test_the_command_line_imports_without_the_heavy_stacks() -> None:
    modules = _loaded_after("import agvtrack.cli")
    assert "agvtrack.cli.train" in modules  # every command registered, from this tree
    assert _heavy(modules) == []


@pytest.mark.slow
@pytest.mark.parametrize("args", [["--help"], ["simulate", "--help"], ["train", "--help"]])
def test_help_renders_without_the_heavy_stacks(args: list[str]) -> None:
    modules = _loaded_after(
        "import sys\n"
        f"sys.argv = ['agvtrack', *{args!r}]\n"
        "from agvtrack.__main__ import main\n"
        "try:\n"
        "    main()\n"
        "except SystemExit as stop:\n"
        "    assert stop.code in (0, None), stop.code\n"
    )
    assert "typer.rich_utils" in modules or "typer.core" in modules  # the help was rendered
    assert _heavy(modules) == []


def test_help_choices_are_the_implementing_modules_names() -> None:
    from agvtrack.cli import _choices
    from agvtrack.control import CONTROLLER_NAMES
    from agvtrack.nn import ALGORITHMS, TRANSFER_FUNCTIONS
    from agvtrack.optim.lm import DAMPING_RULES

    assert _choices.TRAINING_ALGORITHMS == tuple(ALGORITHMS)
    assert _choices.TRANSFER_FUNCTIONS == tuple(TRANSFER_FUNCTIONS)
    assert _choices.DAMPING_RULES == tuple(DAMPING_RULES)
    assert _choices.CONTROLLERS == CONTROLLER_NAMES
    assert set(_choices.CONTROLLER_NEEDS) <= set(CONTROLLER_NAMES)
