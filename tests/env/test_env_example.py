"""examples/env_policy.py --quick: the walk-through CI runs, writing nothing."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

# slow: the example script in a fresh interpreter
pytestmark = pytest.mark.slow

pytest.importorskip("gymnasium")

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "env_policy.py"


def test_example_quick_reproduces_simulate_and_writes_nothing(tmp_path):
    env = dict(os.environ)
    src = str(Path(__file__).resolve().parents[2] / "src")
    env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run(
        [sys.executable, str(EXAMPLE), "--quick"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    rows = [line.split() for line in out.stdout.splitlines()[1:]]
    assert len(rows) == 2
    for row in rows:
        samples, difference = int(row[-3]), float(row[-2])
        assert samples == 501 and difference == 0.0
    assert list(tmp_path.iterdir()) == []
