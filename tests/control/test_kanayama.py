"""Tests of agvtrack.control.kanayama: conventions, the analytic feed-forward, steady state and
the closed loop on the paper's circle."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from agvtrack.control.base import Observation
from agvtrack.control.kanayama import KanayamaController
from agvtrack.errors import ConfigError
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle, ReferenceSample
from agvtrack.vehicle import Vehicle, VehicleParams


def _obs_at(ref: ReferenceSample, k: int, state: np.ndarray) -> Observation:
    fields = ("t", "x", "y", "theta", "v", "omega", "dv", "domega")
    sample = ReferenceSample(**{f: np.asarray(getattr(ref, f)[k]) for f in fields})
    return Observation(float(ref.t[k]), state, sample)


@pytest.fixture(scope="module")
def circle_run():
    return simulate(Vehicle(), KanayamaController(), Circle())


def test_on_reference_gives_the_steady_circle_voltages():
    # on the reference pose with the reference velocities every error and q_c - q vanish, and on
    # the circle dq_c = 0: the computed torque must be the steady torque (physics note:
    # E_R = -0.105 V, E_L = 7.287 V)
    vehicle = Vehicle()
    ref = Circle().sample(np.array([0.0, 7.3]))
    ctl = KanayamaController()
    ctl.reset(1)
    for k in range(2):
        state = np.zeros((1, 5))
        state[0, :3] = ref.pose()[k]
        state[0, 3] = ref.v[k]
        state[0, 4] = ref.omega[k]
        u = ctl.step(_obs_at(ref, k, state))
        np.testing.assert_allclose(u[0], vehicle.steady_voltages(0.25, -np.pi / 20), atol=1e-12)
        np.testing.assert_allclose(u[0], [-0.105, 7.287], atol=5e-4)


def test_sign_conventions_of_the_kinematic_law():
    ref = Circle().sample(np.array([0.0]))  # at the origin heading +x, omega_r < 0
    ctl = KanayamaController(kx=1.0, ky=16.0, ktheta=8.0)
    ctl.reset(3)
    state = np.zeros((3, 5))
    state[0, 0] = -0.1  # behind the reference: speed up
    state[1, 1] = -0.1  # to the right of the reference (reference on the left): turn left
    state[2, 2] = 0.2  # heading left of the reference: turn right
    v_c, w_c, _, _ = ctl.commands(_obs_at(ref, 0, state))
    wr = -2 * np.pi / 40
    np.testing.assert_allclose(v_c, [0.25 + 0.1, 0.25, 0.25 * np.cos(-0.2)], atol=1e-12)
    np.testing.assert_allclose(
        w_c, [wr, wr + 0.25 * 16 * 0.1, wr + 0.25 * 8 * np.sin(-0.2)], atol=1e-12
    )


def test_analytic_command_derivatives_match_a_smooth_trajectory():
    # v_c and omega_c depend on the pose only. Drive a unicycle with smooth v(t), omega(t) far
    # from the reference (an independent solve_ivp solution at rtol 1e-12); central differences
    # of v_c(t), omega_c(t) along it must equal the analytic derivatives to O(h^2).
    def speeds(t):
        return 0.3 + 0.1 * np.sin(1.3 * t), 0.5 * np.cos(0.7 * t)

    def rhs(t, q):
        v, w = speeds(t)
        return [v * np.cos(q[2]), v * np.sin(q[2]), w]

    sol = solve_ivp(rhs, (0.0, 12.0), [0.3, -0.4, 0.5], rtol=1e-12, atol=1e-12, dense_output=True)
    h = 1e-3
    t = np.linspace(0.5, 11.5, 57)
    ref = Circle(duration=12.0)
    ctl = KanayamaController()

    def commands(tk):
        pose = sol.sol(tk).T
        v, w = speeds(tk)
        state = np.column_stack((pose, v, w))
        ctl.reset(tk.size)
        return ctl.commands(Observation(0.0, state, ref.sample(tk)))

    v_c, w_c, dv_c, dw_c = commands(t)
    v_plus, w_plus, _, _ = commands(t + h)
    v_minus, w_minus, _, _ = commands(t - h)
    num_dv = (v_plus - v_minus) / (2 * h)
    num_dw = (w_plus - w_minus) / (2 * h)
    # derivatives are of order 0.1-1 here, so 1e-6 is a tight check
    assert np.max(np.abs(dv_c)) > 0.1 and np.max(np.abs(dw_c)) > 1.0
    np.testing.assert_allclose(num_dv, dv_c, rtol=0, atol=1e-6)
    np.testing.assert_allclose(num_dw, dw_c, rtol=0, atol=1e-6)


@pytest.mark.slow
def test_circle_from_rest_tracks_within_a_centimetre(circle_run):
    m = circle_run.metrics()
    # issue target: position RMSE < 1 cm (measured 4.99 mm, max 32.8 mm, peak 45.3 V)
    assert m["position_rmse"][0] < 0.01
    assert m["position_max"][0] < 0.04
    assert m["position_final"][0] < 1e-6  # position feedback removes the start-up lag
    assert 40.0 < m["peak_voltage"][0] < 50.0  # unsaturated computed torque needs ~45 V


def test_circle_with_24_volt_limit_still_within_a_centimetre():
    r = simulate(Vehicle(), KanayamaController(voltage_limit=24.0), Circle())
    m = r.metrics()
    assert m["peak_voltage"][0] <= 24.0
    assert m["position_rmse"][0] < 0.01  # measured 6.2 mm
    assert m["position_final"][0] < 1e-6


def test_converges_from_a_pose_offset_and_batch_members_are_independent():
    offsets = np.array([[0.0, 0.0, 0.0], [0.2, -0.3, 0.4]])
    kx = np.array([1.0, 2.0])
    ctl = KanayamaController(kx=kx, ky=16.0, ktheta=8.0, k4=5.0)
    r = simulate(Vehicle(), ctl, Circle(), pose_offset=offsets)
    m = r.metrics()
    assert np.all(m["position_final"] < 1e-4)
    single = simulate(Vehicle(), KanayamaController(kx=2.0), Circle(), pose_offset=offsets[1])
    np.testing.assert_allclose(r.state[1], single.state[0], rtol=0, atol=1e-12)


def test_model_parameters_are_used(circle_run):
    # with an exact model, computed torque makes the closed loop independent of the plant: a
    # twice as heavy vehicle tracks as the nominal one does (4.978 mm against 4.986 mm RMS; the
    # small difference is the zero-order hold). The nominal model on the heavy plant does not
    # (10.2 mm RMS, speed ITAE 0.380 against 0.0513).
    heavy = VehicleParams(mass=40.0, inertia=8.0)
    plant = Vehicle(heavy)
    nominal = circle_run.metrics()
    matched = simulate(plant, KanayamaController(heavy), Circle()).metrics()
    mismatched = simulate(plant, KanayamaController(), Circle()).metrics()
    np.testing.assert_allclose(matched["position_rmse"], nominal["position_rmse"], rtol=0.01)
    np.testing.assert_allclose(matched["speed_itae"], nominal["speed_itae"], rtol=0.01)
    assert mismatched["speed_itae"][0] > 5.0 * matched["speed_itae"][0]


def test_bad_configuration_raises():
    with pytest.raises(ConfigError, match="kx"):
        KanayamaController(kx=-1.0)
    with pytest.raises(ConfigError, match="voltage_limit"):
        KanayamaController(voltage_limit=0.0)
    with pytest.raises(ConfigError, match="vehicle_params"):
        KanayamaController(vehicle_params={"mass": 3})
    with pytest.raises(ConfigError, match="ky"):
        KanayamaController(ky=np.ones(3)).reset(2)
    ctl = KanayamaController()
    with pytest.raises(RuntimeError, match="reset"):
        ctl.step(_obs_at(Circle().sample(np.array([0.0])), 0, np.zeros((1, 5))))


def test_default_is_the_constructor_defaults_and_config_lists_per_member_gains():
    assert KanayamaController.default().config() == KanayamaController().config()
    cfg = KanayamaController(kx=np.array([1.0, 2.5]), voltage_limit=24.0).config()
    assert cfg["kx"] == [1.0, 2.5] and cfg["ky"] == 16.0 and cfg["voltage_limit"] == 24.0
    with pytest.raises(ConfigError, match="batch_size"):
        KanayamaController().reset(True)


def test_a_per_member_model_drives_each_member_as_its_own_model_would():
    # the computed torque with one model per member (array parameters) must equal, member by
    # member, the controller built with that member's scalar model (same plant for all)
    masses = np.array([18.0, 30.0])
    offsets = np.array([[0.1, -0.2, 0.3], [0.1, -0.2, 0.3]])
    ctl = KanayamaController(VehicleParams(mass=masses), voltage_limit=24.0)
    run = simulate(Vehicle(), ctl, Circle(duration=5.0), pose_offset=offsets, kernel="numpy")
    for k, mass in enumerate(masses):
        alone = KanayamaController(VehicleParams(mass=float(mass)), voltage_limit=24.0)
        single = simulate(
            Vehicle(), alone, Circle(duration=5.0), pose_offset=offsets[k], kernel="numpy"
        )
        np.testing.assert_allclose(run.voltages[k], single.voltages[0], rtol=0, atol=1e-12)
    assert not np.allclose(run.voltages[0], run.voltages[1])
