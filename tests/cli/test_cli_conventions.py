"""Conventions every command keeps: what --out may replace, one-line errors, stdout/stderr."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agvtrack import __version__
from agvtrack.cli import app
from agvtrack.errors import SimulationDiverged
from agvtrack.io import RUN_MANIFEST
from agvtrack.sim import Scenario

runner = CliRunner()
COMMANDS = ["simulate", "tune", "train", "reproduce", "robustness"]
QUICK_SIM = ["simulate", "--duration", "1"]


def _error_line(result) -> str:  # noqa: ANN001
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    return lines[0]


def test_version_and_short_help() -> None:
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.stdout.strip() == f"agvtrack {__version__}"
    for command in [[], *([c] for c in COMMANDS)]:
        short = runner.invoke(app, [*command, "-h"], env={"COLUMNS": "200"})
        assert short.exit_code == 0, short.output
        assert (
            short.output == runner.invoke(app, [*command, "--help"], env={"COLUMNS": "200"}).output
        )


def test_every_command_with_out_takes_force() -> None:
    for command in COMMANDS:
        help_text = runner.invoke(app, [command, "--help"], env={"COLUMNS": "200"}).output
        assert "--force" in help_text and "--out" in help_text, command


def test_brackets_in_the_help_are_escaped_for_rich() -> None:
    # rich reads "[s]" or "[tracker]" as a style and drops it ("length  (for smoke tests)")
    import re

    import typer.main

    tag = re.compile(r"(\\*)\[[a-z#/@]")
    for name, command in typer.main.get_command(app).commands.items():
        texts = [command.help or ""] + [getattr(p, "help", None) or "" for p in command.params]
        for text in texts:
            for match in tag.finditer(text):
                assert len(match.group(1)) % 2 == 1, (name, text)


def test_the_default_voltage_limit_is_in_the_help() -> None:
    from agvtrack.defaults import VOLTAGE_LIMIT

    for command in ("simulate", "tune", "robustness"):
        help_text = runner.invoke(app, [command, "--help"], env={"COLUMNS": "200"}).output
        line = next(
            s for s in help_text.splitlines() if "--voltage-limit" in s or "--voltage-cap" in s
        )
        assert f"{VOLTAGE_LIMIT:g}" in line, line


@pytest.mark.slow
def test_results_on_stdout_and_errors_on_stderr(tmp_path: Path) -> None:
    out = tmp_path / "run"
    result = runner.invoke(app, [*QUICK_SIM, "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "heading RMSE" in result.stdout and "heading RMSE" not in result.stderr
    bad = runner.invoke(app, [*QUICK_SIM, "--dt", "-1", "--out", str(tmp_path / "b")])
    assert bad.exit_code == 2
    assert bad.stdout == ""
    assert _error_line(bad).startswith("error: sim.dt")


@pytest.mark.parametrize("name", [".", "..", "/", "HOME", "PARENT"])
def test_out_never_accepts_the_working_folder_its_parents_root_or_home(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str
) -> None:
    work = tmp_path / "home" / "work"
    work.mkdir(parents=True)
    (work / "notes.txt").write_text("mine")
    monkeypatch.chdir(work)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    out = {"HOME": str(tmp_path / "home"), "PARENT": str(tmp_path)}.get(name, name)
    result = runner.invoke(app, [*QUICK_SIM, "--force", "--out", out])
    assert result.exit_code == 2
    assert _error_line(result).startswith("error: --out:")
    assert sorted(p.name for p in work.iterdir()) == ["notes.txt"]


def test_out_refuses_a_folder_with_user_files(tmp_path: Path) -> None:
    mine = tmp_path / "mydata"
    mine.mkdir()
    (mine / "results.csv").write_text("1,2\n")
    for extra in ([], ["--force"]):
        result = runner.invoke(app, [*QUICK_SIM, *extra, "--out", str(mine)])
        assert result.exit_code == 2
        assert "files agvtrack did not write" in _error_line(result)
    assert [p.name for p in mine.iterdir()] == ["results.csv"]


@pytest.mark.slow
def test_an_earlier_run_is_replaced_only_with_force(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert runner.invoke(app, [*QUICK_SIM, "--out", str(out)]).exit_code == 0
    manifest = json.loads((out / RUN_MANIFEST).read_text())
    assert manifest["command"] == "simulate"
    first = (out / "metrics.json").read_text()
    again = runner.invoke(app, [*QUICK_SIM, "--seed", "1", "--out", str(out)])
    assert again.exit_code == 2
    assert "pass --force to replace it, or choose another folder" in _error_line(again)
    assert (out / "metrics.json").read_text() == first
    forced = runner.invoke(app, [*QUICK_SIM, "--duration", "2", "--force", "--out", str(out)])
    assert forced.exit_code == 0, forced.output
    assert (out / "metrics.json").read_text() != first
    assert sorted(p.name for p in tmp_path.iterdir()) == [".run.lock", "run"]


def test_an_unwritable_out_is_found_before_the_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "afile").write_text("x")
    ran: list[bool] = []
    monkeypatch.setattr(Scenario, "run", lambda self, **overrides: ran.append(True))
    result = runner.invoke(app, [*QUICK_SIM, "--out", str(tmp_path / "afile" / "run")])
    assert result.exit_code == 2
    assert "a writable location" in _error_line(result)
    assert ran == []


@pytest.mark.parametrize(
    ("error", "status", "expected"),
    [
        (SimulationDiverged(0.5, 0, "non-finite state"), 2, "error: simulation diverged"),
        (KeyboardInterrupt(), 130, "error: interrupted (Ctrl-C)"),
    ],
)
def test_a_failed_or_interrupted_run_leaves_name_failed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, error: BaseException, status: int, expected
) -> None:
    def fail(self, **overrides):  # noqa: ANN001, ANN003, ANN202
        raise error

    monkeypatch.setattr(Scenario, "run", fail)
    out = tmp_path / "run"
    result = runner.invoke(app, [*QUICK_SIM, "--out", str(out)])
    assert result.exit_code == status
    assert _error_line(result).startswith(expected)
    assert not out.exists()
    failed = (tmp_path / "run.failed" / "FAILED.txt").read_text()
    assert type(error).__name__ in failed


@pytest.mark.slow
def test_a_run_larger_than_the_memory_limit_is_refused_up_front(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    huge = runner.invoke(app, ["simulate", "--duration", "1e12", "--out", str(tmp_path / "a")])
    assert huge.exit_code == 2
    line = _error_line(huge)
    assert line.startswith("error: sim.duration: got 1000000000000.0")
    assert "PiB, above the memory limit" in line
    monkeypatch.setenv("AGVTRACK_MEMORY_LIMIT", "16K")
    small = runner.invoke(app, [*QUICK_SIM, "--out", str(tmp_path / "b")])
    assert small.exit_code == 2
    assert "above the memory limit 16 KiB" in _error_line(small)
    monkeypatch.setenv("AGVTRACK_MEMORY_LIMIT", "1G")
    assert runner.invoke(app, [*QUICK_SIM, "--out", str(tmp_path / "c")]).exit_code == 0


@pytest.mark.slow
def test_nn_and_open_loop_say_which_option_they_need(tmp_path: Path) -> None:
    nn = runner.invoke(app, [*QUICK_SIM, "--controller", "nn", "--out", str(tmp_path / "a")])
    assert nn.exit_code == 2
    assert _error_line(nn).startswith("error: --orientation: got None; expected a network JSON")
    loop = runner.invoke(app, [*QUICK_SIM, "--controller", "open_loop", "--out", str(tmp_path)])
    assert loop.exit_code == 2
    assert _error_line(loop).startswith("error: --voltages")
    out = tmp_path / "open"
    ok = runner.invoke(
        app, [*QUICK_SIM, "--controller", "open_loop", "--voltages", "2,2", "--out", str(out)]
    )
    assert ok.exit_code == 0, ok.output
    series = (out / "timeseries.csv").read_text().splitlines()
    header = series[0].split(",")
    last = dict(zip(header, series[-1].split(","), strict=True))
    assert float(last["E_R"]) == 2.0 and float(last["E_L"]) == 2.0


def test_reproduce_refuses_a_bad_online_window_before_any_work(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import agvtrack.experiments.paper as paper

    monkeypatch.setattr(paper, "run_experiment", lambda *a, **k: pytest.fail("work started"))
    config = tmp_path / "c.toml"
    for text, field in (
        ("[online]\nwindow = 0\n", "online.window"),
        ("[closed_loop]\nheading_weight = inf\n", "closed_loop.heading_weight"),
        ("[data]\noffset_scale = [0.1]\n", "data.offset_scale"),
        ("seed = -1\n", "seed"),
    ):
        config.write_text(text)
        result = runner.invoke(app, ["reproduce", "--config", str(config), "--out", str(tmp_path)])
        assert result.exit_code == 2, result.output
        assert _error_line(result).startswith(f"error: {field}: got")


def test_import_loads_neither_matplotlib_nor_scipy_stats_nor_signal() -> None:
    code = (
        "import sys, agvtrack.cli\n"
        "heavy = [m for m in ('matplotlib', 'scipy.stats', 'scipy.signal') if m in sys.modules]\n"
        "print(heavy)"
    )
    env = os.environ | {"PYTHONPATH": os.pathsep.join(sys.path)}
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


def test_shared_defaults_are_the_ones_the_library_uses() -> None:
    from agvtrack import defaults, tuning
    from agvtrack.experiments import robustness

    assert tuning.GAIN_BOUND == defaults.GAIN_BOUND
    assert tuning.SENSOR_NOISE == defaults.SENSOR_NOISE
    assert robustness.DEFAULT_MEASUREMENT_NOISE == defaults.SENSOR_NOISE


@pytest.mark.slow
def test_identical_runs_give_identical_result_files(tmp_path: Path) -> None:
    data = tmp_path / "d.csv"
    data.write_text("x,y\n" + "".join(f"{i / 10},{(i / 10) ** 2}\n" for i in range(30)))
    train = ["train", "--data", str(data), "--inputs", "x", "--targets", "y", "--hidden", "3"]
    train += ["--epochs", "8", "--seed", "2"]
    tune = ["tune", "--controller", "pid", "--duration", "1", "--popsize", "4"]
    tune += ["--generations", "1", "--no-refine"]
    for args, names in (
        (train, ["network.json", "record.json", "summary.json"]),
        (tune, ["gains.json", "history.json"]),
    ):
        runs = []
        for k in range(2):
            out = tmp_path / f"{args[0]}{k}"
            result = runner.invoke(app, [*args, "--out", str(out)])
            assert result.exit_code == 0, result.output
            runs.append(out)
        for name in names:
            assert (runs[0] / name).read_bytes() == (runs[1] / name).read_bytes(), name
        assert (runs[0] / "timings.json").is_file()


def _interrupt(
    ctrl_c,
    tmp_path: Path,
    name: str,
    *,
    module: str = "agvtrack.cli",
    after: float | None = None,
    double: bool = False,
) -> tuple[int, str]:
    """Start a long simulate, press Ctrl-C once it runs (or ``after`` seconds into loading the
    command line), and again every 3 s while it still runs, as a user would; ``double``
    presses twice 50 ms apart the first time. Return its status and stderr."""
    import time

    # open loop runs the NumPy loop (no compiled kernel): Python sees the key at the next step
    args = ["simulate", "--controller", "open_loop", "--voltages", "1,1", "--duration", "400"]
    process = ctrl_c.start([*args, "--out", str(tmp_path / name)], module=module)
    if after is None:
        # inside the run: its staging folder holds the manifest (the handler was installed
        # before the folder was begun)
        ctrl_c.wait_ready(process, lambda: any(tmp_path.glob(f".{name}.*.partial/{RUN_MANIFEST}")))
        after = 0.5
    else:
        # agvtrack's handler is in place once the command line's first import (NumPy) loads:
        # before that, a loaded machine may still be starting the interpreter itself, whose
        # Ctrl-C is Python's traceback whatever agvtrack does
        ctrl_c.wait_ready(process, lambda: ctrl_c.has_mapped(process, "_multiarray_umath"))
    time.sleep(after)
    return ctrl_c.press(process, double=double)


@pytest.mark.slow
def test_ctrl_c_during_a_run_is_one_line_exit_130_and_name_failed(ctrl_c, tmp_path: Path) -> None:
    status, stderr = _interrupt(ctrl_c, tmp_path, "run")
    assert status == 130, stderr
    assert "Traceback" not in stderr
    assert ctrl_c.last_line(stderr).startswith("error: interrupted (Ctrl-C)"), stderr
    assert "KeyboardInterrupt" in (tmp_path / "run.failed" / "FAILED.txt").read_text()
    assert not (tmp_path / "run").exists() and not list(tmp_path.glob(".run.*partial"))


@pytest.mark.slow
def test_a_double_ctrl_c_does_not_interrupt_the_clean_up(ctrl_c, tmp_path: Path) -> None:
    # the second press, 50 ms later, lands while the first one's clean-up renames the folder
    status, stderr = _interrupt(ctrl_c, tmp_path, "run", double=True)
    assert status == 130 and "Traceback" not in stderr, stderr
    assert (tmp_path / "run.failed" / "FAILED.txt").is_file()
    assert not (tmp_path / "run").exists() and not list(tmp_path.glob(".run.*partial"))


@pytest.mark.parametrize("after", [0.1, 0.25, 0.4])
def test_ctrl_c_while_the_command_line_loads_is_one_line(
    ctrl_c, tmp_path: Path, after: float
) -> None:
    status, stderr = _interrupt(ctrl_c, tmp_path, "run", module="agvtrack", after=after)
    # 130, or killed by SIGINT: Python ends that way when the key reached C code that reported
    # it on (a shell shows 130 for both)
    assert status in (130, -2), stderr
    assert "Traceback" not in stderr
    assert ctrl_c.last_line(stderr).startswith("error: interrupted"), stderr


def test_an_error_raised_after_ctrl_c_is_reported_as_the_interruption(monkeypatch, capsys) -> None:
    # C code interrupted by Ctrl-C (an extension module's import, say) may raise another error
    # in place of the KeyboardInterrupt; after an interrupt it is the interruption.
    import importlib

    app_module = importlib.import_module("agvtrack.cli.app")  # the module, not the Typer app

    @app_module.friendly_errors
    def command() -> None:
        raise ImportError("numba._devicearray failed to import")

    from agvtrack import _interrupts

    monkeypatch.setattr(_interrupts, "interrupted_at", 0.0)
    with pytest.raises(SystemExit) as stopped:
        command()
    assert stopped.value.code == 130
    assert "interrupted (Ctrl-C)" in capsys.readouterr().err
    monkeypatch.setattr(_interrupts, "interrupted_at", None)
    with pytest.raises(ImportError):  # without an interrupt, an unexpected error stays one
        command()


_HOLD_THE_FOLDER = """
import sys
from agvtrack.io import RunFolder
with RunFolder(sys.argv[1], force=True, command="simulate") as folder:
    (folder / "first.txt").write_text("first")
    print("inside", flush=True)
    sys.stdin.readline()  # held inside the lock until the test says go on
