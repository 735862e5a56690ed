"""StepTimer: compute per control step, without touching what the controller returns."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from agvtrack.control.base import Controller, Observation
from agvtrack.control.fopid import FOPIDController
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.pid import PIDController
from agvtrack.control.wrappers import Delay, SensorNoise, StepTimer
from agvtrack.errors import ConfigError
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle, Lemniscate
from agvtrack.vehicle import Vehicle

NOISE = [0.0, 0.0, 2e-3, 2e-3, 0.0]


def _run(controller, **options):
    offsets = np.random.default_rng(4).normal(0.0, 0.05, (3, 3))
    return simulate(
        Vehicle(),
        controller,
        Lemniscate(duration=3.0),
        pose_offset=offsets,
        voltage_limit=12.0,
        kernel="numpy",
        **options,
    )


@pytest.mark.parametrize(
    "make",
    [
        lambda: PIDController.default("paper"),
        lambda: FOPIDController.default("paper", voltage_limit=12.0),
        lambda: KanayamaController(),
        lambda: SensorNoise(Delay(PIDController.default("mixer"), 2), NOISE, seed=5),
    ],
    ids=["pid", "fopid", "kanayama", "noise+delay"],
)
def test_a_timed_run_is_bit_identical_to_the_untimed_run(make) -> None:
    plain = _run(make())
    timer = StepTimer(make())
    timed = _run(timer)
    np.testing.assert_array_equal(timed.state, plain.state)
    np.testing.assert_array_equal(timed.voltages, plain.voltages)
    assert timer.calls == len(plain.t) - 1
    # the runs clip at 12 V, so the inner anti-windup hears of saturation through the timer
    assert np.any(np.abs(plain.voltages) >= 12.0 - 1e-9)


def test_the_outputs_are_passed_through_as_the_same_object() -> None:
    class Fixed(Controller):
        sample_time = 0.01
        name = "fixed"

        def reset(self, batch_size: int) -> None:
            self.returned = []

        def step(self, obs: Observation) -> np.ndarray:
            self.returned.append(np.full((obs.state.shape[0], 2), 1.5))
            return self.returned[-1]

    inner = Fixed()
    timer = StepTimer(inner)
    timer.reset(2)
    obs = Observation(0.0, np.zeros((2, 5)), Circle().sample(0.0))
    outputs = [timer.step(obs) for _ in range(3)]
    assert all(out is kept for out, kept in zip(outputs, inner.returned, strict=True))


def test_every_step_is_timed_with_the_given_clock() -> None:
    ticks = itertools.count()
    # the clock advances by k + 1 seconds across the k-th step call: durations 1, 2, 3, ...
    readings = []

    def clock() -> float:
        n = next(ticks)
        k, end = divmod(n, 2)
        value = float(sum(range(1, k + 1)) + end * (k + 1))
        readings.append(value)
        return value

    timer = StepTimer(PIDController.default("paper"), clock=clock)
    result = simulate(Vehicle(), timer, Circle(duration=0.5), kernel="numpy")
    samples = round(0.5 / timer.sample_time)
    assert len(result.t) - 1 == samples
    assert timer.calls == samples
    np.testing.assert_array_equal(timer.step_seconds, np.arange(1.0, samples + 1))
    assert timer.seconds == samples * (samples + 1) / 2
    assert len(readings) == 2 * samples


def test_reset_starts_a_new_record() -> None:
    timer = StepTimer(PIDController.default("paper"))
    simulate(Vehicle(), timer, Circle(duration=1.0))
    assert timer.calls == 100
    simulate(Vehicle(), timer, Circle(duration=0.3))
    assert timer.calls == 30
    assert timer.step_seconds.shape == (30,)
    assert np.all(timer.step_seconds >= 0)
    assert timer.seconds == pytest.approx(timer.step_seconds.sum(), rel=1e-12)


def test_the_timer_keeps_the_inner_sample_time_name_and_config() -> None:
    inner = PIDController.default("paper", sample_time=0.02)
    timer = StepTimer(inner)
    assert (timer.sample_time, timer.name, timer.config()) == (0.02, inner.name, inner.config())


def test_only_a_controller_can_be_timed() -> None:
    with pytest.raises(ConfigError, match="controller.inner"):
        StepTimer(lambda obs: obs)
