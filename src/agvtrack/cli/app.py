"""The ``agvtrack`` Typer application and its error handling.

Conventions shared by every command: results on standard output (:data:`stdout`), progress,
warnings and errors on standard error (:data:`console`); a bad option, configuration field or
input file answers with one line ``error: FIELD: got VALUE; expected ...`` and exit status 2,
Ctrl-C with one line and exit status 130, never a traceback.
"""

from __future__ import annotations

import shlex
import sys
from collections.abc import Callable, Sequence
from functools import wraps
from typing import Annotated, Any, NoReturn, TypeVar

import typer
from rich.console import Console
from rich.markup import escape
from typer.core import TyperGroup

from agvtrack import __version__, _interrupts
from agvtrack.errors import AgvtrackError

__all__ = [
    "app",
    "console",
    "stdout",
    "command_line",
    "friendly_errors",
    "log_line",
    "print_error",
]

#: Progress, warnings and errors.
console = Console(stderr=True)
if not console.is_terminal:
    console.soft_wrap = True  # a log file's lines are not broken at rich's default 80 columns
#: Results (the one summary line or table of a command).
stdout = Console(highlight=False, soft_wrap=True)

#: Exit status of a bad option or input, and of an interrupted run.
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = _interrupts.EXIT_INTERRUPTED


def command_line() -> str:
    """The command as typed, its arguments shell-quoted: ``agvtrack train-tracker --seed 3``."""
    return "agvtrack " + shlex.join(sys.argv[1:])


def log_line(line: str) -> None:
    """One line of progress text on standard error, as it is (no highlighting)."""
    console.print(line, highlight=False)


def print_error(message: str) -> None:
    """One line ``error: message`` on standard error (brackets in the message are text)."""
    progress = sys.modules.get("agvtrack.progress")
    if progress is not None:
        progress.stop_heartbeats()  # a bar left running must not write after the error
    console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)


def _interrupted() -> bool:
    return _interrupts.interrupted()


def _exit_interrupted(message: str) -> NoReturn:
    _interrupts.exit_interrupted(message, write=print_error)


# Typer may vendor its own click: find the classes through the exception it exports.
_ClickException = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")


class _OneLineErrors(TyperGroup):
    """A command group whose usage errors are one line, not a usage text and a panel."""

    def get_help_option(self, ctx: Any) -> Any:
        option = super().get_help_option(ctx)
        # Typer coerces every option value but a bool through pydantic: the group's --help,
        # absent from `agvtrack COMMAND --help`, is None unless it defaults to False, and would
        # import pydantic (a fifth of that help's time) to coerce nothing.
        if option is not None and option.default is None:
            option.default = False
        return option

    def main(
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        **extra: Any,
    ) -> Any:
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        _interrupts.install()
        try:
            value = super().main(args, prog_name, complete_var, False, **extra)
        except _ClickException as exc:
            context = getattr(exc, "ctx", None)
            if type(exc).__name__ == "NoArgsIsHelpError" and context is not None:
                typer.echo(context.get_help(), err=True)
            else:
                print_error(exc.format_message())
            sys.exit(exc.exit_code)
        except AgvtrackError as exc:  # an option's callback refused its value
            print_error(str(exc))
            sys.exit(EXIT_BAD_INPUT)
        except (typer.Abort, KeyboardInterrupt):
            _exit_interrupted("interrupted")
        if value == EXIT_INTERRUPTED and _interrupted():
            # typer returns a Ctrl-C while it parses the options as a silent status 130
            _exit_interrupted("interrupted")
        sys.exit(value if isinstance(value, int) else 0)

    def resolve_command(self, ctx: Any, args: list[str]) -> Any:
        name, command, rest = super().resolve_command(ctx, args)
        if command is not None:
            from agvtrack import progress

            progress.set_command(command.name)  # progress lines name their command
        return name, command, rest


app = typer.Typer(
    name="agvtrack",
    cls=_OneLineErrors,
    help="Tracking control of differential-drive AGVs: simulate, tune, train, reproduce.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _show_version(value: bool) -> None:
    if value:
        stdout.print(f"agvtrack {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_show_version, is_eager=True, help="Show the version and exit."
        ),
    ] = False,
) -> None:
    """Trajectory-tracking control of differential-drive AGVs."""


F = TypeVar("F", bound=Callable[..., Any])


def _os_error_line(exc: OSError) -> str:
    """One line for an error of the system (a full disk, a file removed meanwhile)."""
    import errno

    where = f"{exc.filename}: " if exc.filename else ""
    reason = exc.strerror or str(exc)
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return (
            f"{where}{reason}: free some space or choose another --out; an output folder "
            "begun is left as NAME.failed"
        )
    return f"{where}{reason}; an output folder begun is left as NAME.failed"


def friendly_errors(command: F) -> F:
    """Turn agvtrack's own errors into one line and exit status 2, Ctrl-C into exit 130."""

    @wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return command(*args, **kwargs)
        except AgvtrackError as exc:
            print_error(str(exc))
            sys.exit(EXIT_BAD_INPUT)
        except KeyboardInterrupt:
            _exit_interrupted("interrupted (Ctrl-C); an output folder begun is left as NAME.failed")
        except OSError as exc:
            if _interrupted():
                _exit_interrupted(
                    "interrupted (Ctrl-C); an output folder begun is left as NAME.failed"
                )
            print_error(_os_error_line(exc))
            sys.exit(EXIT_BAD_INPUT)
        except MemoryError:
            print_error(
                "out of memory: choose a smaller run (shorter duration, fewer samples or "
                "members) or lower AGVTRACK_MEMORY_LIMIT so that agvtrack refuses it up front"
            )
            sys.exit(EXIT_BAD_INPUT)
        except Exception:
            if not _interrupted():
                raise
            _exit_interrupted("interrupted (Ctrl-C); an output folder begun is left as NAME.failed")

    return wrapper  # type: ignore[return-value]


def force_option() -> Any:
    """The ``--force`` option every command with ``--out`` takes."""
    return typer.Option(
        "--force", help="Replace OUT if it is an earlier agvtrack run folder (never other files)."
    )
