"""``agvtrack animate``: the vehicle on its path, one panel per run, as a GIF or MP4."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from agvtrack.cli.app import app, friendly_errors
from agvtrack.cli.options import option

__all__ = ["animate_command"]


@app.command("animate")
@friendly_errors
def animate_command(
    run_dirs: Annotated[
        list[Path],
        typer.Argument(
            metavar="RUN_DIR...",
            help="Run folders of simulate or reproduce, or SimResult NPZ files; a panel each.",
        ),
    ],
    out: Annotated[Path, option("Output file: .gif, or .mp4 with ffmpeg.")] = Path("run.gif"),
    fps: Annotated[float, option("Frames per second.")] = 20.0,
    every: Annotated[
        int | None, option("Show every N-th sample (default: real time at --fps).")
    ] = None,
    controllers: Annotated[
        str | None, option("Comma-separated labels of the runs to show, in order.")
    ] = None,
    member: Annotated[int, option("Batch member to animate.")] = 0,
    dpi: Annotated[int, option("Resolution; a panel is 4 inches square.")] = 80,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing --out file.")] = False,
) -> None:
    """Animate the vehicle's body and wheels on the path, with the reference point."""
    from agvtrack.report.animation import load_runs, write_animation

    select = [name.strip() for name in controllers.split(",")] if controllers else None
    runs = load_runs(run_dirs, member=member, select=select)
    info = write_animation(runs, out, fps=fps, every=every, dpi=dpi, overwrite=force)
    typer.echo(
        f"{info.path}: {info.frames} frames of {info.width}×{info.height} px at {info.fps:g} fps "
        f"(every {info.every} samples), {', '.join(runs)}"
    )
