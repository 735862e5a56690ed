"""The command line as a user meets it: files written, one-line errors that name the field."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agvtrack.cli import app
from agvtrack.config import load_config

runner = CliRunner()
EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.mark.slow
def test_simulate_writes_series_metrics_config_and_figures(tmp_path: Path) -> None:
    out = tmp_path / "run"
    result = runner.invoke(
        app, ["simulate", "--controller", "pid", "--duration", "4", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    for name in (
        "timeseries.csv",
        "metrics.json",
        "config.json",
        "path.png",
        "errors.png",
        "coordinates.png",
        "voltages.png",
        "position_error.png",
    ):
        assert (out / name).stat().st_size > 0, name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["schema_version"] == 1
    assert metrics["metrics"]["speed_max"] == pytest.approx(0.25)  # starts at rest
    rows = (out / "timeseries.csv").read_text().splitlines()
    assert len(rows) == 1 + 401
    assert not list(tmp_path.glob(".run.*partial"))


@pytest.mark.slow
def test_example_config_is_applied(tmp_path: Path) -> None:
    config = load_config(EXAMPLES / "circle_pid.toml", {"sim": {"duration": 2.0}})
    assert config.sim.voltage_limit == 24.0
    assert config.sim.duration == 2.0
    assert config.sim.pose_offset == [0.0, 0.1, 0.0]
    result = runner.invoke(
        app,
        [
            "simulate",
            "--config",
            str(EXAMPLES / "circle_pid.toml"),
            "--duration",
            "1",
            "--out",
            str(tmp_path / "c"),
        ],
    )
    assert result.exit_code == 0, result.output
    series = (tmp_path / "c" / "timeseries.csv").read_text().splitlines()
    assert float(series[1].split(",")[2]) == pytest.approx(0.1)  # y0 = offset


@pytest.mark.parametrize(
    ("toml", "expected"),
    [
        ("[vehicle]\nmass = -3.0\n", "error: vehicle.mass: got -3.0; expected a finite number > 0"),
        ("[vehicle]\nmas = 3.0\n", "error: vehicle.mas: got 3.0; expected a field among"),
        ("[sim]\ndt = -0.1\n", "error: sim.dt: got -0.1; expected input should be greater than 0"),
        (
            "[sim]\nstep = 0.1\n",
            "error: sim.step: got 0.1; expected extra inputs are not permitted",
        ),
        (
            "[controller]\nname = 'bang_bang'\n",
            "error: controller.name: got 'bang_bang'; expected one of",
        ),
        (
            "[controller]\nname = 'pid'\ngain = 3\n",
            "error: controller.gain: got 3; expected an option",
        ),
        ("[reference]\nname = 'spiral'\n", "error: reference.name"),
        ("[sim\n", "error: --config:"),
    ],
)
def test_bad_config_gets_one_line_error_naming_the_field(
    tmp_path: Path, toml: str, expected: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(toml)
    result = runner.invoke(app, ["simulate", "--config", str(path), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    assert lines[0].startswith(expected), lines[0]
    assert not (tmp_path / "o").exists()


def test_bad_option_is_rejected_by_name(tmp_path: Path) -> None:
    result = runner.invoke(app, ["simulate", "--topology", "cross", "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    assert "controller.topology: got 'cross'; expected one of ['paper', 'mixer']" in result.output


def test_error_messages_keep_their_brackets(tmp_path: Path) -> None:
    """Units in brackets ("[s]") are text, not terminal markup to be swallowed."""
    path = tmp_path / "period.toml"
    path.write_text("[controller]\nname = 'pid'\nsample_time = -1.0\n")
    result = runner.invoke(app, ["simulate", "--config", str(path), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    assert "error: controller.sample_time: got -1.0; expected a finite number > 0 [s]" in (
        result.output
    )


@pytest.mark.parametrize("command", [[], ["simulate"]])
def test_help_is_available(command: list[str]) -> None:
    result = runner.invoke(app, [*command, "--help"])
    assert result.exit_code == 0
    assert "Usage" in result.output


@pytest.mark.parametrize("command", ["simulate", "robustness", "tune", "benchmark"])
def test_help_keeps_the_units_in_brackets(command: str) -> None:
    # rich reads an unescaped "[s]" as the strike-through tag and drops it from the help
    result = runner.invoke(app, [command, "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    line = next(s for s in result.output.splitlines() if "--duration" in s)
    assert "Simulated time [s]" in line, line
