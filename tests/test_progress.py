"""Progress on a standard error that is not a terminal: plain lines, a heartbeat, no wrapping."""

from __future__ import annotations

import io
import re
import threading
from pathlib import Path

import pytest
from rich.console import Console
from rich.progress import Progress
from typer.testing import CliRunner

from agvtrack import progress
from agvtrack.cli import app
from agvtrack.progress import LineProgress, progress_bar, stage

LINE = re.compile(r"^\d\d:\d\d:\d\d (?P<command>[\w-]+): (?P<rest>.+)$")


def _log_console() -> Console:
    """A console on a file (not a terminal) of rich's default width."""
    return Console(file=io.StringIO(), width=80)


def _lines(console: Console) -> list[str]:
    return console.file.getvalue().splitlines()  # type: ignore[attr-defined]


class _Clock:
    """A monotonic clock the test moves by hand [s]."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_a_terminal_keeps_the_rich_bar_and_a_log_file_gets_lines() -> None:
    terminal = Console(file=io.StringIO(), force_terminal=True)
    assert isinstance(progress_bar(console=terminal), Progress)
    assert isinstance(progress_bar(console=_log_console(), disable=True), Progress)
    assert isinstance(progress_bar(console=_log_console()), LineProgress)


def test_lines_name_the_command_the_count_the_fields_and_the_elapsed_time(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    clock = _Clock()
    monkeypatch.setattr(progress, "_clock", clock)
    monkeypatch.setattr(progress, "_command", "tune")
    console = _log_console()
    with progress_bar("best_cost", console=console) as bar:
        task = bar.add_task("tuning pid", total=4, best_cost="-")
        clock.now += 72.0
        bar.update(task, completed=2, best_cost="0.25")
        bar.update(task, completed=4, best_cost="0.125")
    first, last = (LINE.match(line) for line in _lines(console))
    assert first is not None and last is not None, _lines(console)
    assert first["command"] == last["command"] == "tune"
    assert first["rest"] == "tuning pid, 2/4, best cost 0.25, elapsed 0:01:12"
    assert last["rest"] == "tuning pid, 4/4, best cost 0.125, elapsed 0:01:12"


def test_updates_write_at_most_one_line_per_period(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = _Clock()
    monkeypatch.setattr(progress, "_clock", clock)
    monkeypatch.setattr(progress, "HEARTBEAT_SECONDS", 10.0)
    console = _log_console()
    bar = LineProgress(console=console)
    task = bar.add_task("simulating", total=100)
    bar._stop.set()  # the update path alone: the thread would read the fake clock too
    for k in range(1, 50):
        clock.now += 0.1
        bar.update(task, completed=k)
    assert _lines(console) == []  # 4.9 s < the period
    clock.now += 10.0
    bar.update(task, completed=50)
    assert _lines(console)[-1].split(": ", 1)[1] == "simulating, 50/100, elapsed 15 s"
    bar.update(task, completed=51)
    assert len(_lines(console)) == 1  # the period counts from the last line
    bar.update(task, completed=100)  # completion is always written
    assert ", 100/100, " in _lines(console)[-1]
    bar.update(task, completed=100)  # the same state again: nothing new to write, even at stop
    bar.stop()
    assert len(_lines(console)) == 2


def test_a_task_without_updates_still_gets_heartbeat_lines(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(progress, "HEARTBEAT_SECONDS", 0.05)
    console = _log_console()
    enough = threading.Event()
    write = console.print

    def counting_print(*args: object, **kwargs: object) -> None:
        write(*args, **kwargs)  # type: ignore[arg-type]
        if len(_lines(console)) >= 4:
            enough.set()

    monkeypatch.setattr(console, "print", counting_print)
    with progress_bar(console=console) as bar:
        bar.add_task("waiting for the runs", total=1)
        # a generous bound only so that a broken heartbeat fails instead of hanging
        assert enough.wait(timeout=120), _lines(console)
    lines = _lines(console)
    assert len(lines) >= 4
    for line in lines:
        match = LINE.match(line)
        assert match is not None and match["rest"].startswith("waiting for the runs, 0/1, elapsed ")


def test_lines_are_not_wrapped_at_the_console_width() -> None:
    console = _log_console()
    description = "simulating " + "a-long-scenario-name " * 8
    with stage(description.strip(), console=console):
        pass
    (line,) = _lines(console)
    assert len(line) > 80 and description.strip() in line


def test_a_task_that_fails_early_writes_nothing() -> None:
    console = _log_console()
    with pytest.raises(ValueError), stage("exporting", console=console):
        raise ValueError("a bad --name")
    assert _lines(console) == []


def test_no_heartbeat_after_stop_heartbeats(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(progress, "HEARTBEAT_SECONDS", 0.05)
    bar = LineProgress(console=_log_console())
    bar.add_task("left running", total=1)
    progress.stop_heartbeats()
    assert bar._thread is None and bar not in progress._running


runner = CliRunner()


def _progress_lines(stderr: str, command: str) -> list[str]:
    return [
        line
        for line in stderr.splitlines()
        if (match := LINE.match(line)) is not None and match["command"] == command
    ]


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """A one-second simulate run folder and its standard error."""
    out = tmp_path_factory.mktemp("progress") / "run"
    result = runner.invoke(
        app, ["simulate", "--controller", "pid", "--duration", "1", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    return out, result.stderr


def test_simulate_reports_progress_off_a_terminal(simulated: tuple[Path, str]) -> None:
    _, stderr = simulated
    lines = _progress_lines(stderr, "simulate")
    assert lines, stderr
    assert any("simulating" in line for line in lines), stderr
    assert "━" not in stderr  # never rich's live bar


def test_animate_reports_progress_off_a_terminal(
    simulated: tuple[Path, str], tmp_path: Path
) -> None:
    run, _ = simulated
    out = tmp_path / "run.gif"
    result = runner.invoke(app, ["animate", str(run), "--out", str(out), "--every", "50"])
    assert result.exit_code == 0, result.output
    assert any(f"writing {out}" in line for line in _progress_lines(result.stderr, "animate"))


def test_export_reports_progress_off_a_terminal(tmp_path: Path) -> None:
    from agvtrack.nn import MLP

    network = tmp_path / "net.json"
    MLP([2, 3, 1]).save(network)
    result = runner.invoke(
        app, ["export", str(network), "--format", "c", "--out", str(tmp_path / "c")]
    )
    assert result.exit_code == 0, result.output
    assert result.stdout.count("\n") == 1  # the result line alone on standard output
    lines = _progress_lines(result.stderr, "export")
    assert any("exporting" in line and "1/1" in line for line in lines), result.stderr
