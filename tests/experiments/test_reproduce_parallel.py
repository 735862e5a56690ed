"""The stages of ``agvtrack reproduce`` in worker processes: same bits as one process, and no
worker left behind by a Ctrl-C."""

from __future__ import annotations

import json
import os
import sys

import numpy as np
import pytest

from agvtrack.errors import ConfigError
from agvtrack.experiments.paper import ExperimentConfig, run_experiment

# slow: end-to-end experiment runs, in worker processes and a fresh interpreter
pytestmark = pytest.mark.slow

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux only")

TINY = {
    "duration": 3.0,
    "seed": 5,
    "data": {"duration": 3.0, "members_per_reference": 2, "stride": 1},
    "closed_loop": {"iterations": 1, "max_nfev": 2},
    "online": {"undertrained_epochs": 1},
}
SERIES = ("t", "state", "voltages", "currents", "diverged")


#: Run in a fresh interpreter (numba's threading layer not started yet, as in ``agvtrack
#: reproduce``): the parallel run, saved for comparison.
PARALLEL_RUN = """
import json, sys
import numpy as np
from agvtrack.experiments.paper import ExperimentConfig, run_experiment
r = run_experiment(ExperimentConfig.model_validate(json.loads(sys.argv[1])), parallel=True)
arrays = {f"{n}.{k}": getattr(x, k) for n, x in r.results.items() for k in SERIES}
arrays |= {f"log.{k}": v for k, v in r.online_log.items() if k != "wall_ms"}
arrays["nn_online.params"] = r.controllers["nn_online"].member_params()
arrays["nn_closed_loop.params"] = r.controllers["nn_closed_loop"].get_params()
np.savez(sys.argv[2], **arrays)
with open(sys.argv[3], "w", encoding="utf-8") as f:
    json.dump({"metrics": r.metrics, "results": list(r.results), "timings": r.timings}, f)
"""


@linux_only
def test_parallel_run_gives_the_bits_of_the_sequential_run(tmp_path) -> None:
    import subprocess

    code = f"SERIES = {SERIES!r}\n{PARALLEL_RUN}"
    env = os.environ | {"PYTHONPATH": os.pathsep.join(sys.path)}
    arrays, summary = tmp_path / "parallel.npz", tmp_path / "parallel.json"
    command = [sys.executable, "-c", code, json.dumps(TINY), str(arrays), str(summary)]
    subprocess.run(command, env=env, check=True, timeout=1800)
    forked = json.loads(summary.read_text(encoding="utf-8"))
    serial = run_experiment(ExperimentConfig.model_validate(TINY), parallel=False)
    assert forked["timings"]["run_nn_online"] > 0 and serial.timings["wait_online"] < 0.05
    assert json.dumps(forked["metrics"], sort_keys=True) == json.dumps(
        json.loads(json.dumps(serial.metrics)), sort_keys=True
    )
    assert forked["results"] == list(serial.results)
    expected = {f"{n}.{k}": getattr(x, k) for n, x in serial.results.items() for k in SERIES}
    expected |= {f"log.{k}": v for k, v in serial.online_log.items() if k != "wall_ms"}
    expected["nn_online.params"] = serial.controllers["nn_online"].member_params()
    expected["nn_closed_loop.params"] = serial.controllers["nn_closed_loop"].get_params()
    with np.load(arrays) as got:
        assert sorted(got.files) == sorted(expected)
        for key, values in expected.items():
            assert np.array_equal(got[key], values), key
    # the online run did adapt (a copy of the trained networks would pass the checks above)
    start = serial.networks["heading"].net.params
    assert not np.array_equal(expected["nn_online.params"][0, : start.size], start)
    assert serial.metrics["online"]["updates"] > 0
    assert set(serial.metrics["extras"]) == {
        "nn_undertrained",
        "nn_online_undertrained",
        "nn_online_error",
        "undertrained_epochs",
    }


@linux_only
def test_parallel_in_a_process_that_ran_kernels_gives_the_same_bits() -> None:
    # this process has run parallel kernels by now (the test above, or others): a forked child
    # would be ended by numba's threading layer at its first kernel, a spawned worker is not
    serial = run_experiment(ExperimentConfig.model_validate(TINY), parallel=False)
    forked = run_experiment(ExperimentConfig.model_validate(TINY), parallel=True)
    assert json.dumps(forked.metrics, sort_keys=True) == json.dumps(serial.metrics, sort_keys=True)
    for name, result in forked.results.items():
        for key in SERIES:
            assert np.array_equal(getattr(result, key), getattr(serial.results[name], key))


def test_parallel_must_be_a_bool_or_none() -> None:
    with pytest.raises(ConfigError, match="parallel"):
        run_experiment(ExperimentConfig.model_validate(TINY), parallel="yes")  # type: ignore[arg-type]


@linux_only
def test_ctrl_c_while_the_children_run_ends_them_and_the_run(ctrl_c, tmp_path) -> None:
    import subprocess
    import time

    config = tmp_path / "long_online.toml"
    # a short teacher and LM, online runs of a 60 s circle: the children run for seconds
    config.write_text(
        "duration = 60.0\n[data]\nduration = 3.0\nmembers_per_reference = 2\nstride = 1\n"
        "[closed_loop]\niterations = 1\nmax_nfev = 2\nduration = 3.0\n"
        "[online]\nundertrained_epochs = 1\n",
        encoding="utf-8",
    )
    process = ctrl_c.start(["reproduce", "--config", str(config), "--out", str(tmp_path / "run")])
    children: set[str] = set()
    deadline = time.monotonic() + 120
    while not children and process.poll() is None and time.monotonic() < deadline:
        found = subprocess.run(["pgrep", "-P", str(process.pid)], capture_output=True, text=True)
        children = set(found.stdout.split())
        time.sleep(0.05)
    assert children, "no child process was started"
    time.sleep(0.5)
    status, stderr = ctrl_c.press(process)
    assert status == 130, stderr
    assert "Traceback" not in stderr
    assert ctrl_c.last_line(stderr).startswith("error: interrupted (Ctrl-C)"), stderr
    assert (tmp_path / "run.failed").is_dir() and not (tmp_path / "run").exists()
    for pid in children:  # ended and reaped, not left running on their own (bounded wait)
        deadline = time.monotonic() + 60
        while os.path.exists(f"/proc/{pid}") and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not os.path.exists(f"/proc/{pid}"), pid

