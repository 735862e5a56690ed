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

__all__ = [
    "Duration",
    "Force",
    "OutFolder",
    "Scheduler",
    "Trajectory",
    "config_option",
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


def duration_option(default: str) -> Any:
    """``--duration``, the simulated time [s] of a run, documented with the command's default."""
    return typer.Option("--duration", help=f"Simulated time \\[s] ({default}).")


def quick_option(budget: str) -> Any:
    """``--quick``, documented as the smaller budget it gives (``budget``)."""
    return typer.Option("--quick", help=f"A small budget: {budget}.")


#: ``--duration`` of a run on one reference.
Duration = Annotated[float | None, duration_option("default: the reference's")]


def seed_option(what: str) -> Any:
    """``--seed``, documented as the seed (>= 0) of ``what``."""
    return typer.Option("--seed", help=f"Seed (>= 0) of {what}.")


def config_option(what: str) -> Any:
    """``--config``, documented as the TOML configuration ``what`` (a name and a pointer)."""
    return typer.Option("--config", help=f"TOML {what}.")
