"""The simulator API experiments use: per-member references, natural durations, wrappers,
scenarios, typed metrics, and results independent of the BLAS thread count."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agvtrack.config import scenario_from_config
from agvtrack.control.fopid import FOPIDController
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.open_loop import OpenLoopController
from agvtrack.control.pid import PIDController
from agvtrack.control.wrappers import Delay, Recorder, SensorNoise
from agvtrack.errors import ConfigError
from agvtrack.metrics import SUMMARY_KEYS, Metrics
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle, Lemniscate, Line, RoundedSquare, Sinusoid
from agvtrack.vehicle import Vehicle

NOISE = [1e-3, 1e-3, 2e-3, 2e-3, 1e-3]


# ------------------------------------------------------------------------ per-member references
@pytest.mark.slow
@pytest.mark.parametrize("kernel", ["auto", "numpy"])
@pytest.mark.parametrize("make", [lambda: PIDController.default("mixer"), KanayamaController])
def test_one_reference_per_member_equals_separate_runs(kernel, make) -> None:
    references = [
        Circle(duration=3.0),
        Lemniscate(size=2.0, period=60.0, duration=3.0),
        Line(speed=0.3, heading=0.5, duration=3.0),
        Sinusoid(amplitude=0.4, wavelength=3.0, duration=3.0),
    ]
    offsets = np.random.default_rng(0).normal(0.0, 0.05, (4, 3))
    batch = simulate(Vehicle(), make(), references, pose_offset=offsets, kernel=kernel)
    assert batch.batch_size == 4
    assert batch.reference.x.shape == (4, 301)
    for i, reference in enumerate(references):
        single = simulate(Vehicle(), make(), reference, pose_offset=offsets[i], kernel=kernel)
        np.testing.assert_allclose(batch.state[i], single.state[0], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(batch.member_reference(i).x, single.reference.x)
        for key, value in batch.metrics().items():
            np.testing.assert_allclose(value[i], single.metrics()[key][0], rtol=1e-12, atol=0)


def test_references_of_different_durations_need_an_explicit_duration() -> None:
    references = [Circle(duration=3.0), Circle(duration=4.0)]
    with pytest.raises(ConfigError, match=r"sim.duration: .*references of different durations"):
        simulate(Vehicle(), PIDController.default("paper"), references)
    result = simulate(Vehicle(), PIDController.default("paper"), references, duration=2.0)
    assert result.state.shape == (2, 201, 5)


def test_the_number_of_references_must_match_the_batch() -> None:
    with pytest.raises(ConfigError, match=r"reference: got 'a sequence of 2 references'"):
        simulate(Vehicle(), PIDController.default("paper"), [Circle(), Circle()], batch_size=3)
    with pytest.raises(ConfigError, match=r"reference: got 'str'"):
        simulate(Vehicle(), PIDController.default("paper"), "circle")


# ------------------------------------------------------------------------ natural durations
def test_a_references_natural_duration_is_rounded_to_the_step_grid() -> None:
    square = RoundedSquare()
    assert abs(square.duration / 0.01 - round(square.duration / 0.01)) > 1e-6  # off the grid
    result = simulate(Vehicle(), KanayamaController(), square)  # raised before
    steps = int(np.floor(square.duration / 0.01 + 0.5))
    assert result.t.shape == (steps + 1,)
    assert abs(result.t[-1] - square.duration) <= 0.005 + 1e-12
    assert result.info["duration"] == pytest.approx(steps * 0.01)


@settings(max_examples=25, deadline=None)
@given(duration=st.floats(min_value=0.001, max_value=0.6), dt=st.sampled_from([0.01, 0.004]))
def test_natural_durations_end_within_half_a_step(duration: float, dt: float) -> None:
    result = simulate(
        Vehicle(), OpenLoopController([2.0, 2.0], sample_time=dt), Line(duration=duration), dt=dt
    )
    steps = len(result.t) - 1
    assert steps >= 1
    assert abs(result.t[-1] - duration) <= dt / 2 + 1e-12 or (steps == 1 and duration < dt)


# ------------------------------------------------------------------------ wrappers
@pytest.mark.parametrize("common", [False, True])
def test_sensor_noise_wrapper_equals_the_simulators_measurement_noise(common: bool) -> None:
    offsets = np.random.default_rng(2).normal(0.0, 0.05, (3, 3))
    own = simulate(
        Vehicle(),
        PIDController.default("paper"),
        Circle(duration=2.0),
        pose_offset=offsets,
        measurement_noise=NOISE,
        common_noise=common,
        seed=11,
        kernel="numpy",
    )
    wrapped = simulate(
        Vehicle(),
        SensorNoise(PIDController.default("paper"), NOISE, seed=11, common=common),
        Circle(duration=2.0),
        pose_offset=offsets,
    )
    assert wrapped.info["kernel"] == "numpy"
    np.testing.assert_array_equal(wrapped.state, own.state)


def test_sensor_noise_of_a_population_slice_matches_the_whole_population() -> None:
    offsets = np.random.default_rng(3).normal(0.0, 0.05, (6, 3))
    whole = simulate(
        Vehicle(),
        SensorNoise(PIDController.default("paper"), NOISE, seed=4),
        Circle(duration=2.0),
        pose_offset=offsets,
    )
    part = simulate(
        Vehicle(),
        SensorNoise(
            PIDController.default("paper"), NOISE, seed=4, population=6, members=slice(2, 5)
        ),
        Circle(duration=2.0),
        pose_offset=offsets[2:5],
    )
    whole_rows = simulate(
        Vehicle(),
        SensorNoise(
            PIDController.default("paper"), NOISE, seed=4, population=6, members=slice(0, 6)
        ),
        Circle(duration=2.0),
        pose_offset=offsets,
    )
    np.testing.assert_array_equal(part.state, whole_rows.state[2:5])
    np.testing.assert_array_equal(whole.state, whole_rows.state)  # all rows: the plain draw
    with pytest.raises(ConfigError, match=r"sensor_noise.members"):
        simulate(
            Vehicle(),
            SensorNoise(PIDController.default("paper"), NOISE, population=6, members=slice(0, 2)),
            Circle(duration=1.0),
            batch_size=3,
        )


def test_recorder_records_what_the_controller_saw_and_returned() -> None:
    controller = PIDController.default("paper", sample_time=0.02)
    recorder = Recorder(
        controller,
        features=lambda obs: np.column_stack(controller.errors(obs)),
    )
    result = simulate(
        Vehicle(),
        recorder,
        Circle(duration=2.0),
        batch_size=2,
        pose_offset=[[0.0, 0.0, 0.1], [0.0, 0.1, 0.0]],
    )
    np.testing.assert_allclose(recorder.t, result.t[:-1:2])
    np.testing.assert_array_equal(recorder.targets, result.voltages[:, :-1:2])
    heading, speed = result.heading_error[:, :-1:2], result.speed_error[:, :-1:2]
    np.testing.assert_allclose(recorder.features[..., 0], heading, rtol=0, atol=1e-15)
    np.testing.assert_allclose(recorder.features[..., 1], speed, rtol=0, atol=1e-15)


def test_delay_shifts_the_voltages_by_whole_samples() -> None:
    recorder = Recorder(PIDController.default("paper"))
    result = simulate(Vehicle(), Delay(recorder, 3), Circle(duration=1.0))
    np.testing.assert_array_equal(result.voltages[:, :3], 0.0)
    np.testing.assert_array_equal(result.voltages[:, 3:-1], recorder.targets[:, :-3])
    undelayed = simulate(Vehicle(), Delay(PIDController.default("paper"), 0), Circle(duration=1.0))
    direct = simulate(Vehicle(), PIDController.default("paper"), Circle(duration=1.0))
    np.testing.assert_allclose(undelayed.state, direct.state, rtol=0, atol=1e-12)
    with pytest.raises(ConfigError, match=r"delay.samples: got -1"):
        Delay(PIDController.default("paper"), -1)


# ------------------------------------------------------------------------ scenario, metrics
def test_scenario_from_config_runs_what_simulate_runs() -> None:
    config = {
        "vehicle": {"mass": 25.0},
        "reference": {"name": "lemniscate", "size": 2.0},
        "controller": {"name": "fopid", "topology": "mixer"},
        "sim": {"duration": 2.0, "voltage_limit": 20.0},
    }
    scenario = scenario_from_config(config)
    result = scenario.run()
    from agvtrack.vehicle import VehicleParams

    direct = simulate(
        Vehicle(VehicleParams(mass=25.0)),
        FOPIDController.default("mixer"),
        Lemniscate(size=2.0),
        duration=2.0,
        voltage_limit=20.0,
    )
    np.testing.assert_array_equal(result.state, direct.state)
    assert scenario.run(duration=1.0).t[-1] == pytest.approx(1.0)
    with pytest.raises(ConfigError, match=r"sim.dt"):
        scenario_from_config({"sim": {"dt": -1.0}})
    with pytest.raises(ConfigError, match=r"controller.gain"):
        scenario_from_config({"controller": {"name": "pid", "gain": 3.0}})


def test_typed_metrics_hold_the_summary_and_read_like_the_dict() -> None:
    result = simulate(
        Vehicle(),
        PIDController.default("paper"),
        Circle(duration=2.0),
        batch_size=2,
        pose_offset=[[0, 0, 0], [0, 0, 0.2]],
    )
    summary = result.metrics()
    typed = result.tracking_metrics()
    assert isinstance(typed, Metrics)
    assert list(typed) == list(SUMMARY_KEYS) == list(summary)
    for key in SUMMARY_KEYS:
        np.testing.assert_array_equal(getattr(typed, key), summary[key])
        np.testing.assert_array_equal(typed[key], summary[key])
    assert typed.member(1)["heading_rmse"] == float(summary["heading_rmse"][1])
    assert typed.heading_rmse[1] > typed.heading_rmse[0]  # the offset member starts off course
    with pytest.raises(ValueError, match="missing keys"):
        Metrics.from_summary({"heading_rmse": 1.0})


# ------------------------------------------------------------------------ BLAS threads
_SCRIPT = """
import hashlib, sys
import numpy as np
from agvtrack.control.fopid import FOPIDController
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle
offsets = np.random.default_rng(0).normal(0.0, 0.05, (64, 3))
r = simulate(Vehicle(), FOPIDController.default("paper"), Circle(duration=1.0),
             pose_offset=offsets, kernel="numpy")
