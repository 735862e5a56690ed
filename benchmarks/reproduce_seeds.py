"""Does the NN beat the FOPID? The paper's experiment over several seeds.

Runs :func:`agvtrack.experiments.paper.run_experiment` (no files, no figures) for each seed and
prints a Markdown table of every controller's metrics: mean ± standard deviation over seeds and
the NN's relative change against the FOPID per seed.

    python benchmarks/reproduce_seeds.py --seeds 0 1 2 3 4 [--quick] [--config FILE]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from agvtrack.experiments.paper import CONTROLLERS, ExperimentConfig, run_experiment
from agvtrack.stats import mean_ci

KEYS = ("heading_rmse", "speed_rmse", "position_rmse", "control_energy", "peak_voltage")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--config", default=None)
    args = parser.parse_args()

    table: dict[str, dict[str, list[float]]] = {c: {k: [] for k in KEYS} for c in CONTROLLERS}
    stops: list[str] = []
    for seed in args.seeds:
        start = time.perf_counter()
        config = ExperimentConfig.load(args.config, quick=args.quick, seed=seed)
        m = run_experiment(config).metrics
        for c in CONTROLLERS:
            for k in KEYS:
                table[c][k].append(m["controllers"][c][k])
        t = m["training"]
        stops.append(
            f"seed {seed}: orientation {t['orientation']['stop']} "
            f"(test MSE {t['orientation']['mse_test']:.3g}), velocity "
            f"{t['velocity']['stop']} (test MSE {t['velocity']['mse_test']:.3g}); "
            f"{time.perf_counter() - start:.1f} s"
        )
        print(stops[-1], flush=True)

    print()
    print("| controller | " + " | ".join(KEYS) + " |")
    print("|---" * (len(KEYS) + 1) + "|")
    for c in CONTROLLERS:
        cells = [f"{np.mean(v):.4g} ± {np.std(v):.2g}" for v in table[c].values()]
        print(f"| {c} | " + " | ".join(cells) + " |")
    print()
    print(
        "Relative change against the FOPID, per seed (negative: better than the FOPID): mean, "
        f"95 % t-interval over the {len(args.seeds)} seeds, min and max:"
    )
    print()
    print("| controller | " + " | ".join(KEYS[:3]) + " |")
    print("|---" * 4 + "|")
    for c in ("nn", "nn_online", "nn_closed_loop", "kanayama"):
        cells = []
        for k in KEYS[:3]:
            rel = 100 * (np.asarray(table[c][k]) / np.asarray(table["fopid"][k]) - 1)
            ci = mean_ci(rel)
            cells.append(
                f"{rel.mean():+.3g} % [{ci['low']:+.3g}, {ci['high']:+.3g}] "
                f"(min {rel.min():+.3g}, max {rel.max():+.3g})"
            )
        print(f"| {c} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
