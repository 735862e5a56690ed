"""The fast paths that cut a ``simulate`` call's fixed Python cost give the slow paths' bits.

Each shortcut is held to the computation it replaces, compared as bytes (signed zeros
included): the PID's default tracking time in Python floats against its array expression,
the initial pose taken from the run's reference sample against ``Reference.initial_pose``,
the last row of currents without the checks against :meth:`Vehicle.currents`; and what the
shortcuts must not drop (a bad seed is refused without noise too, ``AGVTRACK_MEMORY_LIMIT`` is
read on every call, a reference class of the user's is asked for its own initial pose).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from agvtrack._validate import memory_limit
from agvtrack.control.pid import PIDChannel, PIDController
from agvtrack.errors import ConfigError
from agvtrack.sim import simulate
from agvtrack.sim.simulate import _POINTWISE_REFERENCES
from agvtrack.trajectory import (
    Circle,
    Lemniscate,
    Line,
    Reference,
    RoundedSquare,
    Sinusoid,
    Waypoints,
)
from agvtrack.vehicle import Vehicle, VehicleParams


def _bytes(value: object) -> bytes:
    return np.asarray(value, dtype=float).tobytes()


# ----------------------------------------------------------------------------- tracking time
def _hostile_gains(rng: np.random.Generator, count: int) -> list[float]:
    """Gains over 640 decades, exact and signed zeros, ones and neighbours of each other."""
    special = [0.0, -0.0, 1.0, 5e-324, 2.2e-308, 1e-300, 1e-160, 1e160, 1e300, 1.7e308]
    drawn = 10.0 ** rng.uniform(-320.0, 308.0, count)
    return special + [float(g) for g in drawn] + [float(g) for g in rng.uniform(0, 100, count)]


def test_scalar_tracking_time_is_the_array_expression_bit_for_bit() -> None:
    rng = np.random.default_rng(23)
    gains = _hostile_gains(rng, 12)
    periods = [0.01, 0.001, 0.02, 1e-9, 0.3, 7.0]
    checked = 0
    for kp in gains:
        for ki in gains[::3]:
            for kd in gains[1::4]:
                for dt in periods[:: 1 + (checked % 3)]:
                    scalar = PIDChannel(kp, ki, kd)
                    array = PIDChannel(kp, ki, kd)
                    # np.float64 gains are not plain floats: they take the array expression
                    array.kp, array.ki, array.kd = (np.float64(g) for g in (kp, ki, kd))
                    with warnings.catch_warnings(record=True) as fast_warnings:
                        warnings.simplefilter("always")
                        fast = scalar.law(dt).tracking_time
                    with warnings.catch_warnings(record=True) as slow_warnings:
                        warnings.simplefilter("always")
                        slow = array.law(dt).tracking_time
                    assert type(fast) is type(slow)
                    assert _bytes(fast) == _bytes(slow), (kp, ki, kd, dt)
                    # an overflow still warns as the array expression does
                    assert len(fast_warnings) == len(slow_warnings), (kp, ki, kd, dt)
                    checked += 1
    assert checked > 20000


def test_per_member_and_given_tracking_times_are_unchanged() -> None:
    per_member = PIDChannel(np.array([1.0, 0.0, 3.0]), np.array([2.0, 5.0, 0.0]), 0.5)
    law = per_member.law(0.01)
    kp, ki, kd = np.array([1.0, 0.0, 3.0]), np.array([2.0, 5.0, 0.0]), 0.5
    ti = np.where(ki != 0, np.abs(kp / np.where(ki != 0, ki, 1.0)), 0.01)
    td = np.abs(kd / np.where(kp != 0, kp, 1.0)) * (kp != 0)
    expected = np.maximum(np.where(td > 0, np.sqrt(ti * td), ti), 0.01)
    assert _bytes(law.tracking_time) == _bytes(expected)
    given = PIDChannel(1.0, 2.0, 0.5, tracking_time=0.004).law(0.01)
    assert _bytes(given.tracking_time) == _bytes(0.01)


def test_a_gain_changed_after_construction_changes_the_law() -> None:
    channel = PIDChannel(4.0, 2.0, 1.0)
    before = channel.law(0.01).tracking_time
    channel.kd = 9.0
    assert channel.law(0.01).tracking_time == pytest.approx(np.sqrt(2.0 * 9.0 / 4.0))
    assert channel.law(0.01).tracking_time != before


# ----------------------------------------------------------------------------- initial pose
def _references() -> list[Reference]:
    """Every pointwise class, forwards, in reverse, with a speed schedule (where the class
    takes one) and both."""
    points = [[0.0, 0.0], [1.0, 0.5], [2.0, 0.0], [3.0, 1.0]]
    paths = [
        (Circle, {}),
        (Circle, {"speed": 0.7, "period": 13.0, "clockwise": False}),
        (Line, {}),
        (Line, {"speed": 0.3, "heading": 2.5}),
        (Lemniscate, {}),
        (Lemniscate, {"kind": "bernoulli", "size": 3.0, "period": 17.0}),
        (Sinusoid, {}),
        (Sinusoid, {"amplitude": 1.3, "wavelength": 2.5, "speed": 0.6}),
        (RoundedSquare, {}),
        (RoundedSquare, {"side": 3.0, "corner_radius": 0.4, "clockwise": True}),
        (Waypoints, {"points": points, "speed": 0.3}),
        (Waypoints, {"points": points, "speed": 0.3, "closed": True}),
        (Waypoints, {"points": points, "times": [0.0, 3.0, 7.0, 9.5]}),
    ]
    schedule = {"speed_changes": [[1.0, 0.4], [4.0, 0.1]]}
    out: list[Reference] = []
    for cls, options in paths:
        out += [cls(**options), cls(**options, reverse=True)]
        try:
            out += [cls(**options, **schedule), cls(**options, **schedule, reverse=True)]
        except (TypeError, ConfigError):
            pass  # no speed schedule on this path (Lemniscate, timed waypoints)
    return out


@pytest.mark.parametrize("steps", [1, 2, 7, 401, 4000])
@pytest.mark.parametrize("dt", [0.01, 0.001, 0.0125])
def test_the_first_row_of_a_run_sample_is_the_initial_pose(steps: int, dt: float) -> None:
    references = _references()
    assert {type(r) for r in references} == set(_POINTWISE_REFERENCES)
    t = np.arange(steps + 1) * dt
    for reference in references:
        sample = reference.sample(t)
        first = (sample.x[0], sample.y[0], sample.theta[0])
        assert _bytes(first) == _bytes(reference.initial_pose), reference


def test_runs_start_on_the_initial_pose_bit_for_bit() -> None:
    references = _references()[:12]
    one = simulate(Vehicle(), PIDController.default(), references[4], duration=0.05)
    assert _bytes(one.state[0, 0, :3]) == _bytes(references[4].initial_pose)
    per_member = simulate(Vehicle(), PIDController.default(), references, duration=0.05)
    for member, reference in enumerate(references):
        assert _bytes(per_member.state[member, 0, :3]) == _bytes(reference.initial_pose)
        assert not per_member.state[member, 0, 3:].any()


class _ShiftedStart(Circle):
    """A user's reference that starts somewhere its path does not pass at t = 0."""

    @property
    def initial_pose(self) -> tuple[float, float, float]:
        return 0.5, -0.25, 0.125


