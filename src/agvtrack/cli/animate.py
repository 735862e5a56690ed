"""``agvtrack animate``: the vehicle on its path, one panel per run, as a GIF or MP4."""

from __future__ import annotations

import stat
from pathlib import Path
from typing import Annotated

import typer

from agvtrack.cli.app import app, friendly_errors
from agvtrack.cli.options import count_option, option

__all__ = ["MAX_DPI", "MAX_FPS", "MIN_DPI", "animate_command"]

#: Range of --dpi (a panel is 4 inches square: 40 to 4000 pixels).
MIN_DPI, MAX_DPI = 10, 1000
#: Largest --fps [1/s].
MAX_FPS = 1000.0


def _check_run_files(run_dir: Path) -> float:
    """Refuse a run whose files are too large to read, or are not regular files, before any
    is read (the animation reads them whole); return the memory reading them takes [bytes]."""
    from agvtrack._validate import csv_table_bytes
    from agvtrack.errors import ConfigError
    from agvtrack.io import (
        MAX_FILE_BYTES,
        check_path_length,
        count_csv_cells,
        format_size,
        npz_array_bytes,
    )

    check_path_length("RUN_DIR", run_dir)
    if run_dir.is_dir():
        candidates = [
            *run_dir.glob("*.npz"),
            *run_dir.glob("timeseries/*.npz"),
            run_dir / "timeseries.csv",
        ]
    else:
        candidates = [run_dir]
    planned = 0.0
    for path in candidates:
        if not (path.exists() or path.is_symlink()):
            continue
        try:
            info = path.stat()
        except OSError as exc:
            raise ConfigError("RUN_DIR", str(path), f"a readable file ({exc.strerror})") from None
        if not stat.S_ISREG(info.st_mode):
            raise ConfigError("RUN_DIR", str(path), "a regular file (not a device or pipe)")
        if info.st_size == 0:  # numpy would warn on standard error before refusing it
            raise ConfigError(
                "RUN_DIR", str(path), "a file written by agvtrack (this one is empty)"
            )
        limit = MAX_FILE_BYTES["csv" if path.suffix == ".csv" else "npz"]
        if info.st_size > limit:
            raise ConfigError(
                "RUN_DIR",
                str(path),
                f"a file of at most {format_size(limit)} (this one holds "
                f"{format_size(info.st_size)})",
            )
        if path.suffix == ".csv":
            with open(path, "rb") as handle:
                planned += csv_table_bytes(info.st_size, *count_csv_cells(handle))
        else:
            planned += npz_array_bytes(path)
    return planned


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
        int | None,
        count_option("Show every N-th sample (default: real time at --fps).", 1, 10**9),
    ] = None,
    controllers: Annotated[
        str | None, option("Comma-separated labels of the runs to show, in order.")
    ] = None,
    member: Annotated[int, count_option("Batch member to animate.", 0, 10**9)] = 0,
    dpi: Annotated[
        int, count_option("Resolution; a panel is 4 inches square.", MIN_DPI, MAX_DPI)
    ] = 80,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing --out file.")] = False,
) -> None:
    """Animate the vehicle's body and wheels on the path, with the reference point."""
    from agvtrack import _validate as check
    from agvtrack.errors import ConfigError
    from agvtrack.io import check_path_length

    if not check.positive("--fps", fps, "1/s") <= MAX_FPS:
        raise ConfigError("--fps", fps, f"a number in (0, {MAX_FPS:g}] [1/s]")
    check_path_length("--out", out)
    planned = sum(_check_run_files(run_dir) for run_dir in run_dirs)
    check.check_memory(
        "RUN_DIR",
        ", ".join(map(str, run_dirs)),
        planned,
        "loading the runs' time series",
        smaller="file",
    )
    from agvtrack.report.animation import load_runs, write_animation

    select = [name.strip() for name in controllers.split(",")] if controllers else None
    runs = load_runs(run_dirs, member=member, select=select)
    from agvtrack.progress import stage

    with stage(f"writing {out}"):
        info = write_animation(runs, out, fps=fps, every=every, dpi=dpi, overwrite=force)
    typer.echo(
        f"{info.path}: {info.frames} frames of {info.width}×{info.height} px at {info.fps:g} fps "
        f"(every {info.every} samples), {', '.join(runs)}"
    )
