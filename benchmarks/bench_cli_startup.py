"""Start-up time of the command line against its floor, ``python -c "import numpy"``.

Runs, interleaved in one process so that a shared machine's load falls on all of them alike,
``python -c "import numpy"`` (the floor), ``python -m agvtrack --help`` and
``python -m agvtrack simulate --help``, each ``--repeats`` times, and prints the median wall
time [ms] of each and its ratio to the floor (the target is at most 3). The commands run with
this tree's ``src`` (or ``--src``, another checkout's, to compare) first on ``PYTHONPATH`` and
their output discarded.

    PYTHONPATH=src python benchmarks/bench_cli_startup.py --repeats 21
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"

#: Label and arguments of ``python`` for each timed command; the first is the floor.
COMMANDS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ('python -c "import numpy"', ("-c", "import numpy")),
    ("python -m agvtrack --help", ("-m", "agvtrack", "--help")),
    ("python -m agvtrack simulate --help", ("-m", "agvtrack", "simulate", "--help")),
)


def time_once(arguments: tuple[str, ...], env: dict[str, str]) -> float:
    """Wall time [s] of one ``python`` run with ``arguments`` (it must exit with status 0)."""
    start = time.perf_counter()
    subprocess.run(
        [sys.executable, *arguments],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        check=True,
    )
    return time.perf_counter() - start


def measure(repeats: int, src: Path = SRC) -> dict[str, list[float]]:
    """Wall times [s] of every command of :data:`COMMANDS` with ``src`` first on the path,
    ``repeats`` rounds interleaved (one warm-up round first, not counted: it fills the file
    cache and writes the bytecode)."""
    env = {**os.environ, "PYTHONPATH": f"{src}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    env["COLUMNS"] = "100"  # the help's width, whatever the terminal
    times: dict[str, list[float]] = {label: [] for label, _ in COMMANDS}
    for round_ in range(repeats + 1):
        for label, arguments in COMMANDS:
            elapsed = time_once(arguments, env)
            if round_:
                times[label].append(elapsed)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=21, help="Timed rounds (default 21).")
    parser.add_argument(
        "--src", type=Path, default=SRC, help="The src folder to time (default: this tree's)."
    )
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats: got {args.repeats}; expected an integer >= 1")
    times = measure(args.repeats, args.src)
    floor = statistics.median(times[COMMANDS[0][0]])
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"{args.repeats} interleaved rounds of {args.src}; nproc {os.cpu_count()}; load {load}")
    print(f"{'command':<38} {'median [ms]':>12} {'min [ms]':>9} {'x floor':>8}")
    for label, _ in COMMANDS:
        median = statistics.median(times[label])
        print(
            f"{label:<38} {1e3 * median:>12.0f} {1e3 * min(times[label]):>9.0f} "
            f"{median / floor:>8.2f}"
        )


if __name__ == "__main__":
    main()
