"""The voltage replay: the benchmark's plant-only run, which must retrace the closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.pid import PIDController
from agvtrack.errors import ConfigError
from agvtrack.sim import simulate
from agvtrack.sim.kernels import VoltageReplay, has_kernel
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle

# slow: compiles (or loads) the replay family, serial and parallel
pytestmark = pytest.mark.slow

NOISE = np.array([1e-3, 1e-3, 2e-3, 2e-3, 1e-2])


def _closed_loop(controller, batch: int, **options):
    rng = np.random.default_rng(batch)
    return simulate(
        Vehicle(),
        controller,
        Circle(duration=3.0),
        pose_offset=rng.normal(0.0, 0.05, (batch, 3)),
        measurement_noise=NOISE,
        voltage_limit=6.0,
        **options,
    )


def _replay_of(result, hold: int = 1) -> VoltageReplay:
    steps = len(result.t) - 1
    return VoltageReplay(result.voltages[:, :steps:hold], result.info["sample_time"])


@pytest.mark.parametrize("batch", [1, 5])  # serial and parallel loops
def test_replaying_the_applied_voltages_retraces_the_closed_loop_bit_for_bit(batch):
    closed = _closed_loop(PIDController.default("paper"), batch)
    assert closed.info["kernel"] == "compiled"
    assert np.any(np.abs(closed.voltages) == 6.0)  # the limit clipped some samples
    replayed = _closed_loop(_replay_of(closed), batch)
    assert replayed.info["kernel"] == "compiled"
    for name in ("state", "voltages", "currents"):
        np.testing.assert_array_equal(getattr(replayed, name), getattr(closed, name), name)


def test_a_replay_held_over_several_steps_retraces_a_slower_controller():
    closed = _closed_loop(KanayamaController(sample_time=0.05), 5)
    replayed = _closed_loop(_replay_of(closed, hold=5), 5)
    np.testing.assert_array_equal(replayed.state, closed.state)


def test_the_numpy_replay_agrees_with_the_compiled_one():
    closed = _closed_loop(PIDController.default("paper"), 5)
    fast = _closed_loop(_replay_of(closed), 5)
    slow = _closed_loop(_replay_of(closed), 5, kernel="numpy")
    assert slow.info["kernel"] == "numpy" and slow.info["compiled_time"] is None
    scale = np.max(np.abs(slow.state), axis=(0, 1))
    assert np.all(np.max(np.abs(fast.state - slow.state), axis=(0, 1)) <= 1e-12 * scale)


def test_the_compiled_time_is_part_of_the_loop_time():
    result = _closed_loop(PIDController.default("paper"), 5)
    assert 0 < result.info["compiled_time"] <= result.info["wall_time"]


def test_a_replay_too_short_for_the_run_is_refused():
    closed = _closed_loop(PIDController.default("paper"), 2)
    short = VoltageReplay(closed.voltages[:, :100], 0.01)
    assert not has_kernel(short, 2, 300)
    with pytest.raises(ConfigError, match="replay.voltages"):
        _closed_loop(short, 2)
    with pytest.raises(ConfigError, match="batch_size"):
        _closed_loop(_replay_of(closed), 3)
    with pytest.raises(ConfigError, match="replay.voltages"):
        VoltageReplay(np.zeros((2, 5)), 0.01)
