"""Test-suite settings shared by every folder.

Property-based tests draw the same examples on every run (``derandomize``), so that the suite
gives the same verdict on every machine and CI run; ``HYPOTHESIS_PROFILE=explore`` draws new
random examples (and more of them) to hunt for bugs locally.
"""

import os
import signal
import subprocess
import sys
import time

import pytest
from hypothesis import settings

settings.register_profile("repeatable", derandomize=True, database=None)
settings.register_profile("explore", max_examples=500, database=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))

#: Worker processes for ``-n auto`` (``pyproject.toml``'s default): the suite is sized for two
#: cores, and each worker holds the optional extras' imports (torch, CasADi, ...) in memory.
MAX_AUTO_WORKERS = 2


@pytest.hookimpl(optionalhook=True)  # a pytest-xdist hook: no error without it
def pytest_xdist_auto_num_workers(config: pytest.Config) -> int | None:
    """``-n auto``: ``PYTEST_XDIST_AUTO_NUM_WORKERS`` if set, else the usable cores up to
    :data:`MAX_AUTO_WORKERS`; no worker (one process) where the terminal is wanted, with ``-s``
    (a worker's output never reaches it). ``-n N`` is taken as given, ``-n 0`` runs serially."""
    configured = os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS")
    if configured is not None:
        return None  # pytest-xdist's own reading of the variable
    if config.getoption("capture") == "no":
        return 0
    usable = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    cores = len(usable) if usable else os.cpu_count() or 1
    return min(MAX_AUTO_WORKERS, cores)


@pytest.fixture(scope="session")
def python_control():
    """python-control (the extra ``agvtrack[control]``), or skip the test without it.

    Asked for by one of its own modules: where python-control is missing, ``import control``
    finds this suite's ``tests/control`` folder (a namespace package on the path pytest builds)
    and succeeds.
    """
    pytest.importorskip("control.statesp", reason="python-control is not installed")
    return sys.modules["control"]


class CtrlC:
    """Run the command line as a user at a terminal would, and press Ctrl-C on it."""

    @staticmethod
    def start(args: list[str], module: str = "agvtrack.cli") -> "subprocess.Popen[str]":
        """``python -m MODULE ARGS`` with stderr captured and Ctrl-C's default action.

        A program started from a terminal has Ctrl-C's default action; one started in the
        background (as this suite may be) inherits SIGINT ignored, and Python keeps it ignored.
        """
        env = os.environ | {"PYTHONPATH": os.pathsep.join(sys.path)}
        return subprocess.Popen(
            [sys.executable, "-m", module, *args],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )

    @staticmethod
    def catches_sigint(process: "subprocess.Popen[str]") -> bool | None:
        """Whether the process has a SIGINT handler installed (Linux: ``SigCgt`` in
        ``/proc/PID/status``), None where that cannot be read."""
        try:
            with open(f"/proc/{process.pid}/status", encoding="ascii") as handle:
                for line in handle:
                    if line.startswith("SigCgt:"):
                        return bool(int(line.split()[1], 16) & (1 << (signal.SIGINT - 1)))
        except OSError:
            return None
        return None

    @staticmethod
    def has_mapped(process: "subprocess.Popen[str]", library: str) -> bool:
        """Whether the process has loaded a shared library whose path contains ``library``
        (Linux: ``/proc/PID/maps``); True where that cannot be read."""
        try:
            with open(f"/proc/{process.pid}/maps", encoding="utf-8", errors="replace") as handle:
                return any(library in line for line in handle)
        except OSError:
            return True

    @staticmethod
    def wait_ready(process: "subprocess.Popen[str]", ready=None, timeout: float = 120.0) -> None:  # noqa: ANN001
        """Wait until the interpreter handles SIGINT (a press before that ends the process by
        the signal, status -2, whatever agvtrack does) and ``ready()`` (if given) is true.

        A loaded machine may take seconds to start the interpreter: a fixed delay is not
        enough, and this waits for the state itself.
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and process.poll() is None:
            handled = CtrlC.catches_sigint(process)
            if handled is not False and (ready is None or ready()):
                return
            time.sleep(0.02)
        assert process.poll() is None, "the process ended before it was ready"
        raise AssertionError(f"not ready after {timeout} s")

    @staticmethod
    def press(process: "subprocess.Popen[str]", double: bool = False) -> tuple[int, str]:
        """Press Ctrl-C (twice 50 ms apart with ``double``), and again every 3 s while the
        process still runs; return its status and stderr.

        A Ctrl-C that lands in a C callback (numba's compiler) is dropped by Python: a user
        presses again.
        """
        process.send_signal(signal.SIGINT)
        if double:
            time.sleep(0.05)
            process.send_signal(signal.SIGINT)
        for _ in range(10):
            try:
                stderr = process.communicate(timeout=3)[1]
                return process.returncode, stderr
            except subprocess.TimeoutExpired:
                process.send_signal(signal.SIGINT)
        process.kill()
        stderr = process.communicate()[1]
        return process.returncode, stderr

    @staticmethod
    def last_line(stderr: str) -> str:
        """The last line of stderr that is not a progress bar."""
        return [line for line in stderr.splitlines() if line.strip() and "━" not in line][-1]


@pytest.fixture
def ctrl_c() -> type[CtrlC]:
    """Start the command line and press Ctrl-C on it (:class:`CtrlC`)."""
    return CtrlC