@pytest.mark.parametrize("kernel", ["auto", "numpy"])
def test_a_reference_of_another_class_gives_its_own_initial_pose(kernel: str) -> None:
    shifted = _ShiftedStart(duration=0.05)
    result = simulate(Vehicle(), PIDController.default(), shifted, kernel=kernel)
    assert tuple(result.state[0, 0, :3]) == (0.5, -0.25, 0.125)
    mixed = simulate(Vehicle(), PIDController.default(), [Circle(duration=0.05), shifted])
    assert tuple(mixed.state[1, 0, :3]) == (0.5, -0.25, 0.125)
    assert tuple(mixed.state[0, 0, :3]) == (0.0, 0.0, 0.0)


# ----------------------------------------------------------------------------- currents
@pytest.mark.parametrize(
    ("params", "batch"),
    [
        (VehicleParams(), 1),
        (VehicleParams(), 3),
        (
            VehicleParams(
                mass=np.array([20.0, 22.0, 25.0]), armature_resistance=np.array([1, 2, 3.0])
            ),
            3,
        ),
        (VehicleParams(gear_ratio=np.array([3.0]), track_reading="full"), 1),
        (VehicleParams(gear_ratio=np.array([3.0]), track_reading="full"), 3),
        (VehicleParams(armature_inductance=0.002), 1),
        (VehicleParams(armature_inductance=np.array([0.002, 0.003])), 2),
    ],
)
def test_batch_currents_are_currents_without_the_checks(params: VehicleParams, batch: int) -> None:
    vehicle = Vehicle(params)
    rng = np.random.default_rng(batch)
    for scale in (1e-300, 1e-3, 1.0, 1e3, 1e150):
        state = rng.normal(0.0, scale, (batch, vehicle.n_states))
        state[0, 3:5] = (-0.0, 0.0)
        voltages = rng.normal(0.0, scale, (batch, 2))
        fast = vehicle.batch_currents(state, voltages)
        slow = vehicle.currents(state, voltages)
        assert fast.shape == slow.shape == (batch, 2)
        assert fast.tobytes() == slow.tobytes()


