"""Options that several commands share, as typer ``Annotated`` aliases: one wording, one place.

A command declares ``out: OutFolder = Path("runs/simulate")``; the default stays with the
command, the name, type and help come from here. Options whose help names what the command
seeds or reads are built by :func:`seed_option` and :func:`config_option`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from agvtrack.cli.app import force_option

#: Largest seed any command takes (it fits the int64 that seeds are stored in).
SEED_MAX = 2**63 - 1

__all__ = [
    "Duration",
    "Force",
    "OutFolder",
    "Scheduler",
    "Trajectory",
    "SEED_MAX",
    "config_option",
    "count_option",
    "duration_option",
    "option",
    "quick_option",
    "seed_option",
]

#: ``--out``: the command's output folder.
OutFolder = Annotated[Path, typer.Option("--out", help="Output folder.")]
#: ``--force``: replace an earlier run folder of agvtrack.
Force = Annotated[bool, force_option()]
#: ``--scheduler``: where a distributed command runs its tasks.
Scheduler = Annotated[
    str | None,
    typer.Option(
        "--scheduler", help="dask scheduler address or local-cluster:N (default: in-process)."
    ),
]
#: ``--trajectory``: the reference by name.
Trajectory = Annotated[
    str | None,
    typer.Option(
        "--trajectory",
        help="Reference: circle (default), line, lemniscate, sinusoid, rounded_square.",
    ),
]


def option(help: str, *names: str) -> Any:
    """``typer.Option(*names, help=help)``: a command's own option, declared on one line."""
    return typer.Option(*names, help=help)


def _range_callback(minimum: int, maximum: int) -> Any:
    """A typer callback refusing an integer outside ``[minimum, maximum]`` as
    ``--NAME: got VALUE; expected an integer in [minimum, maximum]`` (before any work)."""

    def callback(context: typer.Context, parameter: Any, value: Any) -> Any:
        if value is None or context.resilient_parsing:
            return value
        from agvtrack import _validate as check  # numpy: only once a value is parsed

        name = max(parameter.opts, key=len) if parameter.opts else parameter.name
        values = value if isinstance(value, list | tuple) else [value]
        for item in values:
            check.integer(name, item, minimum=minimum, maximum=maximum)
        return value

    return callback


def count_option(help: str, minimum: int, maximum: int, *names: str) -> Any:
    """An integer option with a range: ``help`` and ``names`` as :func:`option`, and a value
    outside ``[minimum, maximum]`` refused at parse time with one line naming the option.

    Every integer a command takes has a range: an unbounded one (``--generations 1e9``,
    ``--popsize 2**64``) would run for years or overflow the arrays it sizes.
    """
    return typer.Option(*names, help=help, callback=_range_callback(minimum, maximum))


def duration_option(default: str) -> Any:
    """``--duration``, the simulated time [s] of a run, documented with the command's default."""
    return typer.Option("--duration", help=f"Simulated time \\[s] ({default}).")


def quick_option(budget: str) -> Any:
    """``--quick``, documented as the smaller budget it gives (``budget``)."""
    return typer.Option("--quick", help=f"A small budget: {budget}.")


#: ``--duration`` of a run on one reference.
Duration = Annotated[float | None, duration_option("default: the reference's")]


def seed_option(what: str) -> Any:
    """``--seed``, documented as the seed (>= 0) of ``what``, in ``[0, SEED_MAX]``."""
    return typer.Option(
        "--seed", help=f"Seed (>= 0) of {what}.", callback=_range_callback(0, SEED_MAX)
    )


def config_option(what: str) -> Any:
    """``--config``, documented as the TOML configuration ``what`` (a name and a pointer)."""
    return typer.Option("--config", help=f"TOML {what}.")
