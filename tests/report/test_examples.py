"""The examples run as a user runs them, and write nothing into docs/ unless told to."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from agvtrack.io import read_json

# slow: the examples' walk-throughs, end to end
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"


def _run(script: str, *args: str, cwd: Path) -> str:
    env = {
        **os.environ,
        "PYTHONPATH": f"{ROOT / 'src'}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
    }
    done = subprocess.run(
        [sys.executable, str(EXAMPLES / script), *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


def test_walkthrough_quick_writes_a_sane_run_folder(tmp_path: Path) -> None:
    out = tmp_path / "walk"
    stdout = _run("walkthrough.py", "--quick", "--out", str(out), cwd=tmp_path)
    assert "pid_tuned" in stdout
    for name in ("report.html", "metrics.json", "path.png", "errors.png", "walkthrough.gif"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    metrics = read_json(out / "metrics.json", kind="walkthrough")
    controllers = metrics["controllers"]
    assert list(controllers) == ["pid", "fopid", "pid_tuned", "nn"]
    for name, m in controllers.items():
        assert not m["diverged"], name
        assert all(np.isfinite(v) for k, v in m.items() if k != "diverged"), name
    # the search starts from the shipped gains and keeps its best point: never worse
    tuning = metrics["tuning"]
    assert tuning["cost"] <= tuning["start_cost"]
    assert tuning["history"] == sorted(tuning["history"], reverse=True)
    # LM lowered both networks' training error, and the network imitates its teacher on the
    # circle (one seed, nominal plant): heading and position RMSE within 5 % of the FOPID's
    for net in metrics["training"].values():
        assert net["perf_last"] < net["perf_first"]
    for key in ("heading_rmse", "position_rmse"):
        fopid, nn = controllers["fopid"][key], controllers["nn"][key]
        assert abs(nn - fopid) <= 0.05 * fopid, (key, nn, fopid)
    # a 10 s circle at 10 ms, every 50th sample: frames at samples 0, 50, ..., 1000
    with Image.open(out / "walkthrough.gif") as gif:
        assert gif.n_frames == 21
        assert gif.size == (2 * 4 * 80, round(4.4 * 80))
    html = (out / "report.html").read_text(encoding="utf-8")
    for figure in ("path.png", "errors.png", "position_error.png", "walkthrough.gif"):
        assert f"src='{figure}'" in html
    assert not (tmp_path / "docs").exists()


def test_figure_examples_default_to_runs_not_docs(tmp_path: Path) -> None:
    _run("fractional_bode.py", cwd=tmp_path)
    _run("baselines.py", cwd=tmp_path)
    written = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*.png"))
    assert written == [
        "runs/examples/baselines_path.png",
        "runs/examples/baselines_position_error.png",
        "runs/examples/oustaloup_bode.png",
    ]
