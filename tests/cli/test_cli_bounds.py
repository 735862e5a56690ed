"""Every input is bounded before any work: integer options with ranges, paths, file sizes."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agvtrack.cli import app

runner = CliRunner()
HUGE = str(2**64)
#: A progress line on a standard error that is not a terminal (``HH:MM:SS command: ...``).
PROGRESS_LINE = re.compile(r"^\d\d:\d\d:\d\d [\w-]+: ")


def _refused(args: list[str], tmp_path: Path, option: str, *, locked: bool = False) -> str:
    """Run ``args`` with ``--out`` in ``tmp_path``; assert one line naming ``option``, exit 2,
    and nothing written (``locked``: but the lock file of a check made once the run held
    ``--out``)."""
    before = set(tmp_path.iterdir())
    result = runner.invoke(app, args)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.exit_code == 2, result.output
    assert len(lines) == 1 and "Traceback" not in result.output, result.output
    assert lines[0].startswith(f"error: {option}: got "), lines[0]
    after = set(tmp_path.iterdir())
    if locked:
        after.discard(tmp_path / ".run.lock")
    assert after == before  # no folder, no NAME.failed, no staging folder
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


@pytest.mark.parametrize(
    ("args", "option"),
    [
        # the tuning problem and search check these when built, with the names of tuning's API
        (["tune", "--method", "de", "--popsize", "3"], "tune.popsize"),
        (["tune", "--cost", "mse"], "tune.cost"),
        (["tune", "--method", "nelder-mead"], "tune.method"),
        (["tune", "--topology", "crossed"], "tune.topology"),
        (["robustness", "--voltage-limit", "-1", "--samples", "2"], "voltage_limit"),
        (["robustness", "--scheduler", "local-cluster:x"], "--scheduler"),
    ],
)
def test_late_checks_leave_no_failed_folder(tmp_path: Path, args: list[str], option: str) -> None:
    _refused([*args, "--out", str(tmp_path / "run")], tmp_path, option, locked=True)


def test_a_memory_refusal_leaves_no_failed_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("AGVTRACK_MEMORY_LIMIT", "1K")
    args = ["robustness", "--samples", "50", "--duration", "5", "--out", str(tmp_path / "run")]
    line = _refused(args, tmp_path, "samples", locked=True)
    assert "AGVTRACK_MEMORY_LIMIT" in line or "memory" in line


def test_a_full_disk_is_one_line_and_leaves_name_failed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import errno

    from agvtrack.report import run_folders

    def full_disk(folder: Path, *args, **kwargs) -> None:  # noqa: ANN002, ANN003
        (folder / "timeseries.csv").write_text("t\n")
        raise OSError(errno.ENOSPC, "No space left on device", str(folder / "metrics.json"))

    monkeypatch.setattr(run_folders, "write_simulation_run", full_disk)
    result = runner.invoke(app, ["simulate", "--duration", "1", "--out", str(tmp_path / "run")])
    lines = [
        line
        for line in result.stderr.splitlines()
        if line.strip() and "━" not in line and not PROGRESS_LINE.match(line)
    ]
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert len(lines) == 1 and "No space left on device" in lines[0], result.stderr
    assert "NAME.failed" in lines[0]
    assert (tmp_path / "run.failed" / "FAILED.txt").is_file()
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("option", "content"),
    [
        ("--config", None),
        ("--waypoints", None),
        ("--config", "a = " + "[" * 2000 + "]" * 2000 + "\n"),
        ("--config", "x = 1\n" + "# padding\n" * 200_000),
        ("--waypoints", "x,y\n" + "".join(f"{k},{k % 7}\n" for k in range(100_002))),
        ("--waypoints", "x,y,t\n0,0,-1\n1,0,1\n2,1,2\n"),
        ("--waypoints", "x,y,t\n0,0,2\n1,0,1\n2,1,3\n"),
        ("--waypoints", "x,y\n0,0\n1e300,0\n2e300,1\n"),
    ],
    ids=[
        "config-dev-zero",
        "waypoints-dev-zero",
        "deep",
        "large",
        "rows",
        "neg-t",
        "dec-t",
        "huge",
    ],
)
def test_hostile_input_files_are_refused_before_the_run(
    tmp_path: Path, option: str, content: str | None
) -> None:
    if content is None:
        path = Path("/dev/zero")
    else:
        path = tmp_path / ("in.toml" if option == "--config" else "in.csv")
        path.write_text(content)
    before = set(tmp_path.iterdir())
    result = runner.invoke(app, ["simulate", option, str(path), "--out", str(tmp_path / "run")])
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert len(lines) == 1, result.stderr
    assert option in lines[0] or "waypoints file" in lines[0]
    assert set(tmp_path.iterdir()) == before


def test_trajectory_with_waypoints_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "w.csv"
    path.write_text("x,y\n0,0\n1,0\n2,1\n")
    args = ["simulate", "--trajectory", "line", "--waypoints", str(path)]
    _refused([*args, "--out", str(tmp_path / "run")], tmp_path, "--trajectory")


def test_repeated_training_columns_are_refused(tmp_path: Path) -> None:
    data = tmp_path / "d.csv"
    data.write_text("a,b,c\n1,2,3\n3,4,5\n5,6,7\n")
    args = ["train", "--data", str(data), "--inputs", "a,a", "--targets", "c"]
    _refused([*args, "--out", str(tmp_path / "run")], tmp_path, "--inputs")


def test_a_device_as_training_data_is_refused(tmp_path: Path) -> None:
    args = ["train", "--data", "/dev/zero", "--inputs", "a", "--targets", "b"]
    _refused([*args, "--out", str(tmp_path / "run")], tmp_path, "--data")


def test_a_device_as_network_file_is_refused(tmp_path: Path) -> None:
    args = ["simulate", "--controller", "nn", "--orientation", "/dev/zero"]
    result = runner.invoke(app, [*args, "--velocity", "/dev/zero", "--out", str(tmp_path / "r")])
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert "regular file" in result.stderr
    assert list(tmp_path.iterdir()) == []
