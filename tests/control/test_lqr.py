"""Tests of agvtrack.control.lqr: the linearisation against the physics note and the nonlinear
error dynamics, the gain against python-control, stability, the feed-forward on the exact
circle, and the closed loop against its own linear prediction."""

from __future__ import annotations

from dataclasses import replace
from functools import partial

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import agvtrack.sim
from agvtrack.control import make_controller
from agvtrack.control.base import Controller, Observation
from agvtrack.control.lqr import LQRController, feedforward_voltages
from agvtrack.errors import ConfigError
from agvtrack.experiments.suites import EVALUATION_SUITE, draw_run, simulate_runs
from agvtrack.experiments.tune_baselines import baseline_tables
from agvtrack.metrics import robot_frame_errors
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle, Line, ReferenceSample
from agvtrack.vehicle import Vehicle, VehicleParams

OMEGA_CIRCLE = -2 * np.pi / 40


@pytest.fixture(scope="module")
def lqr() -> LQRController:
    ctl = LQRController()
    ctl.reset(1)
    return ctl


def test_linearisation_matches_the_physics_note_numbers(lqr):
    # physics note: M22 = 5.25, input gain k_m/(R_a r) = 0.4375 N/V, back-EMF damping 3.0625 on
    # v and 1.1025 on ω, friction 10; m a = 5, m = 20, L/r = 6
    v_r, w_r = 0.25, OMEGA_CIRCLE
    a, b = lqr.linearisation(v_r, w_r)
    dv, dw = 13.0625 / 20, 11.1025 / 5.25
    cv, cw = 5.0 / 20, 5.0 / 5.25
    gv, gw = 0.4375 / 20, 0.4375 * 6.0 * 0.1 / 5.25
    expected_a = np.array(
        [
            [0, w_r, 0, 1, 0],
            [-w_r, 0, v_r, 0, 0],
            [0, 0, 0, 0, 1],
            [0, 0, 0, -dv, 2 * cv * w_r],
            [0, 0, 0, -cw * w_r, -cw * v_r - dw],
        ]
    )
    expected_b = np.array([[0, 0], [0, 0], [0, 0], [-gv, -gv], [-gw, gw]])
    np.testing.assert_allclose(a, expected_a, rtol=0, atol=1e-10)
    np.testing.assert_allclose(b, expected_b, rtol=0, atol=1e-12)


def _nonlinear_error_rate(vehicle, ref, z, delta_e):
    """ż of the exact error dynamics (Kanayama's equations plus Vehicle.derivative)."""
    e1, e2, e3, ev, ew = z
    theta = ref["theta"] - e3
    dx = np.cos(theta) * e1 - np.sin(theta) * e2
    dy = np.sin(theta) * e1 + np.cos(theta) * e2
    v, w = ref["v"] - ev, ref["omega"] - ew
    state = np.array([ref["x"] - dx, ref["y"] - dy, theta, v, w])
    e_ff = feedforward_voltages(vehicle, ref["v"], ref["omega"], ref["dv"], ref["domega"])
    rate = vehicle.derivative(state, e_ff + delta_e)
    return np.array(
        [
            w * e2 - v + ref["v"] * np.cos(e3),
            -w * e1 + ref["v"] * np.sin(e3),
            ref["omega"] - w,
            ref["dv"] - rate[3],
            ref["domega"] - rate[4],
        ]
    )


