"""Work beside the main process: the one way agvtrack runs a task in another process.

:func:`start` hands a task to a worker process of a
:class:`concurrent.futures.ProcessPoolExecutor` and returns a :class:`Job` at once;
:meth:`Job.result` waits for the task's value (or raises its exception here) and
:meth:`Job.cancel` stops it. ``agvtrack reproduce`` runs its independent stages this way, and
the report draws half of its figures so (:func:`agvtrack.report.figures.start_beside`).

Why ``spawn``
-------------
Workers are started with the ``spawn`` context, never ``fork`` (nor ``forkserver``):

* numba's threading layer (OpenMP or TBB) does not survive a fork: a child forked from a
  process that has started it is ended at its first parallel kernel. A spawned worker is a
  fresh interpreter that starts its own layer, so both processes may run any kernel at any time.
* a forked child inherits the locks of threads it does not have (numba's, BLAS's and
  matplotlib's pools); a spawned one inherits none.
* ``spawn`` works the same on Linux, macOS and Windows, and its workers are children of this
  process (``forkserver``'s are children of the server), which is what lets them die with it.

The price is the worker's start (it imports what the task needs, about a second) and that the
task, its arguments and its value must pickle.

Children die with their parent
------------------------------
A worker must never outlive this process, even one killed by SIGKILL (which runs no clean-up):
on Linux its initializer asks the kernel for SIGKILL when its parent dies
(``prctl(PR_SET_PDEATHSIG, SIGKILL)``); elsewhere a watchdog thread ends it once
``os.getppid()`` changes. Ctrl-C (SIGINT) is ignored in the workers: it is this process's to
handle, and :meth:`Job.result` stops the worker before the interruption goes on (so the
command line still ends with exit status 130 and leaves no child).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import multiprocessing
import os
import pickle
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

__all__ = ["START_METHOD", "Job", "second_core_free", "start"]

T = TypeVar("T")

#: The multiprocessing start method of every worker (see the module docstring).
START_METHOD = "spawn"
#: ``PR_SET_PDEATHSIG`` of ``<linux/prctl.h>``.
_PR_SET_PDEATHSIG = 1
#: How often the portable watchdog looks at its parent [s].
_WATCHDOG_PERIOD = 0.5
#: How long a stopped worker has to end on SIGTERM before it gets SIGKILL [s].
_STOP_GRACE = 5.0


def second_core_free() -> bool:
    """Whether this process may use more than one core (a worker beside it gains wall time)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (cores or 1) > 1


# --------------------------------------------------------------------------- in the worker
def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(_WATCHDOG_PERIOD)
    os._exit(1)


