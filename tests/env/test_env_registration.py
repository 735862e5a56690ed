"""``gymnasium.make("agvtrack/Tracking-v0")`` after a plain ``import agvtrack``, in either import
order, while ``import agvtrack`` and ``agvtrack --help`` import no Gymnasium.

Each case runs in a fresh interpreter: the point is what an import does to ``sys.modules`` and
to Gymnasium's registry, which this test process has long since filled.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("gymnasium")

SRC = Path(__file__).resolve().parents[2] / "src"


def run_python(code: str) -> subprocess.CompletedProcess[str]:
    """Run ``code`` in a fresh interpreter on this tree's sources; it must succeed."""
    env = {**os.environ, "PYTHONPATH": f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=1800
    )
    assert out.returncode == 0, out.stdout + out.stderr
    return out


def test_make_works_after_a_plain_import_that_imports_no_gymnasium() -> None:
    out = run_python(
        "import sys\n"
        "import agvtrack\n"
        f"assert agvtrack.__file__.startswith({str(SRC)!r}), agvtrack.__file__\n"
        "assert 'gymnasium' not in sys.modules\n"
        "assert 'agvtrack.env' not in sys.modules\n"
        "import gymnasium\n"
        "assert 'agvtrack.env' not in sys.modules  # registered by name, loaded on make\n"
        "env = gymnasium.make('agvtrack/Tracking-v0', voltage_limit=24.0)\n"
        "obs, info = env.reset(seed=0)\n"
        "print(type(env.unwrapped).__module__, obs.shape)\n"
        "vec = gymnasium.make_vec('agvtrack/Tracking-v0', num_envs=3,\n"
        "                         vectorization_mode='vector_entry_point')\n"
        "obs, info = vec.reset(seed=0)\n"
        "print(type(vec.unwrapped).__name__, obs.shape)\n"
    ).stdout
    first, second = out.splitlines()[-2:]
    assert first.startswith("agvtrack.env.tracking (")
    assert second.startswith("TrackingVectorEnv (3, ")


def test_make_works_when_gymnasium_was_imported_first() -> None:
    out = run_python(
        "import gymnasium\n"
        "import agvtrack\n"
        "env = gymnasium.make('agvtrack/Tracking-v0')\n"
        "print(type(env.unwrapped).__name__)\n"
        "import agvtrack.env\n"
        "print(agvtrack.env.ENV_ID in gymnasium.registry)\n"
    )
    assert out.stdout.split() == ["TrackingEnv", "True"]
    assert "Overriding environment" not in out.stderr  # registered once


def test_the_command_line_help_imports_no_gymnasium() -> None:
    out = run_python(
        "import sys\n"
        "from agvtrack.__main__ import main\n"
        "sys.argv = ['agvtrack', '--help']\n"
        "try:\n"
        "    main()\n"
        "except SystemExit as exit:\n"
        "    assert exit.code in (0, None), exit.code\n"
        "print('gymnasium' in sys.modules, 'agvtrack.cli' in sys.modules)\n"
    ).stdout
    assert out.split()[-2:] == ["False", "True"]
