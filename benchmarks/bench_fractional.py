"""Speed and accuracy of the fractional operators and the FOPID channel.

Run by hand (not part of the test suite)::

    /work/venv/bin/python benchmarks/bench_fractional.py [--quick]

1. Batch GL (``gl_derivative``) of D^0.5 t on [0, 1] with 1e4 and 1e6 samples: time and the
   maximum error over *all* samples against the exact 2 sqrt(t/pi), side by side with the
   optional peers ``differint`` and ``differintP`` where they are installed (they are compared,
   never used by agvtrack).
2. FOPID channel cost per sample for each realisation, batch 1 and 1000.
"""

from __future__ import annotations

import argparse
import importlib
import math
import platform
import time

import numpy as np

from agvtrack.control.fopid import FOPIDChannel
from agvtrack.fractional import gl_derivative


def best_time(func, repeat: int = 3) -> tuple[float, object]:
    best, out = math.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = func()
        best = min(best, time.perf_counter() - t0)
    return best, out


def peers() -> dict[str, object]:
    found = {}
    for label, module in (("differint", "differint.differint"), ("differintP", "differintP")):
        try:
            found[label] = importlib.import_module(module)
        except Exception:  # noqa: BLE001 - optional peers, any import failure means "absent"
            pass
    return found


def bench_gl(sizes: list[int], peer_max: int) -> None:
    print("\n== Batch GL, D^0.5 t on [0, 1], error over every sample vs 2 sqrt(t/pi) ==")
    print(f"{'impl':<12}{'N':>10}{'time [s]':>12}{'max |err|':>12}{'err @ t=1':>12}{'x ours':>9}")
    found = peers()
    for n in sizes:
        t = np.linspace(0.0, 1.0, n)
        h = t[1] - t[0]
        exact = 2.0 * np.sqrt(t / math.pi)
        ours_t, ours = best_time(lambda t=t, h=h: gl_derivative(t, 0.5, h))
        err = np.abs(ours - exact)
        print(
            f"{'agvtrack':<12}{n:>10}{ours_t:>12.4g}{err.max():>12.3e}{err[-1]:>12.3e}{1.0:>9.2f}"
        )
        for label, mod in found.items():
            if n > peer_max:
                print(f"{label:<12}{n:>10}{'skipped (N > --peer-max)':>45}")
                continue
            try:
                peer_t, peer = best_time(
                    lambda mod=mod, t=t, n=n: np.asarray(mod.GL(0.5, t, 0.0, 1.0, n)), repeat=1
                )
            except Exception as exc:  # noqa: BLE001 - report and continue
                print(f"{label:<12}{n:>10}  failed: {type(exc).__name__}: {exc}")
                continue
            perr = np.abs(np.real(peer) - exact)
            ratio = peer_t / ours_t
            print(
                f"{label:<12}{n:>10}{peer_t:>12.4g}{perr.max():>12.3e}{perr[-1]:>12.3e}"
                f"{ratio:>9.2f}"
            )
    batch = np.tile(np.linspace(0.0, 1.0, 10_000), (100, 1))
    bt, _ = best_time(lambda: gl_derivative(batch, 0.5, 1e-4))
    print(f"agvtrack batch 100 x 1e4 samples: {bt:.4g} s")
    for order in (2, 3):
        t = np.linspace(0.0, 1.0, 10_000)
        ot, _ = best_time(lambda t=t, order=order: gl_derivative(t, 0.5, t[1], order=order))
        print(f"agvtrack order {order}, N = 1e4: {ot:.4g} s (Miller recurrence for the weights)")


def bench_fopid(steps: int) -> None:
    print(f"\n== FOPID channel, cost per sample ({steps} steps, dt = 0.01 s) ==")
    print(f"{'realisation':<26}{'B = 1 [us]':>12}{'B = 1000 [us]':>15}")
    cases = [
        ("oustaloup (11 pairs)", dict(realization="oustaloup")),
        ("refined", dict(realization="refined")),
        ("gl, 1 s memory", dict(realization="gl", gl_memory=1.0)),
        ("gl, full memory", dict(realization="gl")),
    ]
    rng = np.random.default_rng(0)
    for label, kwargs in cases:
        row = []
        for batch in (1, 1000):
            ch = FOPIDChannel(kp=1.0, ki=0.5, kd=0.2, lam=0.8, mu=0.6, **kwargs)
            ch.reset(batch)
            e = rng.standard_normal((steps, batch))
            t0 = time.perf_counter()
            for k in range(steps):
                ch.step(e[k], 0.01)
            row.append((time.perf_counter() - t0) / steps * 1e6)
        print(f"{label:<26}{row[0]:>12.1f}{row[1]:>15.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes only")
    parser.add_argument("--peer-max", type=int, default=100_000, help="largest N for the peers")
    args = parser.parse_args()
    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}")
    sizes = [10_000] if args.quick else [10_000, 100_000, 1_000_000]
    bench_gl(sizes, args.peer_max)
    bench_fopid(500 if args.quick else 2000)


if __name__ == "__main__":
    main()