def _die_with_parent(parent: int) -> None:
    """Worker initializer: end this worker when the process ``parent`` ends; ignore Ctrl-C.

    The kernel sends the death signal when the *thread* that started the worker ends: workers
    are started by :func:`start` in the caller's thread (the ``spawn`` context starts them on
    demand from ``submit``), the main thread of a command.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    armed = False
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError, TypeError):
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            armed = libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    if not armed:
        threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


@dataclass(frozen=True)
class _Failure:
    """An exception raised by a task, in a form that survives pickle.

    An exception whose ``__init__`` takes other arguments than its ``args``
    (:class:`agvtrack.errors.ConfigError`) cannot be pickled as itself: its class, args and
    attributes are sent and put together again in the parent.
    """

    kind: type[BaseException] | None
    args: tuple[Any, ...]
    state: dict[str, Any]
    text: str


def _call(payload: bytes) -> Any:
    """Run the pickled ``(task, args)`` in the worker; its value, or a :class:`_Failure`."""
    task, args = pickle.loads(payload)
    try:
        return task(*args)
    except Exception as exc:
        return _Failure(type(exc), exc.args, dict(vars(exc)), traceback.format_exc())


def _rebuild(failure: _Failure, what: str) -> BaseException:
    if failure.kind is None:
        return RuntimeError(f"{what} failed in its process:\n{failure.text}")
    try:
        exc = failure.kind.__new__(failure.kind, *failure.args)
        exc.args = failure.args
        exc.__dict__.update(failure.state)
    except Exception:
        return RuntimeError(f"{what} failed in its process:\n{failure.text}")
    exc.add_note(f"(raised by {what}, in a worker process:)\n{failure.text}")
    return exc


# --------------------------------------------------------------------------- in the parent
@dataclass
class Job(Generic[T]):
    """A task started by :func:`start`: in a worker process, or already run here.

    Attributes
    ----------
    what : str
        What the task does, for error messages.
    pid : int or None
        The worker's process id while it runs (None for a task run here, or once it ended).
    """

    what: str
    _executor: ProcessPoolExecutor | None = None
    _future: Any = None
    _processes: list[multiprocessing.process.BaseProcess] = field(default_factory=list)
    _value: Any = None

    @property
    def pid(self) -> int | None:
        """The worker's process id, or None when there is no worker."""
        if self._executor is None or not self._processes:
            return None
        return self._processes[0].pid

    def result(self) -> T:
        """The task's value; its exception, raised here, if it raised one.

        Raises
        ------
        RuntimeError
            If the worker ended without sending a result (killed, say).
        """
        if self._executor is None:
            return self._value
        try:
            outcome = self._future.result()
        except BrokenProcessPool:
            how = self._how_it_ended()
            self.cancel()
            raise RuntimeError(
                f"the process running {self.what} ended without a result ({how})"
            ) from None
        except BaseException:  # Ctrl-C while waiting: stop the worker, leave no zombie
            self.cancel()
            raise
        self._executor.shutdown(wait=True)
        self._executor = None
        if isinstance(outcome, _Failure):
            raise _rebuild(outcome, self.what)
        return outcome

    def _how_it_ended(self) -> str:
        deadline = time.monotonic() + _STOP_GRACE
        for process in self._processes:
            process.join(_STOP_GRACE)
            code = process.exitcode
            # the executor's own thread may be reaping the same process: its waitpid takes the
            # status, ours then sees none until that thread has stored the exit code
            while code is None and time.monotonic() < deadline:
                time.sleep(0.01)
                code = process.exitcode
            if code is not None and code != 0:
                return f"killed by signal {-code}" if code < 0 else f"exit status {code}"
        return "unknown cause"

    def cancel(self) -> None:
        """Stop the worker if it still runs and reap it (no-op otherwise)."""
        if self._executor is None:
            return
        for process in self._processes:
            with contextlib.suppress(OSError, ValueError, AssertionError):
                if process.is_alive():
                    process.terminate()
                process.join(_STOP_GRACE)
                if process.is_alive():
                    process.kill()
                    process.join()
        self._executor.shutdown(wait=True, cancel_futures=True)
        self._executor = None


def start(task: Callable[..., T], *args: Any, what: str, beside: bool | None = None) -> Job[T]:
    """Start ``task(*args)`` in a worker process while this one goes on.

    The task, its arguments and its value travel by pickle through the executor's pipes,
    in memory and between agvtrack's own processes only (nothing is written to disk, nothing
    is read from elsewhere): a task must be a module-level function (or a
    :func:`functools.partial` of one). The arguments are pickled by this call: the worker
    gets them as they are now, whatever the caller does with them afterwards.

    Parameters
    ----------
    task : callable
        A module-level function; its value must pickle.
    *args
        Its arguments (they must pickle).
    what : str
        What the task does, for error messages ("the online runs nn_online").
    beside : bool, optional
        ``True``: in a worker; ``False``: here, at once (an exception propagates from this
        call); ``None`` (default): in a worker when :func:`second_core_free`.

    Returns
    -------
    Job
        ``.result()`` waits for the value, ``.cancel()`` stops the worker.
    """
    if beside is None:
        beside = second_core_free()
    if not beside:
        return Job(what, _value=task(*args))
    executor = ProcessPoolExecutor(
        max_workers=1,
        mp_context=multiprocessing.get_context(START_METHOD),
        initializer=_die_with_parent,
        initargs=(os.getpid(),),
    )
    job: Job[T] = Job(what, executor)
    try:
        # pickled here and now, in memory: the executor would pickle them later, in its feeder
        # thread, and a caller that changes an argument after this call would race it
        job._future = executor.submit(_call, pickle.dumps((task, args)))
        # the executor keeps its worker processes in a private mapping (Python >= 3.14 has
        # terminate_workers(); before, this is the only handle to stop a running task)
        job._processes = list(getattr(executor, "_processes", {}).values())
    except BaseException:
        job.cancel()
        raise
    return job