@pytest.mark.parametrize("v_r, w_r", [(0.25, OMEGA_CIRCLE), (0.8, 1.3), (0.1, 0.0)])
def test_linearisation_is_the_jacobian_of_the_nonlinear_error_dynamics(lqr, v_r, w_r):
    vehicle = lqr.vehicle
    ref = {"x": 0.3, "y": -0.2, "theta": 2.0, "v": v_r, "omega": w_r, "dv": 0.0, "domega": 0.0}
    a, b = lqr.linearisation(v_r, w_r)
    eta = 1e-6
    num_a = np.empty((5, 5))
    for j in range(5):
        dz = np.zeros(5)
        dz[j] = eta
        num_a[:, j] = (
            _nonlinear_error_rate(vehicle, ref, dz, 0.0)
            - _nonlinear_error_rate(vehicle, ref, -dz, 0.0)
        ) / (2 * eta)
    num_b = np.empty((5, 2))
    for j in range(2):
        du = np.zeros(2)
        du[j] = 1e-3
        num_b[:, j] = (
            _nonlinear_error_rate(vehicle, ref, np.zeros(5), du)
            - _nonlinear_error_rate(vehicle, ref, np.zeros(5), -du)
        ) / 2e-3
    # at z = 0, δE = 0 the error rate itself vanishes: E_ff holds the reference
    np.testing.assert_allclose(_nonlinear_error_rate(vehicle, ref, np.zeros(5), 0.0), 0, atol=1e-12)
    np.testing.assert_allclose(a, num_a, rtol=0, atol=1e-8)
    np.testing.assert_allclose(b, num_b, rtol=0, atol=1e-10)


def test_gain_matches_python_control_dlqr(lqr, python_control):
    control = python_control
    ad, bd = lqr.discrete_model(0.25, OMEGA_CIRCLE)
    q, r = lqr.weight_matrices()
    k_ref, _, _ = control.dlqr(ad, bd, q, r)
    k = lqr.gain(0.25, OMEGA_CIRCLE)
    np.testing.assert_allclose(k, k_ref, rtol=1e-8, atol=1e-8 * np.abs(k_ref).max())
    # and the discretisation against python-control's zero-order hold
    sys_d = control.c2d(control.ss(*lqr.linearisation(0.25, OMEGA_CIRCLE), np.eye(5), 0), 0.01)
    np.testing.assert_allclose(ad, sys_d.A, rtol=0, atol=1e-12)
    np.testing.assert_allclose(bd, sys_d.B, rtol=0, atol=1e-12)


@pytest.mark.slow
def test_inductance_adds_the_currents_to_the_design():
    params = VehicleParams(armature_inductance=0.01)
    ctl = LQRController(params)
    a, b = ctl.linearisation(0.25, OMEGA_CIRCLE)
    assert a.shape == (7, 7) and b.shape == (7, 2)
    # di/dt = (E − R i − k_b φ̇)/L_a: e_i rows, −J_E = −1/L_a on its own motor
    np.testing.assert_allclose(b[5:], -np.eye(2) / 0.01, rtol=1e-10)
    np.testing.assert_allclose(np.diag(a[5:, 5:]), [-8.0 / 0.01] * 2, rtol=1e-10)
    k = ctl.gain(0.25, OMEGA_CIRCLE)
    ad, bd = ctl.discrete_model(0.25, OMEGA_CIRCLE)
    assert np.max(np.abs(np.linalg.eigvals(ad - bd @ k))) < 1.0
    # and the closed loop on that plant converges from an offset (dt below 2.5 L_a/R_a)
    plant = Vehicle(VehicleParams(armature_inductance=0.01))
    r = simulate(
        plant,
        LQRController(params),
        Circle(duration=10.0),
        pose_offset=[0, 0.1, 0],
        dt=0.002,
        voltage_limit=24.0,
    )
    assert r.position_error[0, -1] < 0.01 * r.position_error[0, 0]  # measured 0.2 %


@pytest.mark.parametrize("direction", [1.0, -1.0], ids=["forwards", "reversing"])
def test_closed_loop_linearisation_is_stable_over_the_grid_and_between_nodes(lqr, direction):
    speeds = direction * np.linspace(0.05, 1.5, 23)
    yaw_rates = np.linspace(-2.0, 2.0, 33)  # includes points between the table nodes
    worst = 0.0
    for v_r in speeds:
        for w_r in yaw_rates:
            ad, bd = lqr.discrete_model(v_r, w_r)
            k = lqr.scheduled_gain(np.array([v_r]), np.array([w_r]))[0]
            worst = max(worst, np.max(np.abs(np.linalg.eigvals(ad - bd @ k))))
    assert worst < 1.0
    # at the nodes the interpolated gain is the exact gain
    v_node = direction * lqr._speeds[3]
    node = lqr.scheduled_gain(np.array([v_node]), np.array([lqr._yaw_rates[5]]))[0]
    np.testing.assert_allclose(node, lqr.gain(v_node, lqr._yaw_rates[5]), rtol=1e-12)


