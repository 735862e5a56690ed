"""Peak memory and time of Levenberg–Marquardt training, full vs memory-lean Jacobian.

Trains a 3-7-1 tansig/purelin network on P samples of y = sin(x1) + 0.5·x2·x3, x ∈ [−1, 1]³,
with ``agvtrack.nn.train(..., evaluation={"memory": "full" | "lean"})``, each mode in its own
child process so that the peak resident set size
(``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss``) belongs to that mode alone. Also reports
the per-epoch cost on the 4000-sample problem (2800 training
samples after the 70/15/15 division).

Usage::

    python benchmarks/bench_lm_memory.py                     # 10^6 samples, both modes
    python benchmarks/bench_lm_memory.py --samples 200000 --epochs 5
    python benchmarks/bench_lm_memory.py --epoch-cost        # 3-7-1 / 4000 samples only
    python benchmarks/bench_lm_memory.py --epoch-cost --threads env   # BLAS threads not pinned
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time


def _data(p: int, seed: int = 0):
    import numpy as np

    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, (p, 3))
    y = np.sin(x[:, 0]) + 0.5 * x[:, 1] * x[:, 2]
    return x, y


def child(samples: int, epochs: int, mode: str, block: int) -> None:
    from agvtrack.nn import MLP, train

    x, y = _data(samples)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    _, rec = train(
        MLP([3, 7, 1], seed=1),
        x,
        y,
        stop={"epochs": epochs, "min_grad": 0.0},
        division={"method": "none"},
        evaluation={"memory": mode, "block_size": block},
    )
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(
        json.dumps(
            {
                "mode": mode,
                "samples": samples,
                "epochs": int(rec.num_epochs),
                "perf": float(rec.perf[-1]),
                "stop": rec.stop,
                "seconds": wall,
                "seconds_per_epoch": wall / max(1, rec.num_epochs),
                "rss_after_data_mib": base / 1024.0,
                "peak_rss_mib": peak / 1024.0,
            }
        )
    )


def epoch_cost(repeats: int = 5, threads: int | None = 1) -> None:
    import numpy as np

    from agvtrack.nn import MLP, train

    x, y = _data(4000)
    per_epoch = []
    for seed in range(repeats):
        _, rec = train(
            MLP([3, 7, 1], seed=seed),
            x,
            y,
            stop={"epochs": 200, "min_grad": 0.0},
            division={"seed": seed},
            threads=threads,
        )
        per_epoch.append(np.diff(rec.time))
    allep = np.concatenate(per_epoch)
    print(
        f"3-7-1, P=4000 (2800 train): {allep.size} LM epochs, median "
        f"{np.median(allep) * 1e3:.3f} ms, mean {allep.mean() * 1e3:.3f} ms, "
        f"10th pct {np.percentile(allep, 10) * 1e3:.3f} ms per epoch"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1_000_000)
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--block", type=int, default=8192, help="rows per block (lean)")
    parser.add_argument("--modes", default="lean,full")
    parser.add_argument("--child", choices=["lean", "full"], help=argparse.SUPPRESS)
    parser.add_argument("--epoch-cost", action="store_true")
    parser.add_argument(
        "--threads",
        default="1",
        help="BLAS threads inside train (--epoch-cost): a number, or 'env' for the environment's",
    )
    args = parser.parse_args()
    if args.child:
        child(args.samples, args.epochs, args.child, args.block)
        return
    if args.epoch_cost:
        epoch_cost(threads=None if args.threads == "env" else int(args.threads))
        return
    for mode in args.modes.split(","):
        cmd = [
            sys.executable,
            __file__,
            "--child",
            mode,
            "--samples",
            str(args.samples),
            "--epochs",
            str(args.epochs),
            "--block",
            str(args.block),
        ]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        print(
            f"{r['mode']:>4}: P={r['samples']}, {r['epochs']} epochs, "
            f"{r['seconds_per_epoch']:.3f} s/epoch, final MSE {r['perf']:.3e}, "
            f"peak RSS {r['peak_rss_mib']:.0f} MiB (after data {r['rss_after_data_mib']:.0f} MiB)"
        )


if __name__ == "__main__":
    main()
