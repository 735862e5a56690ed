"""Tests of agvtrack.control._model_based: the computed torque against the plant's own
dynamics, and the per-member parameter and batch rules at the boundary."""

from __future__ import annotations

import inspect
from typing import ClassVar

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agvtrack.control._model_based import (
    ModelBasedController,
    computed_torques,
    per_member_parameter,
)
from agvtrack.control.base import check_batch
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.lqr import LQRController
from agvtrack.control.pure_pursuit import PurePursuitController
from agvtrack.errors import ConfigError
from agvtrack.vehicle import Vehicle, VehicleParams


def test_computed_torques_give_the_wanted_accelerations_on_the_plant():
    # L_a = 0: the motor inverse is exact, so the plant's derivative must reproduce the request
    vehicle = Vehicle()
    rng = np.random.default_rng(0)
    state = np.zeros((50, vehicle.n_states))
    state[:, :3] = rng.uniform(-3, 3, (50, 3))
    state[:, 3] = rng.uniform(-1.0, 1.5, 50)
    state[:, 4] = rng.uniform(-2.0, 2.0, 50)
    accel = rng.uniform(-2.0, 2.0, (50, 2))
    torques = computed_torques(vehicle, state, accel)
    voltages = vehicle.voltages_for_torques(state, torques)
    derivative = vehicle.derivative(state, voltages)
    np.testing.assert_allclose(derivative[:, 3:5], accel, rtol=1e-10, atol=1e-10)


def test_computed_torques_at_rest_are_the_mass_matrix_through_the_input_matrix():
    # at v = ω = 0 only M̄ a remains: τ = B̄⁻¹ M̄ a, i.e. B̄ τ = M̄ a
    vehicle = Vehicle(VehicleParams())
    accel = np.array([[0.3, -0.7]])
    torques = computed_torques(vehicle, np.zeros((1, vehicle.n_states)), accel)
    np.testing.assert_allclose(
        vehicle.input_matrix() @ torques[0], vehicle.mass_matrix() @ accel[0], rtol=1e-12
    )


@settings(max_examples=60, deadline=None)
@given(
    st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4),
    ),
    st.booleans(),
)
def test_per_member_parameter_accepts_exactly_finite_values_above_the_bound(value, positive):
    arr = np.asarray(value, dtype=float)
    ok = arr.size > 0 and np.all(np.isfinite(arr)) and np.all(arr > 0 if positive else arr >= 0)
    if ok:
        out = per_member_parameter("controller.k", value, positive=positive)
        np.testing.assert_array_equal(out, arr)
        assert isinstance(out, float) == (arr.ndim == 0)
    else:
        with pytest.raises(ConfigError, match="controller.k"):
            per_member_parameter("controller.k", value, positive=positive)


def test_computed_torques_of_a_per_member_model_are_those_of_each_member_alone():
    # one model with array parameters must give, row by row, what each member's scalar model
    # gives: the per-member path is Kanayama's (its model may differ per member)
    masses = np.array([18.0, 22.0, 30.0])
    inertias = np.array([3.0, 4.5, 6.0])
    batched = Vehicle(VehicleParams(mass=masses, inertia=inertias))
    rng = np.random.default_rng(1)
    state = np.zeros((3, batched.n_states))
    state[:, 3:5] = rng.uniform(-1.0, 1.0, (3, 2))
    accel = rng.uniform(-2.0, 2.0, (3, 2))
    torques = computed_torques(batched, state, accel)
    for k in range(3):
        alone = Vehicle(VehicleParams(mass=float(masses[k]), inertia=float(inertias[k])))
        expected = computed_torques(alone, state[k : k + 1], accel[k : k + 1])
        np.testing.assert_allclose(torques[k], expected[0], rtol=1e-13, atol=0)
    assert not np.allclose(torques[0], torques[2])  # the members' models do differ


@settings(max_examples=80, deadline=None)
@given(
    st.one_of(st.integers(-2, 6), st.booleans(), st.floats(-2.0, 6.0)),
    st.sampled_from([(), (1,), (2,), (3,), (2, 1)]),
)
def test_check_batch_accepts_whole_sizes_and_per_member_arrays_that_fit(batch, shape):
    value = 1.0 if shape == () else np.ones(shape)
    whole = not isinstance(batch, bool) and float(batch).is_integer() and batch >= 1
    fits = shape in ((), (1,)) or (whole and shape == (int(batch),))
    if whole and fits:
        assert check_batch(batch, {"pid.kp": value}) == int(batch)
    else:
        field = "batch_size" if not whole else "pid.kp"
        with pytest.raises(ConfigError, match=field):
            check_batch(batch, {"pid.kp": value})


def test_per_member_names_default_to_those_of_the_defaults_table():
    class Probe(ModelBasedController):
        DEFAULTS: ClassVar[dict[str, float]] = {"gain_a": 1.0, "gain_b": 2.0}

        def __init__(self, vehicle_params=None, gain_a=1.0, gain_b=2.0):
            self._configure(
                vehicle_params, locals(), sample_time=0.01, voltage_limit=None, name="probe"
            )

        def reset(self, batch_size):
            self._start_batch(batch_size)

        def step(self, obs):
            return np.zeros((obs.state.shape[0], 2))

    assert Probe.PER_MEMBER == ("gain_a", "gain_b")
    probe = Probe.default(gain_b=np.array([1.0, 3.0]))
    assert probe.config()["gain_b"] == [1.0, 3.0] and probe.config()["gain_a"] == 1.0
    with pytest.raises(
        ConfigError,
        match=r"controller.gain_b: got 'array of shape \(2,\)'; expected a number or shape \(3,\)",
    ):
        probe.reset(3)
    assert PurePursuitController.PER_MEMBER == tuple(PurePursuitController.DEFAULTS)


def test_tables_are_inherited_and_derived_from_the_constructor_where_not_given():
    class Lighter(LQRController):
        pass

    # a subclass keeps its parent's tables (q_current stays per member, not in DEFAULTS)
    assert Lighter.PER_MEMBER == LQRController.PER_MEMBER
    assert "q_current" in Lighter.PER_MEMBER and Lighter.DEFAULTS == LQRController.DEFAULTS
    # Kanayama gives PER_MEMBER only: its DEFAULTS are its constructor's defaults
    signature = inspect.signature(KanayamaController).parameters
    assert KanayamaController.DEFAULTS == {
        name: signature[name].default for name in KanayamaController.PER_MEMBER
    }