def test_a_forward_design_destabilises_a_reversing_reference(lqr):
    # why the reversing table: v_r enters ė2 = ... + v_r e3 (and the motor Jacobians), so the
    # gain designed at +|v_r| feeds the heading error back with the wrong sign at −|v_r|; the
    # gain designed at −|v_r| stabilises it. The scheduled gain of a v_r < 0 is that one
    # (at a grid node, where interpolation is exact).
    v_r, w_r = -lqr._speeds[2], lqr._yaw_rates[8]  # −0.31 m/s on a straight line
    ad, bd = lqr.discrete_model(v_r, w_r)
    forward_design = lqr.gain(-v_r, w_r)
    reverse_design = lqr.gain(v_r, w_r)
    assert np.max(np.abs(np.linalg.eigvals(ad - bd @ forward_design))) > 1.0
    assert np.max(np.abs(np.linalg.eigvals(ad - bd @ reverse_design))) < 1.0
    assert not np.allclose(forward_design, reverse_design)
    scheduled = lqr.scheduled_gain(np.array([v_r, -v_r]), np.array([w_r, w_r]))
    np.testing.assert_allclose(scheduled[0], reverse_design, rtol=1e-12)
    np.testing.assert_allclose(scheduled[1], forward_design, rtol=1e-12)


class _FeedForwardOnly(Controller):
    def __init__(self, vehicle: Vehicle) -> None:
        self.vehicle = vehicle

    def reset(self, batch_size: int) -> None:
        pass

    def step(self, obs: Observation) -> np.ndarray:
        r = obs.reference
        e = feedforward_voltages(self.vehicle, r.v, r.omega, r.dv, r.domega)
        return np.broadcast_to(e, (obs.state.shape[0], 2))


@pytest.mark.slow
@pytest.mark.parametrize("inductance", [0.0, 0.01])
def test_feedforward_alone_holds_the_nominal_circle_from_the_exact_start(inductance):
    params = VehicleParams(armature_inductance=inductance)
    vehicle = Vehicle(params)
    circle = Circle()
    e_ff = feedforward_voltages(vehicle, 0.25, OMEGA_CIRCLE, 0.0, 0.0)
    # physics note: the steady circle voltages
    np.testing.assert_allclose(e_ff, [-0.105, 7.287], atol=5e-4)
    np.testing.assert_allclose(e_ff, Vehicle().steady_voltages(0.25, OMEGA_CIRCLE), atol=1e-12)
    state0 = vehicle.initial_state(v=0.25, omega=OMEGA_CIRCLE)
    if inductance:
        # steady currents −0.081 A and 0.760 A (physics note)
        state0[5:] = (e_ff - 0.35 * np.array([1.558, 3.442])) / 8.0
        state0[5:] = (e_ff - 0.35 * vehicle.wheel_speeds(state0)) / 8.0
    r = simulate(vehicle, _FeedForwardOnly(vehicle), circle, initial_state=state0, dt=0.001)
    # RK4 at dt = 1 ms: only integration error remains
    assert r.metrics()["position_max"][0] < 1e-9
    assert np.max(np.abs(r.heading_error)) < 1e-9


def _lqr_run(reference, offset, duration=10.0, **kwargs):
    return simulate(
        Vehicle(), LQRController(**kwargs), reference, pose_offset=offset, duration=duration
    )


