"""Progress bars for long work: simulations, tuning generations, training epochs.

One constructor, :func:`progress_bar`, builds every bar agvtrack shows, with optional named
fields (``best cost``, ``perf`` …) shown beside the count, and :func:`training_callback` turns a
bar into the per-epoch ``progress`` callback of :func:`agvtrack.nn.train`.

On a terminal the bar is rich's live display. When standard error is not a terminal (a log file,
a CI job, a pipe) it is plain lines instead, ``HH:MM:SS command: what, n/N, figures, elapsed``,
never wrapped: one at least every :data:`HEARTBEAT_SECONDS` of work, whether or not the task
was updated meanwhile, and one when it ends. A task that fails sooner writes nothing: a bad
input stays one ``error:`` line.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Self

if TYPE_CHECKING:
    from rich.console import Console
    from rich.progress import Progress

__all__ = [
    "HEARTBEAT_SECONDS",
    "LineProgress",
    "TRAINING_FIELDS",
    "format_value",
    "progress_bar",
    "set_command",
    "stop_heartbeats",
    "stage",
    "training_callback",
]

#: Longest time [s] between two progress lines of a running task on a non-terminal standard
#: error (the promise to users is a line at least every 10 s; this leaves room for a late
#: heartbeat thread).
HEARTBEAT_SECONDS = 5.0

_command = "agvtrack"
_clock = time.monotonic  # [s]; a test may move it by hand
_running: set[LineProgress] = set()  # the bars whose heartbeat thread runs


def set_command(name: str) -> None:
    """Name the command (``tune``, ``simulate`` …) that the progress lines start with."""
    global _command
    _command = name


def stop_heartbeats() -> None:
    """Stop every heartbeat, so that no progress line follows a command's error line."""
    for bar in list(_running):
        bar.stop(flush=False)


def progress_bar(
    *fields: str, console: Console | None = None, transient: bool = False, disable: bool = False
) -> Progress | LineProgress:
    """A progress bar: description, bar, ``completed/total``, the named fields, elapsed.

    Parameters
    ----------
    *fields : str
        Names of task fields shown as ``name value`` (set them with ``add_task(..., name=...)``
        and ``update(task, name=...)``).
    console : rich.console.Console, optional
        Where to draw (standard error of the command line by default). When it is not a
        terminal the bar is a :class:`LineProgress` (plain timestamped lines).
    transient : bool
        Remove the bar when done (terminal only: lines once written stay).
    disable : bool
        Draw nothing (the bar's methods still work), for callers whose progress is optional.
    """
    from rich.console import Console

    console = console or Console(stderr=True)
    if not disable and not console.is_terminal:
        return LineProgress(*fields, console=console)
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    columns = [
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed:.0f}/{task.total:.0f}"),
        *(TextColumn(f"{name.replace('_', ' ')} {{task.fields[{name}]}}") for name in fields),
        TimeElapsedColumn(),
    ]
    return Progress(*columns, console=console, transient=transient, disable=disable)


@contextlib.contextmanager
def stage(
    description: str, *, console: Console | None = None, disable: bool = False
) -> Iterator[None]:
    """A one-step task around a block of work that counts nothing of its own (a wait, a file
    written): a bar on a terminal; off one, a heartbeat line while it runs and one at its end.

    Parameters
    ----------
    description : str
        What the block does (``writing run.gif``).
    console : rich.console.Console, optional
        As for :func:`progress_bar`.
    disable : bool
        Show nothing.
    """
    with progress_bar(console=console, transient=True, disable=disable) as bar:
        task = bar.add_task(description, total=1)
        yield
        bar.update(task, completed=1)


@dataclass
class _LineTask:
    """The last state of one task of a :class:`LineProgress` (times from ``time.monotonic``)."""

    description: str
    total: float | None
    completed: float
    fields: dict[str, Any]
    started: float
    last_line: float = -math.inf
    written: tuple[Any, ...] | None = None  # the state last written (see ``state``)
    finished: bool = False

    @property
    def state(self) -> tuple[Any, ...]:
        """What a line shows, the elapsed time aside."""
        return (self.description, self.completed, self.total, tuple(self.fields.items()))

    @property
    def done(self) -> bool:
        return bool(self.total) and self.completed >= self.total  # type: ignore[operator]


