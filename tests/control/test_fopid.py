"""The fractional-order PID channel and controller."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agvtrack.control.base import Observation
from agvtrack.control.fopid import (
    DEFAULT_FOPID_GAINS,
    FOPIDChannel,
    FOPIDController,
    FOPIDGains,
    operator_zpk,
)
from agvtrack.control.pid import PIDChannel, PIDController, PIDGains
from agvtrack.errors import ConfigError
from agvtrack.fractional import (
    approximation_error,
    fopid_frequency_response,
    fractional_power_response,
    gl_derivative,
    zpk_frequency_response,
)
from agvtrack.trajectory import Circle

REALIZATIONS = ["oustaloup", "refined", "gl"]
DT = 0.01


def run(channel, errors, feedback_clip=None):
    """Drive a channel with errors of shape (T, B); optional actuator clipping fed back."""
    channel.reset(errors.shape[1])
    out = []
    for k, e in enumerate(errors):
        u = channel.step(e, DT)
        if feedback_clip is not None and k % 3 == 0:
            channel.feedback(np.clip(u, -feedback_clip, feedback_clip))
        out.append(u)
    return np.array(out)


@pytest.mark.parametrize("realization", REALIZATIONS)
@pytest.mark.parametrize(
    ("anti_windup", "limits"),
    [("clamp", None), ("clamp", (-1.5, 1.5)), ("back_calculation", (-1.0, 1.0)), ("none", None)],
)
def test_integer_orders_equal_integer_pid(realization, anti_windup, limits):
    rng = np.random.default_rng(0)
    errors = rng.standard_normal((400, 6))
    gains = dict(kp=np.linspace(1, 3, 6), ki=2.5, kd=0.4, derivative_filter=0.05)
    common = dict(output_limits=limits, anti_windup=anti_windup)
    pid = run(PIDChannel(**gains, **common), errors, feedback_clip=0.8)
    fopid = run(
        FOPIDChannel(**gains, lam=1.0, mu=1.0, realization=realization, **common),
        errors,
        feedback_clip=0.8,
    )
    np.testing.assert_allclose(fopid, pid, rtol=1e-15, atol=1e-15)


@pytest.mark.parametrize("realization", REALIZATIONS)
def test_lambda_one_without_derivative_is_integer_pi(realization):
    rng = np.random.default_rng(1)
    errors = rng.standard_normal((300, 4))
    pi = run(PIDChannel(kp=1.7, ki=0.9), errors)
    fopi = run(
        FOPIDChannel(kp=1.7, ki=0.9, kd=0.0, lam=1.0, mu=0.6, realization=realization), errors
    )
    np.testing.assert_allclose(fopi, pi, rtol=1e-15, atol=1e-15)


@pytest.mark.parametrize(
    ("realization", "gl_memory"),
    [("oustaloup", None), ("refined", None), ("gl", None), ("gl", 1.0)],
)
def test_integral_of_constant_error_ramps_without_bound(realization, gl_memory):
    """I^λ of a constant must keep growing (here λ = 0.5 over 0..150 s)."""
    lam = 0.5
    n = 15000
    channel = FOPIDChannel(ki=1.0, lam=lam, realization=realization, gl_memory=gl_memory)
    u = run(channel, np.ones((n, 1)))[:, 0]
    t = np.arange(1, n + 1) * DT
    assert np.all(np.diff(u) > 0)
    exact = t**lam / math.gamma(1 + lam)
    late_exact = exact[-1] - exact[n // 2]
    late = u[-1] - u[n // 2]
    assert late > 0.9 * late_exact
    # contrast: a short-memory GL integral of order λ applied directly levels off (this is what
    # the (1/s) s^(1-λ) split avoids)
    x = np.ones(n)
    w = np.ones(n)
    w[100:] = 0.0  # 1 s memory
    from agvtrack.fractional import gl_weights

    short = np.convolve(x, gl_weights(-lam, n) * w * DT**lam)[:n]
    assert short[-1] - short[n // 2] < 1e-12


def test_gl_full_memory_integral_is_exact_gl_integral():
    # (1/h)(1 - z^-1)^-1 composed with ((1 - z^-1)/h)^(1-λ) is exactly ((1 - z^-1)/h)^-λ
    rng = np.random.default_rng(2)
    errors = rng.standard_normal((500, 3))
    lam = np.array([0.3, 0.7, 1.4])
    u = run(FOPIDChannel(ki=2.0, lam=lam, realization="gl"), errors)
    for i in range(3):
        expected = 2.0 * gl_derivative(errors[:, i], -lam[i], DT)
        np.testing.assert_allclose(u[:, i], expected, rtol=1e-10, atol=1e-10)


def test_gl_derivative_path_is_gl_derivative():
    rng = np.random.default_rng(3)
    errors = rng.standard_normal((400, 2))
    mu = 0.6
    u = run(FOPIDChannel(kd=1.5, mu=mu, realization="gl"), errors)
    expected = 1.5 * gl_derivative(errors.T, mu, DT).T
    # first sample: no derivative kick (as the integer PID); afterwards exactly GL of order μ
    np.testing.assert_array_equal(u[0], 0.0)
    np.testing.assert_allclose(u[1:], expected[1:], rtol=1e-9, atol=1e-9)


def test_per_member_orders_equal_separate_channels():
    rng = np.random.default_rng(4)
    errors = rng.standard_normal((200, 3))
    lam = np.array([0.6, 1.0, 0.6])
    mu = np.array([0.4, 1.0, 1.3])
    batch = run(FOPIDChannel(kp=1.0, ki=0.5, kd=0.2, lam=lam, mu=mu), errors)
    for i in range(3):
        single = run(FOPIDChannel(kp=1.0, ki=0.5, kd=0.2, lam=lam[i], mu=mu[i]), errors[:, [i]])
        np.testing.assert_allclose(batch[:, i], single[:, 0], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("realization", ["oustaloup", "refined"])
def test_realised_frequency_response_close_to_ideal_in_band(realization):
    kp, ki, kd, lam, mu = 1.0, 1.0, 1.0, 0.5, 0.5
    ch = FOPIDChannel(kp, ki, kd, lam, mu, realization=realization)
    w = np.logspace(-1, 1, 60)
    mag, ph = approximation_error(
        ch.frequency_response(w), fopid_frequency_response(kp, ki, kd, lam, mu, w)
    )
    # Oustaloup in-band error (2.75 deg, 0.024 dB) plus the sampling delay of the backward
    # Euler integer parts at 10 ms (~ w h / 2 rad, 0.3 deg at 1 rad/s, 3 deg at 10 rad/s)
    assert np.max(np.abs(mag)) < 0.6 and np.max(np.abs(ph)) < 6.0


def test_frequency_response_matches_impulse_response():
    # a band from 0.2 rad/s: the impulse response has decayed (e^-20) within the 100 s used
    ch = FOPIDChannel(
        kp=0.5, kd=0.8, mu=0.7, derivative_filter=0.05, realization="oustaloup", wb=0.2, wh=200.0
    )
    n = 10000
    impulse = np.zeros((n, 1))
    impulse[0] = 1.0
    ch.reset(1)
    ch._first = False  # measure the linear law itself (no first-sample derivative convention)
    h = np.array([ch.step(e, DT)[0] for e in impulse])
    w = np.array([0.3, 2.0, 20.0])
    dtft = np.array([np.sum(h * np.exp(-1j * wk * DT * np.arange(n))) for wk in w])
    np.testing.assert_allclose(ch.frequency_response(w), dtft, rtol=1e-7)


def test_operator_zpk_reciprocal_and_refined_gain():
    w = np.logspace(-2, 2, 200)
    for r in (0.4, -0.4):
        for refined in (False, True):
            mag, ph = approximation_error(
                zpk_frequency_response(operator_zpk(r, refined=refined), w),
                fractional_power_response(r, w),
            )
            assert np.max(np.abs(mag)) < 0.03 and np.max(np.abs(ph)) < 2.8
    z, p, _ = operator_zpk(0.4, refined=True)
    assert not np.any(z == 0) and np.all(np.real(p) < 0)
    assert operator_zpk(0.0) is None


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"lam": 0.0}, "fopid.lam"),
        ({"lam": 2.5}, "fopid.lam"),
        ({"mu": float("nan")}, "fopid.mu"),
        ({"kp": float("inf")}, "fopid.kp"),
        ({"realization": "cfe"}, "fopid.realization"),
        ({"wb": 10.0, "wh": 1.0}, "fopid.wb"),
        ({"n": 0}, "fopid.n"),
        ({"gl_memory": -1.0}, "fopid.gl_memory"),
        ({"derivative_filter": -0.1}, "fopid.derivative_filter"),
        ({"output_limits": (1.0, -1.0)}, "fopid.output_limits"),
        ({"anti_windup": "reset"}, "fopid.anti_windup"),
        ({"discretization": "zoh"}, "fopid.discretization"),
    ],
)
def test_bad_configuration_is_rejected(kwargs, field):
    with pytest.raises(ConfigError) as info:
        FOPIDChannel(**kwargs)
    assert info.value.field == field
    assert str(info.value).startswith(f"{field}: got")


def test_sample_time_mismatch_is_an_error():
    ch = FOPIDChannel(ki=1.0, lam=0.5, sample_time=0.01)
    ch.reset(1)
    with pytest.raises(ValueError, match="sample_time"):
        ch.step(np.ones(1), 0.02)
    lazy = FOPIDChannel(ki=1.0, lam=0.5, sample_time=None)
    lazy.reset(1)
    lazy.step(np.ones(1), 0.02)
    assert lazy.sample_time == 0.02


def _observation(t, state):
    return Observation(t=t, state=state, reference=Circle().sample(np.asarray(t)))


def test_controller_with_integer_orders_equals_pid_controller():
    rng = np.random.default_rng(5)
    gains = dict(kp=20.0, ki=5.0, kd=0.5, derivative_filter=0.02)
    pid = PIDController(PIDGains(**gains), PIDGains(**gains), topology="mixer", voltage_limit=6.0)
    fo = FOPIDController(
        FOPIDGains(**gains, lam=1.0, mu=1.0),
        FOPIDGains(**gains, lam=1.0, mu=1.0),
        topology="mixer",
        voltage_limit=6.0,
    )
    pid.reset(4)
    fo.reset(4)
    for k in range(200):
        state = rng.standard_normal((4, 5)) * 0.3
        obs = _observation(k * 0.01, state)
        np.testing.assert_allclose(fo.step(obs), pid.step(obs), rtol=1e-15, atol=1e-15)


def test_controller_paper_topology_routes_loops():
    fo = FOPIDController(
        {"kp": 2.0, "ki": 0.0, "kd": 0.0}, {"kp": 3.0, "ki": 0.0, "kd": 0.0}, topology="paper"
    )
    fo.reset(1)
    state = np.array([[0.0, 0.0, 0.1, 0.05, 0.0]])
    obs = _observation(0.0, state)
    ref = obs.reference
    volts = fo.step(obs)
    e_theta = math.atan2(math.sin(float(ref.theta) - 0.1), math.cos(float(ref.theta) - 0.1))
    np.testing.assert_allclose(volts[0], [2.0 * e_theta, 3.0 * (float(ref.v) - 0.05)], rtol=1e-14)
    with pytest.raises(ConfigError) as info:
        FOPIDController({"kp": 1.0, "gain": 2.0}, {"kp": 1.0})
    assert info.value.field == "controller.heading"


def test_default_controller_uses_the_tuned_default_gains():
    ctrl = FOPIDController.default("paper")
    assert ctrl.heading_gains == DEFAULT_FOPID_GAINS["paper"]["heading"]
    assert ctrl.config()["heading"]["lam"] == DEFAULT_FOPID_GAINS["paper"]["heading"].lam


def test_a_partial_gain_table_overrides_only_the_gains_it_names():
    ctrl = FOPIDController.default("paper", heading={"lam": 0.9})
    base = DEFAULT_FOPID_GAINS["paper"]["heading"]
    assert ctrl.heading_gains.lam == 0.9
    assert ctrl.heading_gains.kp == base.kp and ctrl.heading_gains.mu == base.mu
    assert ctrl.speed_gains == DEFAULT_FOPID_GAINS["paper"]["speed"]
    with pytest.raises(ConfigError, match=r"controller.heading: got \['lambda'\]; expected keys"):
        FOPIDController.default("paper", heading={"lambda": 0.9})


@pytest.mark.parametrize(
    ("options", "allowed"),
    [
        ({"n": 1000}, "[1, 50]"),  # once a raw ValueError from the filter
        ({"n": 50, "wb": 1e-8, "wh": 1e8}, "a lower order"),  # gain overflow in this band
    ],
)
def test_an_oustaloup_order_the_filter_cannot_hold_is_a_config_error(options, allowed):
    with pytest.raises(ConfigError) as info:
        FOPIDChannel(kp=1.0, ki=1.0, kd=1.0, lam=0.9, mu=0.7, **options)
    assert info.value.field == "fopid.n" and allowed in info.value.allowed


def test_the_largest_allowed_order_runs_finite_in_the_default_band():
    channel = FOPIDChannel(kp=1.0, ki=1.0, kd=1.0, lam=0.9, mu=0.7, n=50)
    channel.reset(1)
    outputs = [channel.step(np.array([1.0]), 0.01)[0] for _ in range(50)]
    assert np.all(np.isfinite(outputs))


@pytest.mark.parametrize("order", [-0.5, 0.0, 2.0, float("nan")])
def test_an_order_outside_zero_two_names_the_order_rule(order):
    with pytest.raises(ConfigError) as info:
        FOPIDChannel(kp=1.0, lam=order)
    assert "0 < order < 2" in info.value.allowed


@pytest.mark.parametrize("realization", REALIZATIONS)
def test_terms_recombine_to_the_unsaturated_step(realization):
    # terms() and step() share the derivative filter and integrator: without saturation,
    # kp e + ki I + kd D from terms() must be what step() returns on a twin channel
    gains = dict(kp=1.3, ki=0.7, kd=0.4, lam=0.8, mu=0.6, derivative_filter=0.02)
    stepped = FOPIDChannel(**gains, realization=realization)
    split = FOPIDChannel(**gains, realization=realization)
    errors = np.sin(np.linspace(0.0, 6.0, 300))[:, None] * np.array([[1.0, -0.5]])
    stepped.reset(2)
    split.reset(2)
    for e in errors:
        u = stepped.step(e, DT)
        te, ti, td = split.terms(e, DT)
        np.testing.assert_allclose(u, 1.3 * te + 0.7 * ti + 0.4 * td, rtol=1e-12, atol=1e-12)


def test_channel_config_lists_per_member_gains_and_the_realisation():
    cfg = FOPIDChannel(kp=np.array([1.0, 2.0]), lam=0.5, realization="gl", gl_memory=0.5).config()
    assert cfg["type"] == "FOPIDChannel"
    assert cfg["kp"] == [1.0, 2.0] and cfg["lam"] == 0.5 and cfg["mu"] == 1.0
    assert cfg["realization"] == "gl" and cfg["gl_memory"] == 0.5
    assert cfg["anti_windup"] == "clamp" and cfg["output_limits"] is None
    assert PIDChannel(kd=np.array([0.1, 0.2])).config()["type"] == "PIDChannel"


def test_configuration_table_sets_the_operator_realisation_of_both_loops():
    from agvtrack.control import make_controller
    from agvtrack.vehicle import VehicleParams

    options = {"realization": "gl", "gl_memory": 2.0, "gl_order": 2, "wb": 1e-2, "n": 3}
    ctrl = make_controller({"name": "fopid", "topology": "mixer", **options}, VehicleParams())
    for channel in (ctrl.heading, ctrl.speed):
        assert {key: getattr(channel, key) for key in options} == options
        assert (channel.wh, channel.discretization, channel.prewarp) == (1e3, "tustin", None)
    assert ctrl.config()["realization"] == "gl"
    with pytest.raises(ConfigError) as info:
        make_controller({"name": "fopid", "gl_depth": 2}, VehicleParams())
    assert info.value.field == "controller.gl_depth"
    with pytest.raises(ConfigError) as info:
        make_controller({"name": "fopid", "realization": "tustin"}, VehicleParams())
    assert info.value.field == "fopid.realization"


def test_the_law_descriptor_covers_every_parameter_of_the_fractional_channel():
    """Every constructor parameter is a field of ``law(dt)`` or realised in its operators
    (``operator_parameters``); a new one in neither fails here rather than being ignored by
    the compiled loop."""
    import dataclasses
    import inspect

    from agvtrack.control.base import PIDLaw

    fields = {f.name for f in dataclasses.fields(PIDLaw)}
    parameters = set(inspect.signature(FOPIDChannel.__init__).parameters) - {"self"}
    assert parameters <= fields | set(FOPIDChannel.operator_parameters)
    assert not set(FOPIDChannel.operator_parameters) & (fields - {"sample_time"})
    channel = FOPIDChannel(kp=2.0, ki=1.0, lam=0.9, mu=1.0, realization="gl", sample_time=0.01)
    law = channel.law(0.01)
    assert law.integral_operator is not None  # s^0.1 in front of the integrator
    assert law.derivative_operator is None  # μ = 1: the identity
    with pytest.raises(ConfigError, match="fopid.sample_time"):
        channel.law(0.02)
    with pytest.raises(ConfigError, match="fopid.sample_time"):
        FOPIDChannel(sample_time=None).law(0.01)
