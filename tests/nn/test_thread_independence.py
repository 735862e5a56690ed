"""Same seed, same bits, whatever OPENBLAS_NUM_THREADS is: training, online LM and general LM.

Each configuration runs in a fresh interpreter with the thread count set in its environment
(OpenBLAS reads it once, at load), and every float of the results is compared bit for bit.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src"

SCRIPT = r"""
import json
import numpy as np
from agvtrack.nn import MLP, Division, LMOptions, Stop, train
from agvtrack.optim import levenberg_marquardt

rng = np.random.default_rng(0)
x = rng.uniform(-1.0, 1.0, (3000, 3))
y = np.sin(x[:, 0]) + 0.5 * x[:, 1] * x[:, 2]
out = {}
for seed in range(5):
    for options in ({}, {"damping": "delayed", "geodesic": True}, {"algorithm": "br"}):
        options = dict(options)
        algorithm = options.pop("algorithm", "lm")
        net, rec = train(MLP([3, 7, 1], seed=seed), x, y, algorithm, stop=Stop(epochs=15),
                         options=LMOptions(**options), division=Division(seed=seed))
        key = f"{algorithm}-{seed}-{sorted(options.items())}"
        out[key] = {
            "params": [v.hex() for v in net.params.tolist()],
            **{c: [float(v).hex() for v in getattr(rec, c)]
               for c in ("perf", "vperf", "tperf", "mu", "gradient")},
            "best_epoch": rec.best_epoch,
            "stop": rec.stop,
        }
# general LM with many residuals: OpenBLAS splits a dot product of more than 10000 terms over
# its threads, so ‖r‖² would depend on their number if it were not pinned
t = np.linspace(0.0, 4.0, 40000)
data = 2.5 * np.exp(-1.3 * t) + 0.5 + 0.01 * np.sin(37.0 * t)
fit = levenberg_marquardt(lambda p: p[0] * np.exp(-p[1] * t) + p[2] - data, [1.0, 0.5, 0.0])
out["lm"] = [v.hex() for v in fit.x.tolist()] + [float(c).hex() for c in fit.history.cost]
# online LM in the loop: three members adapting their own networks
from agvtrack.control.fopid import FOPIDController
from agvtrack.control.neural import OnlineLMSettings, OnlineNeuralController
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle

f = rng.normal(size=(60, 3))
heading = MLP((3, 7, 1), seed=0).configure(f, f @ np.array([1.0, -2.0, 0.5]))
speed = MLP((3, 10, 1), ("purelin", "tansig"), seed=1).configure(f, 0.01 * f[:, :1])
online = OnlineNeuralController(heading, speed, FOPIDController.default("paper"),
                                OnlineLMSettings(window=100, min_samples=20))
run = simulate(Vehicle(), online, Circle(duration=3.0), duration=3.0, batch_size=3,
               on_divergence="flag")
out["online"] = [v.hex() for v in online.member_params().ravel().tolist()]
out["online_error"] = [v.hex() for v in np.asarray(run.heading_error).ravel().tolist()]
print(json.dumps(out))
"""


def _run(threads: int) -> dict:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": str(threads), "OMP_NUM_THREADS": str(threads)}
    env["PYTHONPATH"] = str(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@pytest.mark.slow
@pytest.mark.skipif(os.cpu_count() == 1, reason="two BLAS threads need two cores to differ")
def test_five_seeds_bit_identical_with_one_and_two_blas_threads():
    one, two = _run(1), _run(2)
    assert one.keys() == two.keys()
    for key in one:
        assert one[key] == two[key], key
