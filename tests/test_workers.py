"""The one scheduler: tasks in spawned workers that return values, raise errors, stop, and die
with their parent."""

from __future__ import annotations

import functools
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from agvtrack import workers
from agvtrack.errors import ConfigError

SRC = Path(workers.__file__).resolve().parent


def _arange(n: int) -> dict[str, np.ndarray]:
    return {"x": np.arange(float(n)), "pid": np.array([os.getpid()])}


def _bad() -> None:
    raise ConfigError("online.window", 0, "an integer >= 2")


def _kill_myself() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def _gone(pid: int) -> bool:
    """Whether process ``pid`` no longer runs (ended; a zombie counts as ended)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as handle:
            return handle.read().rsplit(")", 1)[1].split()[0] in {"Z", "X"}
    except FileNotFoundError:
        return True


def _wait_until(condition, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.1)
    return condition()


@pytest.mark.parametrize("beside", [True, False])
def test_a_job_returns_the_value_and_raises_the_error_of_its_task(beside: bool) -> None:
    value = workers.start(_arange, 3, what="a task", beside=beside).result()
    assert value["x"].tolist() == [0.0, 1.0, 2.0]
    assert (int(value["pid"][0]) == os.getpid()) is not beside
    with pytest.raises(ConfigError, match="online.window") as info:
        workers.start(_bad, what="a failing task", beside=beside).result()
    assert info.value.field == "online.window" and info.value.allowed == "an integer >= 2"
    if beside:  # the worker's traceback comes with it
        assert "a failing task" in "".join(info.value.__notes__)
        assert "in _bad" in "".join(info.value.__notes__)


def test_a_worker_that_dies_is_a_clear_error_not_a_hang() -> None:
    with pytest.raises(RuntimeError, match=r"the runs of x ended without a result \(killed by"):
        workers.start(_kill_myself, what="the runs of x", beside=True).result()
    with pytest.raises(RuntimeError, match="exit status 3"):
        workers.start(os._exit, 3, what="the runs of x", beside=True).result()


def test_cancel_stops_a_running_worker_and_reaps_it() -> None:
    job = workers.start(time.sleep, 600, what="a long task", beside=True)
    pid = job.pid
    assert pid is not None and pid != os.getpid()
    start = time.perf_counter()
    job.cancel()
    assert time.perf_counter() - start < 60
    with pytest.raises(ChildProcessError):  # reaped: no zombie left
        os.waitpid(pid, os.WNOHANG)
    job.cancel()  # a second cancel is a no-op


#: A parent that starts a long task beside itself, prints the worker's pid and waits for it.
PARENT = """
import functools, sys, time
from agvtrack import workers
job = workers.start(functools.partial(time.sleep, 600), what="a long task", beside=True)
print(job.pid, flush=True)
job.result()
"""


@pytest.mark.skipif(not sys.platform.startswith(("linux", "darwin")), reason="POSIX signals")
def test_a_worker_dies_when_its_parent_is_killed_by_sigkill() -> None:
    env = os.environ | {"PYTHONPATH": os.pathsep.join(sys.path)}
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT], env=env, stdout=subprocess.PIPE, text=True
    )
    try:
        line = parent.stdout.readline()
        assert re.fullmatch(r"\d+\n", line), line
        child = int(line)
        assert not _gone(child)
        parent.kill()  # SIGKILL: the parent runs no clean-up of its own
        parent.wait(timeout=60)
        # generous: a loaded machine may take long to schedule the kernel's signal
        assert _wait_until(lambda: _gone(child), 60), f"worker {child} outlived its parent"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()


def test_the_watchdog_ends_a_worker_whose_parent_changed(monkeypatch) -> None:
    # the portable fallback (no prctl): a watchdog that sees another parent ends the process
    ended = []
    monkeypatch.setattr(workers.os, "getppid", lambda: 1)
    monkeypatch.setattr(workers.os, "_exit", ended.append)
    monkeypatch.setattr(workers.time, "sleep", lambda seconds: None)
    workers._watch_parent(os.getpid())
    assert ended == [1]


def test_partials_of_module_functions_run_beside() -> None:
    task = functools.partial(_arange, 2)
    assert workers.start(task, what="a partial", beside=True).result()["x"].tolist() == [0, 1]


def test_nothing_in_src_forks() -> None:
    offenders = [
        str(path.relative_to(SRC))
        for path in SRC.rglob("*.py")
        if "os.fork(" in path.read_text(encoding="utf-8")
    ]
    assert offenders == []