"""


def _start_holder(out: Path) -> subprocess.Popen[str]:
    """A first run, in another process, that holds ``out`` until a line on its stdin."""
    env = os.environ | {"PYTHONPATH": os.pathsep.join(sys.path)}
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLD_THE_FOLDER, str(out)],
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout is not None and holder.stdout.readline() == "inside\n"
    return holder


@pytest.mark.parametrize("force", [False, True], ids=["plain", "force"])
def test_a_second_process_on_the_same_out_is_refused_at_once(tmp_path: Path, force: bool) -> None:
    out = tmp_path / "run"
    holder = _start_holder(out)
    try:
        second = subprocess.run(
            [sys.executable, "-m", "agvtrack.cli", *QUICK_SIM, "--out", str(out)]
            + (["--force"] if force else []),
            env=os.environ | {"PYTHONPATH": os.pathsep.join(sys.path)},
            capture_output=True,
            text=True,
            timeout=1800,
        )
    finally:
        holder.communicate("go on\n", timeout=60)
    assert second.returncode == 2, second.stderr
    lines = [line for line in second.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in second.stderr, second.stderr
    assert lines[0].startswith(f"error: --out: got '{out}'")
    assert "another agvtrack run holds .run.lock" in lines[0]
    assert holder.returncode == 0
    # the first run's folder is complete: its file and its manifest, nothing of the second's
    assert sorted(p.name for p in out.iterdir()) == [RUN_MANIFEST, "first.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".run.lock", "run"]


def test_a_run_killed_inside_the_lock_does_not_block_the_next(tmp_path: Path) -> None:
    out = tmp_path / "run"
    holder = _start_holder(out)
    holder.kill()  # the kernel releases the lock of a dead process
    holder.communicate(timeout=60)
    assert list(tmp_path.glob(".run.*.partial"))  # its staging folder is left behind
    result = runner.invoke(app, [*QUICK_SIM, "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert (out / "metrics.json").is_file()
    assert not list(tmp_path.glob(".run.*.partial"))  # ours, and unlocked: cleaned