def _linear_mismatch(reference, lqr, lateral, duration=6.0):
    """Largest |z_sim − z_lin| of the pose errors from a lateral offset, and the final error."""
    start = reference.sample(0.0)
    state0 = np.zeros((1, 5))
    state0[0, :3] = start.pose() + [0.0, -lateral, 0.0]
    state0[0, 3], state0[0, 4] = start.v, start.omega
    r = simulate(Vehicle(), LQRController(), reference, initial_state=state0, duration=duration)
    e1, e2, e3 = r.robot_frame_errors()
    z_sim = np.stack(
        [e1[0], e2[0], e3[0], start.v - r.state[0, :, 3], start.omega - r.state[0, :, 4]], -1
    )
    v_r, w_r = float(start.v), float(start.omega)
    ad, bd = lqr.discrete_model(v_r, w_r)
    closed = ad - bd @ lqr.scheduled_gain(np.array([v_r]), np.array([w_r]))[0]
    z_lin = [z_sim[0]]
    for _ in range(len(r.t) - 1):
        z_lin.append(closed @ z_lin[-1])
    mismatch = np.max(np.abs(z_sim[:, :3] - np.array(z_lin)[:, :3]))
    return mismatch, np.hypot(z_sim[-1, 0], z_sim[-1, 1])


@pytest.mark.slow
@pytest.mark.parametrize("reference", [Line(), Circle()], ids=["line", "circle"])
def test_small_offset_decays_as_the_linear_closed_loop_predicts(reference, lqr):
    # on a line and on a circle (v_r, ω_r) is constant, so to first order the error obeys
    # z_{k+1} = (A_d − B_d K) z_k. The simulated nonlinear loop from a 1 cm lateral offset must
    # follow that prediction within 2 % of the offset, and the mismatch must be of second order:
    # halving the offset divides it by four (a wrong linearisation leaves a first-order mismatch,
    # which would only halve).
    big, final = _linear_mismatch(reference, lqr, 0.01)
    small, _ = _linear_mismatch(reference, lqr, 0.005)
    assert big < 0.02 * 0.01
    assert 3.6 < big / small < 4.4
    assert final < 0.05 * 0.01  # measured: 3.0 % (line), see the linear prediction


@pytest.mark.parametrize(
    "reference",
    [Line(), Circle(), Line(reverse=True), Circle(reverse=True)],
    ids=["line", "circle", "line-reversing", "circle-reversing"],
)
def test_large_offset_converges_under_the_24_volt_limit(reference):
    offsets = np.array([[0.0, 0.3, 0.0], [-0.2, -0.2, 0.5]])
    ctl = LQRController(voltage_limit=24.0)
    r = simulate(Vehicle(), ctl, reference, pose_offset=offsets, duration=15.0)
    err = r.position_error
    assert np.all(np.abs(r.voltages) <= 24.0)
    assert np.all(err[:, -1] < 1e-4)
    # decay: the error over the last third never comes back above a tenth of its start
    assert np.all(err[:, 1000:].max(axis=1) < 0.1 * err[:, 0])


def test_circle_from_rest_tracks_like_kanayama():
    # measured 4.12 mm RMS (Kanayama 4.99 mm), final error at round-off
    m = simulate(Vehicle(), LQRController(voltage_limit=24.0), Circle()).metrics()
    assert m["position_rmse"][0] < 0.01
    assert m["position_final"][0] < 1e-9
    assert m["peak_voltage"][0] <= 24.0


def test_per_member_weights_equal_separate_runs():
    weights = np.array([400.0, 4000.0])
    both = _lqr_run(Circle(), [[0.0, 0.1, 0.0]] * 2, duration=3.0, q_along=weights)
    second = _lqr_run(Circle(), [0.0, 0.1, 0.0], duration=3.0, q_along=4000.0)
    np.testing.assert_allclose(both.state[1], second.state[0], rtol=0, atol=1e-12)
    assert not np.allclose(both.state[0], both.state[1])


def test_registry_builds_it_and_config_round_trips():
    ctl = make_controller({"name": "lqr", "q_cross": 100.0, "voltage_limit": 24.0}, VehicleParams())
    assert isinstance(ctl, LQRController)
    cfg = ctl.config()
    assert cfg["q_cross"] == 100.0 and cfg["voltage_limit"] == 24.0
    rebuilt = LQRController(**{k: v for k, v in cfg.items() if k not in ("type",)})
    assert rebuilt.config() == cfg
    assert LQRController.default().config() == LQRController().config()