def test_the_last_row_of_a_compiled_run_is_the_plant_s_currents() -> None:
    vehicle = Vehicle(VehicleParams(mass=np.array([20.0, 22.0, 25.0])))
    result = simulate(vehicle, PIDController.default(), Circle(duration=0.5), voltage_limit=5.0)
    assert result.info["kernel"] == "compiled"
    last = vehicle.currents(result.state[:, -1], result.voltages[:, -1])
    assert result.currents[:, -1].tobytes() == last.tobytes()


# ----------------------------------------------------------------------------- what stays
@pytest.mark.parametrize("seed", [-1, 1.5, "zero"])
@pytest.mark.parametrize("noise", [None, [1e-3] * 5])
def test_a_bad_seed_is_refused_with_or_without_noise(seed: object, noise: object) -> None:
    with pytest.raises((TypeError, ValueError)) as expected:
        np.random.default_rng(seed)  # type: ignore[arg-type]
    with pytest.raises(type(expected.value)):
        simulate(Vehicle(), PIDController.default(), Line(duration=0.05), seed=seed,
                 measurement_noise=noise)  # fmt: skip


def test_a_generator_seed_is_drawn_from_only_by_a_noisy_run() -> None:
    generator = np.random.default_rng(5)
    untouched = generator.bit_generator.state
    simulate(Vehicle(), PIDController.default(), Line(duration=0.05), seed=generator)
    assert generator.bit_generator.state == untouched
    simulate(Vehicle(), PIDController.default(), Line(duration=0.05), seed=generator,
             measurement_noise=[1e-3] * 5)  # fmt: skip
    assert generator.bit_generator.state != untouched


def test_the_memory_limit_reads_its_variable_on_every_call(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv("AGVTRACK_MEMORY_LIMIT", raising=False)
    physical = memory_limit()
    assert physical > 0 and memory_limit() == physical
    monkeypatch.setenv("AGVTRACK_MEMORY_LIMIT", "1M")
    assert memory_limit() == 1024**2
    with pytest.raises(ConfigError) as refused:
        simulate(Vehicle(), PIDController.default(), Circle(duration=40.0), batch_size=50)
    assert refused.value.field == "sim.duration"
    monkeypatch.setenv("AGVTRACK_MEMORY_LIMIT", "0")
    with pytest.raises(ConfigError) as bad:
        memory_limit()
    assert bad.value.field == "AGVTRACK_MEMORY_LIMIT"
    monkeypatch.delenv("AGVTRACK_MEMORY_LIMIT")
    assert memory_limit() == physical
