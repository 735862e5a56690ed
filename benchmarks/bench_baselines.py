"""Compute per control step of the tracking baselines, NMPC's IPOPT solve times among them.

Run by hand, never in the tests::

    /work/venv/bin/python benchmarks/bench_baselines.py            # B = 1
    /work/venv/bin/python benchmarks/bench_baselines.py --batch 8

Each controller drives the paper's circle (40 s, 24 V limit, from rest on the reference, dt =
0.01 s) at its default sample time; the wall time of every ``controller.step`` call is recorded
(``time.perf_counter``), and for NMPC also the IPOPT solve times and iterations it records
itself. Printed: median and 95th percentile per step, the ratio to Kanayama's median in the same
run, and the position RMSE, so a re-run also checks the tracking.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
from threadpoolctl import threadpool_limits

from agvtrack.control.base import Controller, Observation
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.lqr import LQRController
from agvtrack.control.mpc import NMPCController
from agvtrack.control.pure_pursuit import PurePursuitController
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle


class _Timed(Controller):
    """Times every step of the wrapped controller."""

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.sample_time = inner.sample_time
        self.name = inner.name
        self.times: list[float] = []

    def reset(self, batch_size: int) -> None:
        self.inner.reset(batch_size)
        self.times = []

    def step(self, obs: Observation) -> np.ndarray:
        start = time.perf_counter()
        out = self.inner.step(obs)
        self.times.append(time.perf_counter() - start)
        return out

    def applied(self, voltages: np.ndarray) -> None:
        self.inner.applied(voltages)

    def config(self) -> dict:
        return self.inner.config()


def main() -> None:
    """Run every baseline once and print its compute per control step."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--duration", type=float, default=40.0)
    args = parser.parse_args()
    controllers = {
        "kanayama": KanayamaController(voltage_limit=24.0),
        "lqr": LQRController(voltage_limit=24.0),
        "pure_pursuit": PurePursuitController(voltage_limit=24.0),
        "nmpc": NMPCController(voltage_limit=24.0),
    }
    print(f"machine: {platform.machine()}, {platform.python_version()}, numpy {np.__version__}")
    print(f"paper circle, {args.duration:g} s, 24 V, B = {args.batch}")
    print(
        f"{'controller':14s}{'h [s]':>7s}{'median µs':>12s}{'p95 µs':>12s}{'× kanayama':>12s}"
        f"{'pos RMSE mm':>13s}"
    )
    baseline = None
    offsets = np.zeros((args.batch, 3))
    with threadpool_limits(limits=1):
        for name, ctl in controllers.items():
            timed = _Timed(ctl)
            result = simulate(
                Vehicle(),
                timed,
                Circle(duration=args.duration),
                voltage_limit=24.0,
                pose_offset=offsets,
            )
            times = np.asarray(timed.times) * 1e6
            median = float(np.median(times))
            baseline = median if baseline is None else baseline
            rmse = 1e3 * float(np.mean(result.metrics()["position_rmse"]))
            print(
                f"{name:14s}{ctl.sample_time:7.2f}{median:12.1f}{np.percentile(times, 95):12.1f}"
                f"{median / baseline:12.1f}{rmse:13.2f}"
            )
            if isinstance(ctl, NMPCController):
                cfg = ctl.config()
                solves = np.asarray(ctl.solve_times) * 1e3
                print(
                    f"  IPOPT: {cfg['solves']} solves, mean {1e3 * cfg['mean_solve_time']:.2f} ms,"
                    f" median {np.median(solves):.2f} ms, max {solves.max():.2f} ms; "
                    f"iterations mean {cfg['mean_iterations']:.2f}, first {ctl.iterations[0]}; "
                    f"failures {cfg['failures']}"
                )


if __name__ == "__main__":
    main()
