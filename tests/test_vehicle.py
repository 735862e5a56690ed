"""Tests of the AGV plant (agvtrack.vehicle) against hand arithmetic and independent references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from agvtrack.errors import ConfigError
from agvtrack.vehicle import Vehicle, VehicleParams

# A general motor: gearbox, rotor inertia, motor friction (k_m = k_b as for a real SI motor)
GENERAL = dict(gear_ratio=3.0, rotor_inertia=2e-4, motor_friction=1e-3, torque_constant=0.05)
GENERAL["backemf_constant"] = GENERAL["torque_constant"]


def test_derivative_matches_hand_arithmetic_table_values():
    # physics.md with Table 1/2 values: r=0.1, L=0.6, a=0.25, m=20, I_c=4, d=10, R_a=8, k=0.35
    state = np.array([0.3, -0.2, 0.7, 0.5, -0.3])
    volts = np.array([6.0, 4.0])
    phi_r = (0.5 + 0.6 * -0.3) / 0.1  # 3.2 rad/s
    phi_l = (0.5 - 0.6 * -0.3) / 0.1  # 6.8 rad/s
    i_r = (6.0 - 0.35 * phi_r) / 8.0  # 0.61 A
    i_l = (4.0 - 0.35 * phi_l) / 8.0  # 0.2025 A
    tau_r, tau_l = 0.35 * i_r, 0.35 * i_l
    vdot = (20 * 0.25 * 0.3**2 - 10 * 0.5 + (tau_r + tau_l) / 0.1) / 20.0
    wdot = (-20 * 0.25 * -0.3 * 0.5 - 10 * -0.3 + 0.6 * (tau_r - tau_l) / 0.1) / (4 + 20 * 0.25**2)
    expected = [0.5 * math.cos(0.7), 0.5 * math.sin(0.7), -0.3, vdot, wdot]
    veh = Vehicle()
    np.testing.assert_allclose(veh.derivative(state, volts), expected, rtol=1e-13, atol=1e-15)
    # the batch code path gives the same numbers
    batch = veh.derivative(np.tile(state, (3, 1)), np.tile(volts, (3, 1)))
    np.testing.assert_allclose(batch, np.tile(expected, (3, 1)), rtol=1e-13, atol=1e-15)
    # spot values worked out on paper
    assert vdot == pytest.approx(-0.0853125, rel=1e-12)
    assert wdot == pytest.approx(4.60575 / 5.25, rel=1e-12)
    np.testing.assert_allclose(veh.currents(state, volts), [0.61, 0.2025], rtol=1e-13)
    np.testing.assert_allclose(veh.wheel_speeds(state), [3.2, 6.8], rtol=1e-13)


def test_derivative_general_motor_with_inductance_by_hand():
    # N=3, J_m=2e-4, b_m=1e-3, k=0.05, L_a=0.02, load torques; state with currents
    p = VehicleParams(armature_inductance=0.02, **GENERAL)
    veh = Vehicle(p)
    assert veh.n_states == 7
    state = np.array([1.0, 2.0, -2.5, 0.4, 0.2, 1.5, 2.5])
    volts = np.array([5.0, 7.0])
    load = np.array([0.05, -0.02])
    n, r, half = 3.0, 0.1, 0.6
    phi_r, phi_l = (0.4 + half * 0.2) / r, (0.4 - half * 0.2) / r  # 5.2, 2.8 rad/s
    tau_r = n * 0.05 * 1.5 - n * n * 1e-3 * phi_r - 0.05
    tau_l = n * 0.05 * 2.5 - n * n * 1e-3 * phi_l + 0.02
    m11 = 20 + 2 * n * n * 2e-4 / r**2
    m22 = 4 + 20 * 0.25**2 + 2 * n * n * 2e-4 * half**2 / r**2
    vdot = (20 * 0.25 * 0.2**2 - 10 * 0.4 + (tau_r + tau_l) / r) / m11
    wdot = (-20 * 0.25 * 0.2 * 0.4 - 10 * 0.2 + half * (tau_r - tau_l) / r) / m22
    di_r = (5.0 - 8.0 * 1.5 - 0.05 * n * phi_r) / 0.02
    di_l = (7.0 - 8.0 * 2.5 - 0.05 * n * phi_l) / 0.02
    expected = [0.4 * math.cos(-2.5), 0.4 * math.sin(-2.5), 0.2, vdot, wdot, di_r, di_l]
    np.testing.assert_allclose(veh.derivative(state, volts, load), expected, rtol=1e-13)
    batch = veh.derivative(state[None, :], volts[None, :], load[None, :])
    np.testing.assert_allclose(batch[0], expected, rtol=1e-13)
    np.testing.assert_allclose(np.diag(veh.mass_matrix()), [m11, m22], rtol=1e-14)
    np.testing.assert_allclose(veh.currents(state, volts), [1.5, 2.5])


def test_coriolis_is_skew_symmetric_and_does_no_work():
    rng = np.random.default_rng(1)
    veh = Vehicle(VehicleParams(com_offset=-0.4))
    states = rng.normal(size=(50, 5)) * 3
    c = veh.coriolis_matrix(states)
    assert c.shape == (50, 2, 2)
    np.testing.assert_array_equal(c + np.swapaxes(c, -1, -2), 0.0)
    nu = states[:, 3:5]
    np.testing.assert_allclose(np.einsum("bi,bij,bj->b", nu, c, nu), 0.0, atol=1e-12)
    assert np.all(np.abs(c[:, 1, 0]) > 0)  # not trivially zero
    np.testing.assert_allclose(c[:, 1, 0], 20 * -0.4 * states[:, 4])


def _power_terms(p: VehicleParams, veh: Vehicle, states, volts, load):
    """Power balance pieces computed from the parameters by hand (not from the model's helpers)."""
    n, r = p.gear_ratio, p.wheel_radius
    half = p.half_track if p.track_reading == "half" else p.half_track / 2
    v, w = states[:, 3], states[:, 4]
    phi = np.stack([(v + half * w) / r, (v - half * w) / r], -1)
    deriv = veh.derivative(states, volts, load)
    if p.armature_inductance > 0:
        cur = states[:, 5:7]
        magnetic = np.sum(p.armature_inductance * cur * deriv[:, 5:7], -1)
    else:
        cur = (volts - p.backemf_constant * n * phi) / p.armature_resistance
        magnetic = 0.0
    electrical = np.sum(volts * cur, -1)
    copper = np.sum(p.armature_resistance * cur**2, -1)
    friction = (
        p.friction_linear * v**2
        + p.friction_angular * w**2
        + n * n * p.motor_friction * np.sum(phi**2, -1)
    )
    load_power = np.sum(load * phi, -1)
    m11 = p.mass + 2 * n * n * p.rotor_inertia / r**2
    m22 = p.inertia + p.mass * p.com_offset**2 + 2 * n * n * p.rotor_inertia * half**2 / r**2
    kinetic_rate = m11 * v * deriv[:, 3] + m22 * w * deriv[:, 4]
    return electrical, copper + friction + load_power + kinetic_rate + magnetic


@pytest.mark.parametrize(
    "changes",
    [
        {},
        {"track_reading": "full", "com_offset": -0.3},
        dict(GENERAL),
        dict(GENERAL, armature_inductance=0.01),
        {"armature_inductance": 0.5, "inertia": 2.0},
    ],
)
def test_power_balance(changes):
    p = VehicleParams(**changes)
    veh = Vehicle(p)
    rng = np.random.default_rng(7)
    states = rng.normal(size=(200, veh.n_states))
    states[:, 3:5] *= 2.0
    volts = rng.uniform(-24, 24, size=(200, 2))
    load = rng.uniform(-0.5, 0.5, size=(200, 2))
    electrical, balance = _power_terms(p, veh, states, volts, load)
    scale = np.abs(electrical) + np.abs(balance)
    assert np.max(np.abs(electrical - balance) / scale) < 1e-9
    if p.armature_inductance == 0:
        np.testing.assert_allclose(veh.electrical_power(states, volts), electrical, rtol=1e-12)


def test_equal_voltages_drive_a_straight_line_to_the_steady_speed():
    veh = Vehicle()  # a = 0.25 != 0: omega stays exactly 0 from rest
    e = 12.0

    def rhs(_t, s):
        return veh.derivative(s, [e, e])

    sol = solve_ivp(rhs, (0.0, 40.0), np.zeros(5), rtol=1e-10, atol=1e-12, dense_output=True)
    v_ss = 0.4375 * 2 * e / 13.0625
    assert v_ss == pytest.approx(0.8038, abs=5e-5)
    assert sol.y[3, -1] == pytest.approx(v_ss, rel=1e-9)
    assert np.max(np.abs(sol.y[4])) == 0.0
    assert np.max(np.abs(sol.y[2])) == 0.0
    assert np.max(np.abs(sol.y[1])) == 0.0
    # first-order response with tau_v = 20/13.0625 s
    tau_v = 20 / 13.0625
    for t in (0.5, tau_v, 4.0):
        assert sol.sol(t)[3] == pytest.approx(v_ss * (1 - math.exp(-t / tau_v)), rel=1e-8)


def test_steady_voltages_on_the_paper_circle():
    v, w = 0.25, -2 * math.pi / 40
    # hand solution: torques from the steady equations, then the motor inverse
    tau_sum = 0.1 * (10 * v - 20 * 0.25 * w * w)
    tau_diff = 0.1 * (10 * w + 20 * 0.25 * w * v) / 0.6
    tau_r, tau_l = (tau_sum + tau_diff) / 2, (tau_sum - tau_diff) / 2
    phi_r, phi_l = (v + 0.6 * w) / 0.1, (v - 0.6 * w) / 0.1
    i_r, i_l = tau_r / 0.35, tau_l / 0.35
    e_r, e_l = 8 * i_r + 0.35 * phi_r, 8 * i_l + 0.35 * phi_l
    veh = Vehicle()
    volts = veh.steady_voltages(v, w)
    np.testing.assert_allclose(volts, [e_r, e_l], rtol=1e-12)
    # physics.md's rounded numbers, to their printed precision
    assert volts[0] == pytest.approx(-0.105, abs=5e-4)
    assert volts[1] == pytest.approx(7.287, abs=5e-4)
    state = veh.initial_state(v=v, omega=w)
    np.testing.assert_allclose(veh.wheel_speeds(state), [1.558, 3.442], atol=5e-4)
    np.testing.assert_allclose(veh.currents(state, volts), [-0.081, 0.760], atol=5e-4)
    assert veh.electrical_power(state, volts) == pytest.approx(5.55, abs=5e-3)
    assert 40 * np.sum(volts**2) == pytest.approx(2124, abs=0.5)
    # holding them keeps (v, omega) constant
    np.testing.assert_allclose(veh.derivative(state, volts)[3:], 0.0, atol=1e-14)
    # the full-track reading needs very different voltages
    full = Vehicle(VehicleParams(track_reading="full")).steady_voltages(v, w)
    assert full[0] == pytest.approx(-3.31, abs=5e-3)
    assert full[1] == pytest.approx(10.49, abs=5e-3)


@pytest.mark.parametrize("inductance", [0.0, 0.02])
def test_steady_voltages_general_motor_hold_the_motion(inductance):
    veh = Vehicle(VehicleParams(armature_inductance=inductance, **GENERAL))
    v = np.array([0.1, 0.5, -0.3])
    w = np.array([0.4, -0.2, 0.0])
    load = np.array([0.1, 0.05])
    volts = veh.steady_voltages(v, w, load_torque=load)
    assert volts.shape == (3, 2)
    state = veh.initial_state(v=v, omega=w, batch_shape=3)
    if inductance:
        # steady currents: the ones the La = 0 motor would draw at these voltages
        plain = Vehicle(VehicleParams(**GENERAL))
        state[:, 5:7] = plain.currents(state[:, :5], volts)
    d = veh.derivative(state, volts, np.broadcast_to(load, (3, 2)))
    np.testing.assert_allclose(d[:, 3:], 0.0, atol=1e-12)


def test_voltages_for_torques_inverts_wheel_torques():
    rng = np.random.default_rng(3)
    veh = Vehicle(VehicleParams(**GENERAL))
    states = rng.normal(size=(20, 5))
    torques = rng.normal(size=(20, 2))
    volts = veh.voltages_for_torques(states, torques)
    np.testing.assert_allclose(veh.wheel_torques(states, volts), torques, rtol=1e-12, atol=1e-14)
    # and the torques drive the dynamics: m v' = m a w^2 - d11 v + (tau_R + tau_L)/r
    d = veh.derivative(states, volts)
    m11 = 20 + 2 * 9 * 2e-4 / 0.01
    v, w = states[:, 3], states[:, 4]
    np.testing.assert_allclose(
        d[:, 3], (5 * w**2 - 10 * v + torques.sum(-1) / 0.1) / m11, rtol=1e-11, atol=1e-13
    )


def test_full_track_reading_halves_the_effective_half_track():
    p = VehicleParams(track_reading="full")
    assert p.effective_half_track == pytest.approx(0.3)
    veh = Vehicle(p)
    np.testing.assert_allclose(veh.wheel_speeds([0, 0, 0, 0.25, -0.5]), [1.0, 4.0], rtol=1e-14)
    np.testing.assert_allclose(veh.input_matrix(), [[10, 10], [3, -3]], rtol=1e-14)


def test_batch_shapes_match_single_calls():
    rng = np.random.default_rng(5)
    for veh in (Vehicle(), Vehicle(VehicleParams(armature_inductance=0.1, **GENERAL))):
        n = veh.n_states
        states = rng.normal(size=(3, 4, n))
        volts = rng.normal(size=(3, 4, 2)) * 10
        load = rng.normal(size=(3, 4, 2))
        batch = veh.derivative(states, volts, load)
        assert batch.shape == (3, 4, n)
        for i in range(3):
            for j in range(4):
                single = veh.derivative(states[i, j], volts[i, j], load[i, j])
                np.testing.assert_allclose(batch[i, j], single, rtol=1e-14, atol=1e-14)
        # shared voltages broadcast against the batch
        shared = veh.derivative(states, volts[0, 0])
        np.testing.assert_allclose(
            shared[2, 3], veh.derivative(states[2, 3], volts[0, 0]), rtol=1e-14, atol=1e-14
        )


def test_array_valued_parameters_match_scalar_vehicles():
    masses = np.array([15.0, 20.0, 30.0])
    offsets = np.array([0.0, 0.25, -0.1])
    veh = Vehicle(VehicleParams(mass=masses, com_offset=offsets))
    assert veh.params.is_batched
    rng = np.random.default_rng(11)
    states = rng.normal(size=(3, 5))
    volts = rng.normal(size=(3, 2)) * 5
    batch = veh.derivative(states, volts)
    for k in range(3):
        single = Vehicle(VehicleParams(mass=masses[k], com_offset=offsets[k]))
        np.testing.assert_allclose(
            batch[k], single.derivative(states[k], volts[k]), rtol=1e-14, atol=1e-15
        )
    # a single state broadcasts against the parameter batch
    spread = veh.derivative(states[0], volts[0])
    assert spread.shape == (3, 5)
    np.testing.assert_allclose(spread[1], Vehicle().derivative(states[0], volts[0]), rtol=1e-14)
    assert veh.mass_matrix().shape == (3, 2, 2)
    # parameter arrays broadcast along a leading axis: shape (3, 1) against batch (3, 4)
    col = Vehicle(VehicleParams(mass=masses[:, None]))
    states2 = rng.normal(size=(3, 4, 5))
    out = col.derivative(states2, np.ones(2))
    np.testing.assert_allclose(
        out[2, 1], Vehicle(VehicleParams(mass=30.0)).derivative(states2[2, 1], np.ones(2))
    )


@pytest.mark.parametrize(
    ("field", "value", "text"),
    [
        ("mass", -1.0, "vehicle.mass: got -1.0"),
        ("wheel_radius", 0.0, "vehicle.wheel_radius: got 0.0"),
        ("inertia", float("nan"), "vehicle.inertia: got nan"),
        ("com_offset", float("inf"), "vehicle.com_offset: got inf"),
        ("friction_linear", -0.5, "vehicle.friction_linear: got -0.5"),
        ("armature_inductance", -1e-3, "vehicle.armature_inductance: got -0.001"),
        ("gear_ratio", "two", "vehicle.gear_ratio: got 'two'"),
        ("track_reading", "quarter", "vehicle.track_reading: got 'quarter'"),
    ],
)
def test_invalid_parameters_raise_config_error_naming_field_and_value(field, value, text):
    with pytest.raises(ConfigError) as info:
        VehicleParams(**{field: value})
    assert info.value.field == f"vehicle.{field}"
    assert str(info.value).startswith(text)
    assert "expected" in str(info.value)


def test_invalid_array_element_is_reported_with_its_index():
    with pytest.raises(ConfigError, match=r"vehicle\.mass: got 'array with element -2\.0 at index"):
        VehicleParams(mass=np.array([20.0, -2.0]))
    # zero is allowed where the contract says >= 0
    assert VehicleParams(friction_linear=0.0, com_offset=-0.2).friction_linear == 0.0


def test_params_dict_round_trip_and_replace():
    p = VehicleParams(mass=np.array([18.0, 22.0]), track_reading="full")
    d = p.to_dict()
    assert d["mass"] == [18.0, 22.0]
    assert VehicleParams.from_dict(d) == p
    assert p.replace(inertia=5.0).inertia == 5.0
    with pytest.raises(ConfigError, match="vehicle.wheel_size"):
        p.replace(wheel_size=0.2)
    with pytest.raises(ConfigError, match="vehicle.colour"):
        VehicleParams.from_dict({"colour": "red"})


def test_initial_state_and_shapes():
    veh = Vehicle(VehicleParams(armature_inductance=0.01))
    s = veh.initial_state(x=1.0, theta=0.5, v=0.2, batch_shape=(2, 3), currents=(0.1, 0.2))
    assert s.shape == (2, 3, 7)
    np.testing.assert_array_equal(s[1, 2], [1.0, 0.0, 0.5, 0.2, 0.0, 0.1, 0.2])
    with pytest.raises(ValueError, match="last axis 7"):
        veh.derivative(np.zeros(5), np.zeros(2))


@pytest.mark.parametrize("inductance", [0.0, 2e-3])
def test_the_constants_give_the_derivative_of_the_equations_of_motion(inductance):
    """``Vehicle.constants()`` (what the compiled loop and the exporters read) are the
    coefficients the NumPy derivative uses."""
    import dataclasses

    vehicle = Vehicle(VehicleParams(armature_inductance=inductance, com_offset=0.05))
    c = vehicle.constants()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.damping_v = 0.0
    n = vehicle.n_states
    state = np.array([0.3, -0.2, 0.4, 0.8, -0.6, 1.5, -0.5][:n])
    u, load = np.array([6.0, 4.0]), np.array([0.2, 0.1])
    v, w = state[3], state[4]
    drive = state[5:7] if n == 7 else u
    expected_v = (
        c.coriolis_v * w * w - c.damping_v * v + c.input_v * drive.sum() - c.load_v * load.sum()
    )
    expected_w = (
        -c.coriolis_w * w * v
        - c.damping_w * w
        + c.input_w * (drive[0] - drive[1])
        - c.load_w * (load[0] - load[1])
    )
    derivative = vehicle.derivative(state, u, load)
    np.testing.assert_allclose(derivative[3:5], [expected_v, expected_w], rtol=1e-12)
    if n == 7:
        back = c.backemf_v * v + np.array([1.0, -1.0]) * c.backemf_w * w
        currents = c.inv_inductance * u - c.resistance_over_inductance * state[5:7] - back
        np.testing.assert_allclose(derivative[5:7], currents, rtol=1e-12)
    else:
        assert c.inv_inductance == c.resistance_over_inductance == 0.0
    assert c.single_vehicle and c.half_track == vehicle.params.effective_half_track
