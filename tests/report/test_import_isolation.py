"""Nothing below agvtrack.report loads matplotlib (issue: a controller needs no plotting stack)."""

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
