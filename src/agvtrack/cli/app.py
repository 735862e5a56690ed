"""The ``agvtrack`` Typer application and its error handling."""

from __future__ import annotations

import sys
from collections.abc import Callable
from functools import wraps
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from agvtrack.errors import AgvtrackError

app = typer.Typer(
    name="agvtrack",
    help="Tracking control of differential-drive AGVs: simulate, tune, train, reproduce.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
console = Console(stderr=True)


@app.callback()
def main() -> None:
    """Trajectory-tracking control of differential-drive AGVs."""


F = TypeVar("F", bound=Callable[..., Any])


def friendly_errors(command: F) -> F:
    """Turn agvtrack's own errors into a one-line message and exit status 2."""

    @wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return command(*args, **kwargs)
        except AgvtrackError as exc:
            # The message is plain text: brackets in it ("[s]", "['paper', 'mixer']") are not
            # markup.
            console.print(
                f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True
            )
            sys.exit(2)

    return wrapper  # type: ignore[return-value]
