"""Tests of agvtrack.control.pid: exact discrete sequences, anti-windup, batching, topology and
the closed loop on the paper's circle."""

from __future__ import annotations

import numpy as np
import pytest

from agvtrack.control.base import Observation
from agvtrack.control.pid import DEFAULT_GAINS, PIDChannel, PIDController, PIDGains
from agvtrack.errors import ConfigError
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle, ReferenceSample
from agvtrack.vehicle import Vehicle


def _run(channel: PIDChannel, errors: np.ndarray, dt: float) -> np.ndarray:
    """Feed a (K, B) error sequence; return the (K, B) outputs."""
    errors = np.asarray(errors, dtype=float)
    if errors.ndim == 1:
        errors = errors[:, None]
    channel.reset(errors.shape[1])
    return np.array([channel.step(e, dt) for e in errors])


# ---------------------------------------------------------------- exact discrete sequences
def test_constant_error_gives_p_plus_backward_euler_ramp():
    ch = PIDChannel(kp=2.0, ki=3.0)
    u = _run(ch, np.ones(5), dt=0.1)[:, 0]
    # u_k = kp e + ki h sum_{j<=k} e_j = 2 + 0.3 (k + 1)
    np.testing.assert_allclose(u, [2.3, 2.6, 2.9, 3.2, 3.5], rtol=0, atol=1e-13)
    np.testing.assert_allclose(ch.integral, [1.5], atol=1e-13)


def test_filtered_derivative_step_response_exact():
    kd, tau, h = 0.5, 0.2, 0.1
    ch = PIDChannel(kd=kd, derivative_filter=tau)
    u = _run(ch, [0.0, 1.0, 1.0, 1.0, 1.0], dt=h)[:, 0]
    # D_k = (tau D_{k-1} + kd (e_k - e_{k-1})) / (tau + h): kd/(tau+h), then x tau/(tau+h)
    first = kd / (tau + h)
    ratio = tau / (tau + h)
    np.testing.assert_allclose(u, [0.0, first, first * ratio, first * ratio**2, first * ratio**3])
    # unfiltered: plain backward difference, one sample wide
    u0 = _run(PIDChannel(kd=kd), [0.0, 1.0, 1.0, 3.0], dt=h)[:, 0]
    np.testing.assert_allclose(u0, [0.0, kd / h, 0.0, 2 * kd / h])


def test_filtered_derivative_matches_continuous_filter_on_a_ramp():
    # kd s/(1 + tau s) on e = t: continuous output kd (1 - exp(-t/tau)). Backward Euler gives
    # kd (1 - r^k) with r = 1/(1 + h/tau) = exp(-h/tau + h^2/(2 tau^2) - ...), so the error is
    # kd x e^-x h/(2 tau) + O(h^2) with x = t/tau, at most kd h / (2 e tau) = 1.84e-4 kd here
    kd, tau, h = 2.0, 0.1, 1e-4
    t = np.arange(0, 1.0, h)
    ch = PIDChannel(kd=kd, derivative_filter=tau)
    ch.reset(1)
    ch.step(np.array([-h]), h)  # so that the first difference is already the ramp slope
    u = np.array([ch.step(np.array([tk]), h)[0] for tk in t])
    exact = kd * (1.0 - np.exp(-(t + h) / tau))
    bound = kd * h / (2.0 * np.e * tau)
    assert 0.99 * bound < np.max(np.abs(u - exact)) < 1.01 * bound


def test_no_derivative_kick_on_first_sample():
    ch = PIDChannel(kp=0.0, kd=10.0)
    u = _run(ch, [0.7, 0.7], dt=0.01)[:, 0]
    np.testing.assert_array_equal(u, [0.0, 0.0])


# ---------------------------------------------------------------- anti-windup
def _saturation_experiment(mode: str) -> tuple[np.ndarray, np.ndarray]:
    ch = PIDChannel(kp=1.0, ki=10.0, output_limits=(-1.0, 1.0), anti_windup=mode)
    errors = np.concatenate((2.0 * np.ones(20), -0.5 * np.ones(200)))
    ch.reset(1)
    u, integ = [], []
    for e in errors:
        u.append(ch.step(np.array([e]), 0.1)[0])
        integ.append(ch.integral[0])
    return np.array(u), np.array(integ)


