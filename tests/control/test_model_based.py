"""Tests of agvtrack.control._model_based: the computed torque against the plant's own
dynamics, and the per-member parameter rule at the boundary."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agvtrack.control._model_based import computed_torques, per_member_parameter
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
