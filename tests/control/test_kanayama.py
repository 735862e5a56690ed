"""Tests of agvtrack.control.kanayama: conventions, the analytic feed-forward, steady state and
the closed loop on the paper's circle."""

from __future__ import annotations

from dataclasses import replace
from functools import partial

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import agvtrack.sim
from agvtrack.control import make_controller
from agvtrack.control.base import Observation
from agvtrack.control.kanayama import KanayamaController
from agvtrack.errors import ConfigError
from agvtrack.experiments.suites import EVALUATION_SUITE, draw_run, simulate_runs
from agvtrack.experiments.tune_baselines import baseline_tables
from agvtrack.metrics import robot_frame_errors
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


def test_sign_conventions_while_reversing():
    # the circle driven in reverse: same point, heading θ_r = π, v_r = −0.25 m/s, same ω_r.
    # Cross-track: the term v_r k_y e2 keeps the sign of v_r (reversing, a robot to the right of
    # the path swings its tail towards it); heading: |v_r| k_θ sin e3 turns towards θ_r
    # (ė3 = ω_r − ω), as when driving forwards
    ref = Circle(reverse=True).sample(np.array([0.0]))
    assert ref.v[0] == pytest.approx(-0.25) and ref.theta[0] == pytest.approx(np.pi)
    ctl = KanayamaController(kx=1.0, ky=16.0, ktheta=8.0)
    ctl.reset(3)
    state = np.tile([0.0, 0.0, np.pi, -0.25, 0.0], (3, 1))
    state[0, 0] = 0.1  # ahead of the reference on its way (+x): e1 = +0.1, reverse slower
    state[1, 1] = 0.1  # the reference on the robot's left (its left is −y): e2 = +0.1
    state[2, 2] = np.pi - 0.2  # heading error e3 = +0.2
    e1, e2, e3 = robot_frame_errors(ref.x, ref.y, ref.theta, state[:, 0], state[:, 1], state[:, 2])
    np.testing.assert_allclose([e1[0], e2[1], e3[2]], [0.1, 0.1, 0.2], atol=1e-12)
    v_c, w_c, _, _ = ctl.commands(_obs_at(ref, 0, state))
    wr = -2 * np.pi / 40
    # e2 = +0.1: ω < ω_r points the nose up (+y) and so the tail, which leads, down to the path
    np.testing.assert_allclose(v_c, [-0.25 + 0.1, -0.25, -0.25 * np.cos(0.2)], atol=1e-12)
    np.testing.assert_allclose(
        w_c, [wr, wr - 0.25 * 16 * 0.1, wr + 0.25 * 8 * np.sin(0.2)], atol=1e-12
    )


@pytest.mark.parametrize("v_r", [0.3, -0.3, 0.0, -1.2])
def test_kinematic_loop_decreases_kanayamas_lyapunov_function_for_either_sign_of_v_r(v_r):
    # V = (e1² + e2²)/2 + (1 − cos e3)/k_y; with v = v_c, ω = ω_c the error dynamics give
    # V̇ = −k_x e1² − |v_r| k_θ sin² e3 / k_y <= 0 for either sign of v_r (with k_θ instead of
    # sign(v_r) k_θ the last term would be + |v_r| k_θ sin² e3 / k_y when reversing)
    kx, ky, kth, wr = 1.5, 16.0, 8.0, 0.4
    rng = np.random.default_rng(7)
    n = 200
    ref = ReferenceSample(
        t=np.zeros(n),
        x=rng.uniform(-1, 1, n),
        y=rng.uniform(-1, 1, n),
        theta=rng.uniform(-np.pi, np.pi, n),
        v=np.full(n, v_r),
        omega=np.full(n, wr),
        dv=np.zeros(n),
        domega=np.zeros(n),
    )
    state = np.column_stack(
        (
            ref.x + rng.uniform(-0.3, 0.3, n),
            ref.y + rng.uniform(-0.3, 0.3, n),
            ref.theta + rng.uniform(-2.5, 2.5, n),
            np.zeros(n),
            np.zeros(n),
        )
    )
    ctl = KanayamaController(kx=kx, ky=ky, ktheta=kth)
    ctl.reset(n)
    v, w, _, _ = ctl.commands(Observation(0.0, state, ref))
    e1, e2, e3 = robot_frame_errors(ref.x, ref.y, ref.theta, state[:, 0], state[:, 1], state[:, 2])
    de1 = w * e2 - v + v_r * np.cos(e3)
    de2 = -w * e1 + v_r * np.sin(e3)
    de3 = wr - w
    v_dot = e1 * de1 + e2 * de2 + np.sin(e3) * de3 / ky
    expected = -kx * e1**2 - abs(v_r) * kth * np.sin(e3) ** 2 / ky
    np.testing.assert_allclose(v_dot, expected, rtol=0, atol=1e-12)
    assert np.all(v_dot <= 1e-15)