def test_clamp_stops_integrator_and_recovers_faster():
    u_c, i_c = _saturation_experiment("clamp")
    u_n, i_n = _saturation_experiment("none")
    u_b, i_b = _saturation_experiment("back_calculation")
    assert np.all(np.abs(u_c) <= 1.0) and np.all(np.abs(u_n) <= 1.0)
    # saturated at +1 with e = 2: clamp never integrates (the first step would already wind up)
    np.testing.assert_array_equal(i_c[:20], 0.0)
    # without protection the integrator grows by ki h e = 2 per sample
    np.testing.assert_allclose(i_n[:20], 2.0 * np.arange(1, 21))
    # after the error reverses: first sample below the upper limit
    recover = {name: int(np.argmax(u[20:] < 1.0)) for name, u in [("c", u_c), ("n", u_n)]}
    recover["b"] = int(np.argmax(u_b[20:] < 1.0))
    assert recover["c"] == 0  # -0.5 - 0.5 = -1.0 on the very first sample
    # "none": I = 40 unwinds by 0.5 per sample, u_j = -0.5 + 40 - 0.5 (j + 1) = 39 - 0.5 j,
    # first below 1 at j = 77
    assert recover["n"] == 77
    # back-calculation with the default Tt = Ti = kp/ki = 0.1 s = h corrects fully each sample:
    # I = u_sat - P = 1 - 2 while saturated, and recovery is immediate as well
    np.testing.assert_allclose(i_b[:20], -1.0, atol=1e-12)
    assert recover["b"] == 0
    assert i_b[19] < 0.1 * i_n[19]


def test_feedback_from_external_saturation():
    # no internal limits; the actuator clips. clamp: the integrator step that pushed further
    # into the limit is undone; back-calculation bleeds the integrator by h/Tt (applied - u)
    ch = PIDChannel(kp=1.0, ki=2.0, anti_windup="clamp")
    ch.reset(2)
    u = ch.step(np.array([1.0, 1.0]), 0.5)  # I = 1 each, u = 2
    np.testing.assert_allclose(u, [2.0, 2.0])
    ch.feedback(np.array([1.5, 2.0]))  # member 0 was clipped, member 1 was not
    np.testing.assert_allclose(ch.integral, [0.0, 1.0])

    bc = PIDChannel(kp=1.0, ki=2.0, anti_windup="back_calculation", tracking_time=1.0)
    bc.reset(1)
    bc.step(np.array([1.0]), 0.5)
    bc.feedback(np.array([1.5]))
    np.testing.assert_allclose(bc.integral, [1.0 + 0.5 / 1.0 * (1.5 - 2.0)])


def test_back_calculation_default_tracking_time():
    # Tt = sqrt(Ti Td), Ti = kp/ki, Td = kd/kp; never below h
    ch = PIDChannel(kp=2.0, ki=1.0, kd=0.5, anti_windup="back_calculation")
    assert ch._tracking_time(0.01) == pytest.approx(np.sqrt(2.0 * 0.25))
    assert PIDChannel(kp=2.0, ki=1.0)._tracking_time(0.01) == pytest.approx(2.0)
    assert PIDChannel(kp=2.0, ki=1e6)._tracking_time(0.01) == pytest.approx(0.01)


# ---------------------------------------------------------------- batching and validation
def test_batch_members_independent_with_per_member_gains():
    rng = np.random.default_rng(3)
    kp, ki, kd = rng.uniform(0.5, 2.0, size=(3, 4))
    errors = rng.normal(size=(50, 4))
    batched = _run(
        PIDChannel(kp, ki, kd, derivative_filter=0.05, output_limits=(-2, 2)), errors, 0.01
    )
    for b in range(4):
        single = _run(
            PIDChannel(kp[b], ki[b], kd[b], derivative_filter=0.05, output_limits=(-2, 2)),
            errors[:, b],
            0.01,
        )[:, 0]
        np.testing.assert_array_equal(batched[:, b], single)


def test_bad_configuration_raises():
    with pytest.raises(ConfigError, match="anti_windup"):
        PIDChannel(anti_windup="sometimes")
    with pytest.raises(ConfigError, match="output_limits"):
        PIDChannel(output_limits=(1.0, -1.0))
    with pytest.raises(ConfigError, match="derivative_filter"):
        PIDChannel(derivative_filter=-0.1)
    with pytest.raises(ConfigError, match="kp"):
        PIDChannel(kp=np.nan)
    with pytest.raises(ConfigError, match="pid.ki"):
        PIDChannel(ki=np.ones(3)).reset(4)
    ch = PIDChannel(kp=1.0)
    with pytest.raises(RuntimeError, match="reset"):
        ch.step(np.zeros(2), 0.01)
    ch.reset(2)
    with pytest.raises(ValueError, match=r"error: expected shape \(2,\)"):
        ch.step(np.zeros(3), 0.01)
    with pytest.raises(ConfigError, match="topology"):
        PIDController.default("crossed")
    with pytest.raises(ConfigError, match="heading"):
        PIDController(heading={"kp": 1.0, "gain": 2.0}, speed=PIDGains())


