"""Time a full default tuning run (what ``agvtrack tune`` does, without writing files).

Run by hand, never in the tests::

    /work/venv/bin/python benchmarks/bench_tuning.py                       # FOPID, paper
    /work/venv/bin/python benchmarks/bench_tuning.py --controller pid --topology mixer

Prints the wall time of the search (population generations, each one batched simulation, and
the compass-search polish), the number of simulated vehicles, the time per generation and per
simulated vehicle-run, and the cost reached, so a re-run also checks that the result is
reproducible (same seed, same cost).
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from agvtrack.tuning import SearchOptions, TuningProblem, tune_controller


def main() -> None:
    """Run one default tuning and print its timing."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controller", choices=("fopid", "pid"), default="fopid")
    parser.add_argument("--topology", choices=("paper", "mixer"), default="paper")
    parser.add_argument("--popsize", type=int, default=40)
    parser.add_argument("--generations", type=int, default=60)
    args = parser.parse_args()

    marks: list[float] = []
    start = time.perf_counter()

    def progress(step: int, total: int, best: float) -> None:
        marks.append(time.perf_counter() - start)

    result = tune_controller(
        TuningProblem(kind=args.controller, topology=args.topology),
        SearchOptions(popsize=args.popsize, generations=args.generations),
        progress=progress,
    )
    total = time.perf_counter() - start
    marks_array = np.array(marks)
    per_generation = np.diff(marks_array[: args.generations + 1])
    print(f"machine: {platform.machine()}, {platform.python_version()}, numpy {np.__version__}")
    print(
        f"{args.controller} ({args.topology}), DE {args.popsize} x {args.generations} + polish, "
        f"seed 0"
    )
    print(
        f"  search wall time      {result.wall_time:8.1f} s   (with the comparison {total:.1f} s)"
    )
    print(f"  simulated vehicles    {result.nfev:8d}       (40 s each, dt = 0.01 s)")
    print(f"  per generation        {np.median(per_generation):8.2f} s   (median, batch of P)")
    print(f"  per vehicle-run       {1e3 * result.wall_time / result.nfev:8.1f} ms")
    print(f"  cost                  {result.cost:.10g}   (method {result.method})")
    print(f"  comparison            {result.comparison}")


if __name__ == "__main__":
    main()