@pytest.mark.parametrize("direction", [1.0, -1.0], ids=["forwards", "reversing"])
def test_analytic_command_derivatives_match_a_smooth_trajectory(direction):
    # v_c and omega_c depend on the pose only. Drive a unicycle with smooth v(t), omega(t) far
    # from the reference (an independent solve_ivp solution at rtol 1e-12); central differences
    # of v_c(t), omega_c(t) along it must equal the analytic derivatives to O(h^2). Reversing,
    # the reference and the unicycle drive backwards (v_r < 0 and v < 0 throughout).
    def speeds(t):
        return direction * (0.3 + 0.1 * np.sin(1.3 * t)), 0.5 * np.cos(0.7 * t)

    def rhs(t, q):
        v, w = speeds(t)
        return [v * np.cos(q[2]), v * np.sin(q[2]), w]

    sol = solve_ivp(rhs, (0.0, 12.0), [0.3, -0.4, 0.5], rtol=1e-12, atol=1e-12, dense_output=True)
    h = 1e-3
    t = np.linspace(0.5, 11.5, 57)
    ref = Circle(duration=12.0, reverse=direction < 0)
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


@pytest.mark.slow
@pytest.mark.parametrize("gains", ["tuned", "defaults"])
@pytest.mark.parametrize("name", ["circle_reverse", "spline_reverse"])
def test_shipped_gains_hold_the_reversing_scenarios_as_they_hold_them_forwards(
    name, gains, monkeypatch
):
    # seed 0 of the evaluation scenario (its plant spread, start offset and sensor noise, 24 V)
    # against the same run with the reference driven forwards. Measured (both loops), tuned:
    # 6.54 mm reversing and forwards on circle_reverse, 12.39 against 12.52 mm on
    # spline_reverse; defaults 8.8 and 16.9 mm reversing. Before the sign(v_r) k_θ term it lost
    # the path: tuned 164 and 174 mm, defaults 569 and 606 mm.
    reversing = next(s for s in EVALUATION_SUITE if s.name == name)
    forwards = replace(reversing, reference={**reversing.reference, "reverse": False})
    # the tuned gains of agvtrack/data/baseline_gains.json, or the defaults knowing the limit
    tables = {
        "tuned": baseline_tables()["kanayama"],
        "defaults": {"name": "kanayama", "voltage_limit": 24.0},
    }
    table = tables[gains]

    def run(scenario, kernel):
        monkeypatch.setattr(agvtrack.sim, "simulate", partial(simulate, kernel=kernel))
        ctl = make_controller(table, VehicleParams())
        return simulate_runs(ctl, scenario, [draw_run(scenario, 0)])

    compiled, numpy_loop = run(reversing, "auto"), run(reversing, "numpy")
    assert compiled.info["kernel"] == "compiled" and numpy_loop.info["kernel"] == "numpy"
    for field in ("state", "voltages"):
        a, b = getattr(compiled, field), getattr(numpy_loop, field)
        scale = np.max(np.abs(b), axis=(0, 1))
        assert np.all(np.max(np.abs(a - b), axis=(0, 1)) <= 1e-12 * scale), field
    assert not compiled.diverged.any()
    assert np.all(compiled.reference.v < 0)
    reverse_metrics = compiled.metrics()
    forward_metrics = run(forwards, "auto").metrics()
    assert reverse_metrics["position_rmse"][0] < 1.2 * forward_metrics["position_rmse"][0]
    assert reverse_metrics["position_rmse"][0] < 0.025
    assert reverse_metrics["position_final"][0] < 1.5 * forward_metrics["position_final"][0] + 1e-3