# ---------------------------------------------------------------- topology
def _observation(theta_err: np.ndarray, v_err: np.ndarray) -> Observation:
    b = theta_err.size
    ref = ReferenceSample(
        t=np.array(0.0),
        x=np.array(0.0),
        y=np.array(0.0),
        theta=np.array(0.3),
        v=np.array(0.25),
        omega=np.array(0.0),
        dv=np.array(0.0),
        domega=np.array(0.0),
    )
    state = np.zeros((b, 5))
    state[:, 2] = 0.3 - theta_err
    state[:, 3] = 0.25 - v_err
    return Observation(0.0, state, ref)


@pytest.mark.parametrize("topology", ["paper", "mixer"])
def test_topology_mixing_exact(topology):
    eh = np.array([0.1, -0.2, 0.0])
    ev = np.array([0.05, 0.0, -0.1])
    ctl = PIDController(PIDGains(kp=7.0), PIDGains(kp=40.0), topology=topology)
    ctl.reset(3)
    u = ctl.step(_observation(eh, ev))
    uh, us = 7.0 * eh, 40.0 * ev
    if topology == "paper":
        expected = np.stack((uh, us), axis=-1)
    else:
        expected = np.stack((us + uh, us - uh), axis=-1)
    np.testing.assert_allclose(u, expected, atol=1e-12)


def test_voltage_limit_feeds_back_to_both_loops():
    ctl = PIDController(PIDGains(kp=1.0, ki=100.0), PIDGains(kp=1.0, ki=100.0), voltage_limit=1.0)
    ctl.reset(1)
    obs = _observation(np.array([0.5]), np.array([0.5]))
    for _ in range(10):
        u = ctl.step(obs)
    np.testing.assert_allclose(u, [[1.0, 1.0]])
    # the first step (ki h e = 0.5 -> u = 1.0) reaches the limit exactly; later steps are
    # clamped away, so the integrators stay at 0.5 instead of 5.0
    np.testing.assert_allclose(ctl.heading.integral, [0.5])
    np.testing.assert_allclose(ctl.speed.integral, [0.5])


def test_default_accepts_partial_gain_tables():
    from agvtrack.control import make_controller
    from agvtrack.vehicle import VehicleParams

    ctl = make_controller(
        {"name": "pid", "topology": "mixer", "heading": {"kp": 100.0}}, VehicleParams()
    )
    assert isinstance(ctl, PIDController)
    base = DEFAULT_GAINS["mixer"]["heading"]
    assert ctl.heading_gains == PIDGains(100.0, base.ki, base.kd, base.derivative_filter)
    assert ctl.speed_gains == DEFAULT_GAINS["mixer"]["speed"]
    assert ctl.heading.kp == 100.0


def test_config_is_plain_data():
    cfg = PIDController.default("mixer").config()
    assert cfg["topology"] == "mixer"
    assert cfg["heading"]["kp"] == DEFAULT_GAINS["mixer"]["heading"].kp
    assert cfg["anti_windup"] == "clamp"


# ---------------------------------------------------------------- closed loop on the circle
@pytest.fixture(scope="module")
def circle_runs():
    vehicle, ref = Vehicle(), Circle()
    return {
        topology: simulate(vehicle, PIDController.default(topology), ref)
        for topology in ("paper", "mixer")
    }


def test_paper_topology_holds_heading_and_speed_but_not_position(circle_runs):
    r = circle_runs["paper"]
    m = r.metrics()
    # measured with the default gains (docs/controllers.md): heading RMSE 6.22e-3 rad, speed
    # RMSE 0.0203 m/s (dominated by the 0.25 m/s start from rest), peak 23.995 V. The
    # thresholds leave about 30 % margin for changes of the plant or simulator numerics.
    assert m["heading_rmse"][0] < 0.0081
    assert m["speed_rmse"][0] < 0.026
    assert m["heading_final"][0] < 1e-6
    assert m["speed_final"][0] < 1e-6
    assert m["peak_voltage"][0] <= 24.0
    # the structural property: no position feedback, so the start-up lag stays for good.
    # Measured: 0.1207 m at 40 s, and the same 0.1207 m over the whole last 10 s (±25 %).
    assert 0.09 < m["position_final"][0] < 0.15
    assert np.ptp(r.position_error[0, -1000:]) < 2e-3
    # the lag is the distance lost while accelerating, int (v_d - v) dt = 0.1248 m; the along-
    # track error ends at 0.1200 m (the heading transient turns a few % of it into cross-track,
    # -0.0124 m)
    lost = np.trapezoid(r.speed_error[0], r.t)
    assert abs(r.along_track[0, -1] - lost) < 0.05 * lost


