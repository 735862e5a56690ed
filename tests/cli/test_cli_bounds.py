"""Every input is bounded before any work: integer options with ranges, paths, file sizes."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from agvtrack.cli import app

runner = CliRunner()
HUGE = str(2**64)


def _refused(args: list[str], tmp_path: Path, option: str) -> str:
    """Run ``args`` with ``--out`` in ``tmp_path``; assert one line naming ``option``, exit 2,
    and nothing written."""
    before = set(tmp_path.iterdir())
    result = runner.invoke(app, args)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.exit_code == 2, result.output
    assert len(lines) == 1 and "Traceback" not in result.output, result.output
    assert lines[0].startswith(f"error: {option}: got "), lines[0]
    assert set(tmp_path.iterdir()) == before  # no folder, no NAME.failed, no lock
    return lines[0]


@pytest.mark.parametrize(
    ("args", "option", "allowed"),
    [
        (["tune", "--popsize", HUGE], "--popsize", "an integer in [2, 10000]"),
        (["tune", "--generations", "1000000000"], "--generations", "an integer in [1, 100000]"),
        (["tune", "--seed", HUGE], "--seed", "an integer in [0, 9223372036854775807]"),
        (["train-tracker", "--closed-loop-iterations", HUGE], "--closed-loop-iterations", "[0,"),
        (["robustness", "--samples", HUGE], "--samples", "an integer in [1, 10000000]"),
        (["robustness", "--chunk-size", "0"], "--chunk-size", "an integer in [1, 10000000]"),
        (["simulate", "--seed", "-1"], "--seed", "an integer in [0,"),
    ],
)
def test_integer_options_outside_their_range_are_refused_naming_it(
    tmp_path: Path, args: list[str], option: str, allowed: str
) -> None:
    line = _refused([*args, "--out", str(tmp_path / "run")], tmp_path, option)
    assert allowed in line


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["--hidden", HUGE], "--hidden"),
        (["--hidden", ",".join(["3"] * 101)], "--hidden"),
        (["--epochs", "0"], "--epochs"),
        (["--epochs", HUGE], "--epochs"),
    ],
)
def test_train_sizes_are_bounded(tmp_path: Path, args: list[str], option: str) -> None:
    data = tmp_path / "d.csv"
    data.write_text("a,b\n1,2\n3,4\n5,6\n")
    base = ["train", "--data", str(data), "--inputs", "a", "--targets", "b"]
    _refused([*base, *args, "--out", str(tmp_path / "run")], tmp_path, option)


@pytest.mark.parametrize(
    ("args", "option"),
    [(["--dpi", "1000000"], "--dpi"), (["--dpi", "0"], "--dpi"), (["--fps", "1e300"], "--fps")],
)
def test_animate_resolution_and_rate_are_bounded(
    tmp_path: Path, args: list[str], option: str
) -> None:
    run = tmp_path / "runs"
    run.mkdir()
    _refused(["animate", str(run), *args, "--out", str(tmp_path / "a.gif")], tmp_path, option)


@pytest.mark.parametrize("path", ["n" * 300, "deep/" * 1000], ids=["name", "path"])
def test_over_long_out_paths_are_one_line(tmp_path: Path, path: str) -> None:
    _refused(["simulate", "--duration", "1", "--out", str(tmp_path / path)], tmp_path, "--out")