print(hashlib.sha256(r.state.tobytes()).hexdigest())
"""


@pytest.mark.slow
def test_numpy_loop_gives_the_same_bits_with_one_or_two_blas_threads() -> None:
    src = str(Path(__file__).resolve().parents[2] / "src")
    digests = set()
    for threads in ("1", "2"):
        env = {
            **os.environ,
            "OPENBLAS_NUM_THREADS": threads,
            "OMP_NUM_THREADS": threads,
            "PYTHONPATH": src,
        }
        out = subprocess.run(
            [sys.executable, "-c", _SCRIPT], env=env, capture_output=True, text=True, check=True
        )
        digests.add(out.stdout.strip())
    assert len(digests) == 1
    assert len(next(iter(digests))) == len(hashlib.sha256().hexdigest())


def test_a_run_too_large_for_memory_is_refused_before_allocating(monkeypatch):
    # Once a MemoryError from np.arange deep inside simulate (or the OOM killer).
    from agvtrack.control.pid import PIDController
    from agvtrack.errors import ConfigError
    from agvtrack.sim import simulate
    from agvtrack.trajectory import Circle
    from agvtrack.vehicle import Vehicle

    with pytest.raises(ConfigError, match="memory limit"):
        simulate(Vehicle(), PIDController.default("paper"), Circle(), duration=1e12)
    # The limit is configurable: 1 MiB refuses a run that 40 s at 10 ms fits easily otherwise.
    monkeypatch.setenv("AGVTRACK_MEMORY_LIMIT", "1MiB")
    with pytest.raises(ConfigError, match="memory limit 1 MiB"):
        simulate(Vehicle(), PIDController.default("paper"), Circle(), batch_size=100)