def test_mixer_topology_has_the_same_structural_offset(circle_runs):
    r = circle_runs["mixer"]
    m = r.metrics()
    # measured: heading RMSE 5.92e-3 rad, speed RMSE 0.0182 m/s, final offset 0.1029 m
    # (thresholds: about 30 % margin, offset ±25 %)
    assert m["heading_rmse"][0] < 0.0077
    assert m["speed_rmse"][0] < 0.024
    assert m["heading_final"][0] < 1e-6
    assert m["speed_final"][0] < 1e-6
    assert m["peak_voltage"][0] <= 24.0
    # the decoupled loops do not remove the offset: without position feedback the distance
    # lost while accelerating (0.1032 m) stays as an along-track lag (0.1018 m at 40 s)
    assert 0.08 < m["position_final"][0] < 0.13
    lost = np.trapezoid(r.speed_error[0], r.t)
    assert abs(r.along_track[0, -1] - lost) < 0.05 * lost


@pytest.mark.parametrize("anti_windup", ["clamp", "back_calculation"])
def test_actuator_saturation_in_the_simulator_protects_the_integrators(anti_windup: str) -> None:
    """A limit set only on the simulator's actuator must give the same anti-windup as the
    controller's own limit: the simulator reports the applied voltages back."""
    kwargs = {"anti_windup": anti_windup}
    own = simulate(Vehicle(), PIDController.default("paper", voltage_limit=8.0, **kwargs), Circle())
    actuator = simulate(
        Vehicle(), PIDController.default("paper", **kwargs), Circle(), voltage_limit=8.0
    )
    assert np.abs(own.voltages).max() == pytest.approx(8.0)  # the limit is active
    np.testing.assert_allclose(actuator.state, own.state, rtol=0, atol=1e-12)
    unprotected = simulate(
        Vehicle(), PIDController.default("paper", anti_windup="none"), Circle(), voltage_limit=8.0
    )
    assert np.abs(unprotected.state - own.state).max() > 1e-3  # windup would show


@pytest.mark.parametrize("value", ["text", [1.0], None])
def test_controller_limits_of_the_wrong_type_are_config_errors(value):
    # A string once reached np.isfinite and raised a TypeError (found by the CLI fuzz test).
    from agvtrack.control.base import check_sample_time, check_voltage_limit

    if value is not None:
        with pytest.raises(ConfigError, match="controller.voltage_limit"):
            check_voltage_limit(value)
    with pytest.raises(ConfigError, match="controller.sample_time"):
        check_sample_time(value)


def test_pid_refuses_fractional_operator_options_and_fopid_gains():
    from agvtrack.control.fopid import FOPIDGains

    with pytest.raises(ConfigError) as err:
        PIDController(PIDGains(kp=1.0), PIDGains(kp=1.0), realization="gl")
    assert err.value.field == "controller.realization"
    # FOPID gains are PID gains with orders: a PID must not drop the orders silently
    with pytest.raises(ConfigError) as err:
        PIDController(FOPIDGains(kp=1.0, lam=0.5), PIDGains(kp=1.0))
    assert err.value.field == "controller.heading"
    assert PIDController(PIDGains(), PIDGains()).name == "pid"


def test_the_law_descriptor_covers_every_parameter_of_the_channel():
    """The compiled loop and the exporters read a channel only through ``law(dt)``: a new
    constructor parameter the descriptor does not carry would be ignored there silently."""
    import dataclasses
    import inspect

    from agvtrack.control.base import PIDLaw

    fields = {f.name for f in dataclasses.fields(PIDLaw)}
    parameters = set(inspect.signature(PIDChannel.__init__).parameters) - {"self"}
    assert parameters <= fields, parameters - fields
    channel = PIDChannel(
        kp=np.array([1.0, 2.0]), ki=3.0, kd=0.5, derivative_filter=0.02,
        output_limits=(-4.0, 5.0), anti_windup="back_calculation",
    )  # fmt: skip
    law = channel.law(0.01)
    with pytest.raises(dataclasses.FrozenInstanceError):
        law.kp = 0.0
    np.testing.assert_array_equal(law.kp, [1.0, 2.0])
    assert (law.ki, law.kd, law.derivative_filter) == (3.0, 0.5, 0.02)
    assert law.output_limits == (-4.0, 5.0) and law.anti_windup == "back_calculation"
    assert law.sample_time == 0.01 and law.integral_operator is law.derivative_operator is None
    # T_t = sqrt(T_i T_d) with T_i = |kp/ki|, T_d = |kd/kp|
    kp = np.array([1.0, 2.0])
    np.testing.assert_allclose(law.tracking_time, np.sqrt(kp / 3.0 * 0.5 / kp))
    assert PIDChannel(tracking_time=0.3).law(0.01).tracking_time == 0.3
