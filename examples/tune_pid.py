"""Tune the two-loop PID on the paper's circle; prints the gains behind ``PIDController.default``.

Search: differential evolution (``agvtrack.tuning.differential_evolution``, DE/rand/1/bin)
followed by a compass-search polish (``agvtrack.tuning.refine``). Each generation is ONE
batched closed-loop simulation: every population member is a batch member with its own gains.

Scenario: the paper's circle (v_d = 0.25 m/s, 40 s lap, clockwise), the vehicle at rest at the
origin heading +x, 40 s, dt = sample time = 0.01 s, default plant (Tables 1-2), no saturation.

Cost: ITAE(heading error [rad]) + ITAE(speed error [m/s]) [s²], plus a penalty
``10 · max(0, peak |E| − 24 V)`` so the tuned loops stay within a 24 V drive without
saturating; diverged members cost +inf. The derivative filter time constant is fixed at
0.02 s (two samples); the six searched gains are (kp, ki, kd) of the heading and speed loops.

Usage::

    python examples/tune_pid.py --topology paper
    python examples/tune_pid.py --topology mixer --generations 60 --popsize 40
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from agvtrack import metrics
from agvtrack.control.base import TwoLoopController
from agvtrack.control.pid import PIDChannel
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle
from agvtrack.tuning import differential_evolution, refine
from agvtrack.vehicle import Vehicle

DERIVATIVE_FILTER = 0.02  # [s]
PEAK_LIMIT = 24.0  # [V]
PENALTY = 10.0  # cost per volt above PEAK_LIMIT
BOUNDS = np.array(
    [
        [0.0, 150.0],  # heading kp [V/rad]
        [0.0, 150.0],  # heading ki [V/(rad s)]
        [0.0, 10.0],  # heading kd [V s/rad]
        [0.0, 150.0],  # speed kp [V/(m/s)]
        [0.0, 150.0],  # speed ki [V/m]
        [0.0, 10.0],  # speed kd [V s^2/m]
    ]
)


def make_controller(x: np.ndarray, topology: str) -> TwoLoopController:
    """A batched two-loop PID with one gain set per row of ``x`` (shape (P, 6))."""
    x = np.atleast_2d(x)
    heading = PIDChannel(x[:, 0], x[:, 1], x[:, 2], derivative_filter=DERIVATIVE_FILTER)
    speed = PIDChannel(x[:, 3], x[:, 4], x[:, 5], derivative_filter=DERIVATIVE_FILTER)
    return TwoLoopController(heading, speed, topology=topology, sample_time=0.01, name="pid")


def evaluate(x: np.ndarray, topology: str) -> dict[str, np.ndarray]:
    """Closed-loop metrics and cost of every gain set in ``x`` (shape (P, 6))."""
    x = np.atleast_2d(x)
    result = simulate(
        Vehicle(),
        make_controller(x, topology),
        Circle(),
        batch_size=x.shape[0],
        on_divergence="flag",
    )
    t = result.t
    itae = metrics.itae(result.heading_error, t) + metrics.itae(result.speed_error, t)
    peak = metrics.peak_voltage(result.voltages, t)
    cost = itae + PENALTY * np.maximum(0.0, peak - PEAK_LIMIT)
    cost = np.where(result.diverged, np.inf, cost)
    out = result.metrics()
    out["cost"] = cost
    out["itae_sum"] = itae
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--topology", choices=("paper", "mixer"), default="paper")
    parser.add_argument("--generations", type=int, default=60)
    parser.add_argument("--popsize", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    def cost(population: np.ndarray) -> np.ndarray:
        return evaluate(population, args.topology)["cost"]

    def report(generation: int, best: float) -> None:
        if generation % 10 == 0:
            print(f"  generation {generation:3d}: best cost {best:.6f}", flush=True)

    start = time.perf_counter()
    found = differential_evolution(
        cost,
        BOUNDS,
        popsize=args.popsize,
        generations=args.generations,
        seed=args.seed,
        progress=report,
    )
    print(f"differential evolution: cost {found.cost:.6f} after {found.nfev} simulations")
    polished = refine(cost, found, BOUNDS)
    wall = time.perf_counter() - start
    x = polished.x
    m = evaluate(x, args.topology)
    print(f"refined: cost {polished.cost:.6f}, {polished.nfev} simulations, {wall:.0f} s wall")
    print(f"topology {args.topology!r}, seed {args.seed}")
    print(
        f"heading = PIDGains(kp={x[0]:.4g}, ki={x[1]:.4g}, kd={x[2]:.4g}, "
        f"derivative_filter={DERIVATIVE_FILTER})"
    )
    print(
        f"speed   = PIDGains(kp={x[3]:.4g}, ki={x[4]:.4g}, kd={x[5]:.4g}, "
        f"derivative_filter={DERIVATIVE_FILTER})"
    )
    for key in (
        "cost",
        "itae_sum",
        "heading_rmse",
        "heading_final",
        "speed_rmse",
        "speed_final",
        "position_rmse",
        "position_final",
        "cross_track_rmse",
        "peak_voltage",
    ):
        print(f"  {key:18s} {float(m[key][0]):.6g}")


if __name__ == "__main__":
    main()