class LineProgress:
    """Progress as plain timestamped lines, for a standard error that is not a terminal.

    It takes the calls of :class:`rich.progress.Progress` that agvtrack makes (``add_task``,
    ``update``, ``advance``, ``start``, ``stop``, use as a context manager). A line is written
    when a task completes, on an update at least :data:`HEARTBEAT_SECONDS` after the task's
    start or previous line, from a daemon thread while the bar is started whenever a task has had
    no line for that long (the last state, with the elapsed time), and by :meth:`stop` for a
    state not yet written. Leaving the ``with`` block by an exception writes nothing more.

    Parameters
    ----------
    *fields : str
        Names of task fields written as ``name value``.
    console : rich.console.Console
        Where to write (lines are soft-wrapped: never broken at the console's width).
    """

    def __init__(self, *fields: str, console: Console) -> None:
        self.console = console
        self._fields = fields
        self._tasks: dict[int, _LineTask] = {}
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # rich.progress.Progress's interface -------------------------------------------------------

    def add_task(
        self,
        description: str,
        start: bool = True,
        total: float | None = 100.0,
        completed: float = 0,
        visible: bool = True,
        **fields: Any,
    ) -> int:
        """Add a task (its first line comes with its end or its first heartbeat); returns its
        id."""
        with self._lock:
            task_id = len(self._tasks)
            now = _clock()
            self._tasks[task_id] = _LineTask(
                description, total, completed, dict(fields), now, last_line=now
            )
        self.start()
        return task_id

    def update(
        self,
        task_id: int,
        *,
        total: float | None = None,
        completed: float | None = None,
        advance: float | None = None,
        description: str | None = None,
        visible: bool | None = None,
        refresh: bool = False,
        **fields: Any,
    ) -> None:
        """Change a task; write a line if it completed or its last line is old enough."""
        with self._lock:
            task = self._tasks[task_id]
            if total is not None:
                task.total = total
            if completed is not None:
                task.completed = completed
            if advance is not None:
                task.completed += advance
            if description is not None:
                task.description = description
            task.fields.update(fields)
            if task.done and not task.finished:
                task.finished = True
                self._write(task_id)
            elif _clock() - task.last_line >= HEARTBEAT_SECONDS:
                self._write(task_id)

    def advance(self, task_id: int, advance: float = 1) -> None:
        """Advance a task by ``advance`` steps."""
        self.update(task_id, advance=advance)

    def start(self) -> None:
        """Start the heartbeat (idempotent)."""
        with self._lock:
            if self._thread is not None:
                return
            self._stop.clear()
            self._thread = threading.Thread(
                target=self._beat, name="agvtrack-progress", daemon=True
            )
            self._thread.start()
            _running.add(self)

    def stop(self, flush: bool = True) -> None:
        """Stop the heartbeat and, if ``flush``, write the last state of every task not yet
        written."""
        with self._lock:
            thread, self._thread = self._thread, None
            self._stop.set()
            _running.discard(self)
        if thread is not None and thread is not threading.current_thread():
            thread.join()
        if not flush:
            return
        with self._lock:
            for task_id, task in self._tasks.items():
                if task.written != task.state:
                    self._write(task_id)

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc_info: object) -> None:
        self.stop(flush=exc_type is None)  # on an error, its own line tells what happened

    # lines -----------------------------------------------------------------------------------

    def line(self, task_id: int) -> str:
        """The line of a task's current state (without writing it)."""
        task = self._tasks[task_id]
        count = (
            f"{task.completed:.0f}/{task.total:.0f}" if task.total else f"{task.completed:.0f}/?"
        )
        parts = [task.description, count]
        parts += [
            f"{name.replace('_', ' ')} {task.fields[name]}"
            for name in self._fields
            if name in task.fields
        ]
        parts.append(f"elapsed {_elapsed(_clock() - task.started)}")
        return f"{time.strftime('%H:%M:%S')} {_command}: {', '.join(parts)}"

    def _write(self, task_id: int) -> None:
        task = self._tasks[task_id]
        self.console.print(
            self.line(task_id), markup=False, highlight=False, emoji=False, soft_wrap=True
        )
        task.last_line = _clock()
        task.written = task.state

    def _beat(self) -> None:
        """The heartbeat thread: a line for every unfinished task silent for too long."""
        while not self._stop.wait(HEARTBEAT_SECONDS / 5):
            with self._lock:
                if self._stop.is_set():
                    return
                now = _clock()
                for task_id, task in self._tasks.items():
                    if not task.finished and now - task.last_line >= HEARTBEAT_SECONDS:
                        self._write(task_id)


def _elapsed(seconds: float) -> str:
    """``2.5 s`` below 10 s, ``12 s`` below a minute, else ``h:mm:ss``."""
    if seconds < 10:
        return f"{seconds:.1f} s"
    if seconds < 60:
        return f"{seconds:.0f} s"
    minutes, secs = divmod(int(seconds), 60)
    return f"{minutes // 60}:{minutes % 60:02d}:{secs:02d}"


def format_value(value: float) -> str:
    """Compact scientific notation for bar fields (``-`` when not finite)."""
    return "-" if not math.isfinite(value) else f"{value:.3e}"


TRAINING_FIELDS = ("perf", "vperf", "mu")


def training_callback(bar: Progress | LineProgress, task: Any) -> Callable[[dict[str, Any]], None]:
    """The ``progress`` callback of :func:`agvtrack.nn.train` that advances ``task`` of ``bar``.

    The bar must have been built with :data:`TRAINING_FIELDS`.
    """

    def update(row: dict[str, Any]) -> None:
        bar.update(
            task,
            completed=row["epoch"],
            **{name: format_value(row[name]) for name in TRAINING_FIELDS},
        )

    return update
