"""The suites' runs (training, tuning, held-out) on the compiled loop against the NumPy loop.

Run by hand (results go to docs/benchmarks.md)::

    python benchmarks/bench_suite_runs.py [--repeats 3] [--runs 24] [--vectors 91]

One stage-2 Jacobian batch of the tracker: ``NNTrackerController`` with ``--vectors`` weight
vectors (the shipped weights plus 1e-5 perturbations) on ``--runs`` draws of the training
lemniscate, 10 s, each run with its own plant, start offset and sensor-noise series
(``simulate(..., measurement_noise_series=)``, as ``experiments.suites.simulate_runs`` passes
it). The same simulation with ``kernel="auto"`` (compiled, every numba thread) and
``kernel="numpy"``, interleaved, best of ``--repeats`` each; the two agree to round-off (their
largest state difference is printed). Also the tuned LQR on the same runs (one gain set).
"""

from __future__ import annotations

import argparse
import platform
import time
from dataclasses import replace

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--runs", type=int, default=24)
    parser.add_argument("--vectors", type=int, default=91)
    args = parser.parse_args()

    from agvtrack.control import make_controller
    from agvtrack.control.nn_tracker import NNTrackerController, load_shipped
    from agvtrack.experiments.suites import (
        TRAINING_SUITE,
        draw_run,
        noise_array,
        run_params,
    )
    from agvtrack.experiments.tune_baselines import baseline_tables
    from agvtrack.sim import simulate
    from agvtrack.vehicle import Vehicle, VehicleParams

    scenario = replace(TRAINING_SUITE[1], duration=10.0, seeds=args.runs)
    draws = [draw_run(scenario, i) for i in range(args.runs)]
    net, _ = load_shipped()
    rng = np.random.default_rng(0)
    thetas = net.get_params() + 1e-5 * rng.standard_normal((args.vectors, net.n_params))

    def batch(controller, copies: int):
        tiled = draws * copies
        vehicle = Vehicle(run_params(VehicleParams(), tiled))
        noise = noise_array(tiled, round(scenario.duration / 0.01) + 1, vehicle.n_states)
        offsets = np.array([d.pose_offset for d in tiled])

        def run(kernel: str):
            return simulate(
                vehicle,
                controller,
                scenario.build_reference(),
                duration=scenario.duration,
                batch_size=len(tiled),
                pose_offset=offsets,
                voltage_limit=24.0,
                measurement_noise_series=noise,
                on_divergence="flag",
                kernel=kernel,
            )

        return run

    cases = {
        f"nn_tracker, {args.vectors} weight vectors x {args.runs} runs": batch(
            NNTrackerController(
                net, theta=np.repeat(thetas, args.runs, axis=0), voltage_limit=24.0
            ),
            args.vectors,
        ),
        f"lqr (tuned), {args.runs} runs": batch(
            make_controller(baseline_tables()["lqr"] | {"voltage_limit": 24.0}, VehicleParams()),
            1,
        ),
    }
    print(f"{platform.platform()}, python {platform.python_version()}, {time.strftime('%F %H:%M')}")
    for label, run in cases.items():
        run("auto")  # compile or load the kernel
        best = {"auto": np.inf, "numpy": np.inf}
        results = {}
        for _ in range(args.repeats):
            for kernel in ("numpy", "auto"):
                start = time.perf_counter()
                results[kernel] = run(kernel)
                best[kernel] = min(best[kernel], time.perf_counter() - start)
        fast, slow = results["auto"], results["numpy"]
        scale = np.maximum(np.max(np.abs(slow.state), axis=(0, 1)), 1e-300)
        worst = float(np.max(np.abs(fast.state - slow.state) / scale))
        print(
            f"{label}: numpy {best['numpy']:.2f} s, compiled {best['auto']:.2f} s, "
            f"ratio {best['numpy'] / best['auto']:.1f}x; largest relative state difference "
            f"{worst:.1e}"
        )


if __name__ == "__main__":
    main()
