"""Wall time of the default robustness study, in-process against a dask LocalCluster.

Runs ``robustness_study`` (fopid, pid, kanayama; the paper's circle, 40 s) with the same seed
and chunking in-process and on a LocalCluster of ``--workers`` single-threaded worker
processes, checks that the metrics agree bit for bit and prints the wall times (the cluster's
start-up is timed separately).

    python benchmarks/bench_robustness.py --samples 200 --chunk-size 100 --workers 2
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from agvtrack.experiments.robustness import robustness_study

CONTROLLERS = {"fopid": "fopid", "pid": "pid", "kanayama": "kanayama"}


def identical(a, b) -> bool:  # noqa: ANN001
    """True if every metric and diverged flag of two results agree bit for bit."""
    return all(
        np.array_equal(a.metrics[label][key], b.metrics[label][key])
        for label in a.controllers
        for key in a.metrics[label]
    ) and all(np.array_equal(a.diverged[label], b.diverged[label]) for label in a.controllers)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--samples", type=int, default=200)
    parser.add_argument("--chunk-size", type=int, default=100)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    from dask.distributed import Client, LocalCluster

    options = dict(samples=args.samples, seed=args.seed, chunk_size=args.chunk_size)
    start = time.perf_counter()
    local = robustness_study(CONTROLLERS, **options)
    local_time = time.perf_counter() - start

    start = time.perf_counter()
    with (
        LocalCluster(
            n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        Client(cluster) as client,
    ):
        client.wait_for_workers(args.workers)
        startup = time.perf_counter() - start
        start = time.perf_counter()
        distributed = robustness_study(CONTROLLERS, client=client, **options)
        distributed_time = time.perf_counter() - start

    tasks = len(CONTROLLERS) * -(-args.samples // args.chunk_size)
    print(f"{args.samples} samples x {len(CONTROLLERS)} controllers, {tasks} chunks")
    print(f"in-process:              {local_time:.2f} s")
    print(
        f"LocalCluster {args.workers} workers:  {distributed_time:.2f} s (+ {startup:.2f} s start)"
    )
    print(f"bit-identical: {identical(local, distributed)}")


if __name__ == "__main__":
    main()
