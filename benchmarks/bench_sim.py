"""Simulator speed: one 40 s paper-circle run, and vehicle-steps per second for batches.

Run by hand (results go to docs/benchmarks.md)::

    python benchmarks/bench_sim.py [--repeats 5]

Targets: one 40 s run at the default step in at most 0.4 s (1/100 of the simulated time);
a batch of 1000 vehicles at >= 2 million vehicle-steps per second.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from agvtrack.control.fopid import FOPIDController
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.open_loop import OpenLoopController
from agvtrack.control.pid import PIDController
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle


def best_of(repeats: int, run) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    vehicle = Vehicle()
    circle = Circle()
    steps = round(circle.duration / 0.01)
    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}")
    print(f"one 40 s paper-circle run ({steps} RK4 steps of 0.01 s), best of {args.repeats}:")
    controllers = {
        "open loop": lambda: OpenLoopController(vehicle.steady_voltages(0.25, -2 * np.pi / 40)),
        "pid (paper)": lambda: PIDController.default("paper"),
        "fopid (paper)": lambda: FOPIDController.default("paper"),
        "kanayama": lambda: KanayamaController(vehicle.params),
    }
    for name, make in controllers.items():
        seconds = best_of(args.repeats, lambda make=make: simulate(vehicle, make(), circle))
        print(
            f"  {name:12s} {seconds:7.3f} s   ({seconds / circle.duration:.4f} of simulated time)"
        )
    print("vehicle-steps per second, pid (paper), batch of B vehicles with pose offsets:")
    rng = np.random.default_rng(0)
    for batch in (1, 100, 1000):
        offsets = rng.normal(0.0, 0.1, (batch, 3))
        seconds = best_of(
            max(1, args.repeats // (1 if batch < 1000 else 2)),
            lambda offsets=offsets: simulate(
                vehicle, PIDController.default("paper"), circle, pose_offset=offsets
            ),
        )
        rate = batch * steps / seconds
        print(f"  B = {batch:5d}: {seconds:7.3f} s, {rate / 1e6:7.3f} M vehicle-steps/s")


if __name__ == "__main__":
    main()