@settings(max_examples=30, deadline=None)
@given(
    field=st.sampled_from(list(LQRController.TUNABLE)),
    value=st.one_of(
        st.floats(max_value=0.0, allow_nan=False),
        st.just(float("nan")),
        st.just(float("inf")),
    ),
)
def test_bad_weights_raise_a_config_error_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        LQRController(**{field: value})


def test_bad_configuration_raises():
    with pytest.raises(ConfigError, match="speed_range"):
        LQRController(speed_range=(0.0, 1.0))
    with pytest.raises(ConfigError, match="grid"):
        LQRController(grid=(1, 5))
    with pytest.raises(ConfigError, match="vehicle_params"):
        LQRController(VehicleParams(mass=np.array([20.0, 30.0])))
    with pytest.raises(ConfigError, match="q_along"):
        LQRController(q_along=np.ones(3)).reset(2)
    with pytest.raises(RuntimeError, match="reset"):
        ref = Circle().sample(0.0)
        LQRController().step(Observation(0.0, np.zeros((1, 5)), ref))


def test_robot_frame_error_convention_is_the_metrics_one(lqr):
    ref = Circle().sample(np.asarray(3.0))
    state = np.array([[0.1, -0.05, 0.2, 0.2, -0.1]])
    z, _ = lqr.errors(Observation(3.0, state, ref))
    e = robot_frame_errors(ref.x, ref.y, ref.theta, state[:, 0], state[:, 1], state[:, 2])
    np.testing.assert_allclose(z[0, :3], np.ravel(e), rtol=0, atol=0)
    np.testing.assert_allclose(z[0, 3:], [0.25 - 0.2, OMEGA_CIRCLE + 0.1], rtol=0, atol=1e-15)
    assert isinstance(ref, ReferenceSample)


@pytest.mark.slow
def test_same_bits_whatever_the_blas_thread_count():
    import hashlib
    import os
    import subprocess
    import sys

    script = (
        "import hashlib, numpy as np\n"
        "from agvtrack.control.lqr import LQRController\n"
        "from agvtrack.control.pure_pursuit import PurePursuitController\n"
        "from agvtrack.sim import simulate\n"
        "from agvtrack.trajectory import Circle\n"
        "from agvtrack.vehicle import Vehicle\n"
        "h = hashlib.sha256()\n"
        "for c in (LQRController(), PurePursuitController()):\n"
        "    r = simulate(Vehicle(), c, Circle(duration=1.0), pose_offset=[[0, 0.1, 0.2]] * 3)\n"
        "    h.update(r.state.tobytes())\n"
        "print(h.hexdigest())\n"
    )
    digests = set()
    for threads in ("1", "2"):
        env = dict(os.environ, OPENBLAS_NUM_THREADS=threads, OMP_NUM_THREADS=threads)
        out = subprocess.run(
            [sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True
        )
        digests.add(out.stdout.strip())
    assert len(digests) == 1
    assert len(next(iter(digests))) == len(hashlib.sha256().hexdigest())


@pytest.mark.slow
@pytest.mark.parametrize("gains", ["tuned", "defaults"])
@pytest.mark.parametrize("name", ["circle_reverse", "spline_reverse"])
def test_shipped_gains_hold_the_reversing_scenarios_as_they_hold_them_forwards(
    name, gains, monkeypatch
):
    # seed 0 of the evaluation scenario (its plant spread, start offset and sensor noise, 24 V)
    # against the same run with the reference driven forwards. Measured (both loops), tuned:
    # 7.61 mm reversing against 7.47 mm forwards on circle_reverse, 13.08 against 13.22 mm on
    # spline_reverse; defaults 7.7 and 15.4 mm reversing. With the forward table read at
    # v_r < 0 it lost the path: tuned 997 and 914 mm, defaults 241 and 238 mm.
    reversing = next(s for s in EVALUATION_SUITE if s.name == name)
    forwards = replace(reversing, reference={**reversing.reference, "reverse": False})
    # the tuned gains of agvtrack/data/baseline_gains.json, or the defaults knowing the limit
    tables = {"tuned": baseline_tables()["lqr"], "defaults": {"name": "lqr", "voltage_limit": 24.0}}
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
