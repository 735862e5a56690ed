"""Progress bars for long work: simulations, tuning generations, training epochs.

One constructor, :func:`progress_bar`, builds every bar agvtrack shows (rich), with optional
named fields (``best cost``, ``perf`` …) shown beside the count, and :func:`training_callback`
turns a bar into the per-epoch ``progress`` callback of :func:`agvtrack.nn.train`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, Progress, TaskID, TextColumn, TimeElapsedColumn


def progress_bar(
    *fields: str, console: Console | None = None, transient: bool = False, disable: bool = False
) -> Progress:
    """A rich progress bar: description, bar, ``completed/total``, the named fields, elapsed.

    Parameters
    ----------
    *fields : str
        Names of task fields shown as ``name value`` (set them with ``add_task(..., name=...)``
        and ``update(task, name=...)``).
    console : rich.console.Console, optional
        Where to draw (standard error of the command line by default).
    transient : bool
        Remove the bar when done.
    disable : bool
        Draw nothing (the bar's methods still work), for callers whose progress is optional.
    """
    columns = [
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed:.0f}/{task.total:.0f}"),
        *(TextColumn(f"{name.replace('_', ' ')} {{task.fields[{name}]}}") for name in fields),
        TimeElapsedColumn(),
    ]
    return Progress(
        *columns, console=console or Console(stderr=True), transient=transient, disable=disable
    )


def format_value(value: float) -> str:
    """Compact scientific notation for bar fields (``-`` when not finite)."""
    return "-" if not math.isfinite(value) else f"{value:.3e}"


TRAINING_FIELDS = ("perf", "vperf", "mu")


def training_callback(bar: Progress, task: TaskID) -> Callable[[dict[str, Any]], None]:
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
