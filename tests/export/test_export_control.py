"""python-control objects against agvtrack's own responses and finite differences."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agvtrack.control.fopid import FOPIDChannel, operator_zpk
from agvtrack.control.pid import PIDChannel
from agvtrack.errors import ConfigError
from agvtrack.export import linearize, to_control
from agvtrack.fractional import discretize, oustaloup, zpk_frequency_response
from agvtrack.vehicle import Vehicle, VehicleParams

# python-control, asked for by a module of its own: without it, "control" alone would be found
# as this suite's tests/control folder (a namespace package on the path pytest builds)
pytest.importorskip("control.statesp")
control = sys.modules["control"]

DT = 0.01
W_CONT = np.logspace(-4, 4, 161)
W_DISC = np.logspace(-2, np.log10(0.95 * np.pi / DT), 120)


@pytest.mark.parametrize("refined", [False, True])
@pytest.mark.parametrize("alpha", [0.5, 0.2, -0.4, 1.7, -1.3])
def test_continuous_filters(alpha, refined):
    zpk = oustaloup(alpha, refined=refined)
    tf = to_control(zpk)
    assert isinstance(tf, control.TransferFunction) and tf.isctime()
    ref = zpk_frequency_response(zpk, W_CONT)
    np.testing.assert_allclose(tf(1j * W_CONT), ref, rtol=1e-10)


@pytest.mark.parametrize("r", [0.5, -0.3, 0.8])
@pytest.mark.parametrize("method", ["tustin", "matched"])
def test_discrete_filters(r, method):
    digital = discretize(operator_zpk(r, refined=True), DT, method=method)
    ss = to_control(digital)
    assert isinstance(ss, control.StateSpace) and ss.dt == DT
    assert ss.nstates == 2 * digital.n_sections
    # the sections' own rounding near z = 1 (poles within 1e-5 of it) limits the agreement of
    # any two evaluations to ~1e-7 at the lowest frequencies; 1e-6 leaves a margin
    z = np.exp(1j * W_DISC * DT)
    np.testing.assert_allclose(ss(z), digital.frequency_response(W_DISC), rtol=1e-6)


@pytest.mark.parametrize("realization", ["oustaloup", "refined", "gl"])
def test_fopid_channel_law(realization):
    channel = FOPIDChannel(
        kp=3.0,
        ki=2.0,
        kd=0.5,
        lam=0.8,
        mu=0.6,
        realization=realization,
        derivative_filter=0.02,
        gl_memory=0.2 if realization == "gl" else None,
    )
    ss = to_control(channel)
    z = np.exp(1j * W_DISC * DT)
    np.testing.assert_allclose(ss(z), channel.frequency_response(W_DISC), rtol=1e-6)


def test_pid_channel_law_closed_form():
    channel = PIDChannel(kp=3.0, ki=2.0, kd=0.5, derivative_filter=0.02)
    ss = to_control(channel, dt=DT)
    zinv = np.exp(-1j * W_DISC * DT)
    expected = 3.0 + 2.0 * DT / (1 - zinv) + 0.5 * (1 - zinv) / (0.02 + DT - 0.02 * zinv)
    np.testing.assert_allclose(ss(1 / zinv), expected, rtol=1e-10)


def test_fopid_with_unit_orders_equals_pid():
    fopid = FOPIDChannel(kp=3.0, ki=2.0, kd=0.5, lam=1.0, mu=1.0, derivative_filter=0.02)
    pid = PIDChannel(kp=3.0, ki=2.0, kd=0.5, derivative_filter=0.02)
    z = np.exp(1j * W_DISC * DT)
    np.testing.assert_allclose(to_control(fopid)(z), to_control(pid, dt=DT)(z), rtol=1e-12)


def finite_difference_jacobians(vehicle, x0, u0):
    n = x0.size
    a, b = np.zeros((n, n)), np.zeros((n, 2))
    for j in range(n):
        h = 1e-6 * max(1.0, abs(x0[j]))
        e = np.zeros(n)
        e[j] = h
        a[:, j] = (vehicle.derivative(x0 + e, u0) - vehicle.derivative(x0 - e, u0)) / (2 * h)
    for j in range(2):
        h = 1e-6 * max(1.0, abs(u0[j]))
        e = np.zeros(2)
        e[j] = h
        b[:, j] = (vehicle.derivative(x0, u0 + e) - vehicle.derivative(x0, u0 - e)) / (2 * h)
    return a, b


PLANTS = {
    "paper": VehicleParams(),
    "motor": VehicleParams(
        armature_inductance=0.05, rotor_inertia=1e-3, motor_friction=2e-3, gear_ratio=3.0
    ),
    "full-track": VehicleParams(track_reading="full", com_offset=-0.1),
}


@pytest.mark.parametrize("plant", list(PLANTS))
@settings(max_examples=10, deadline=None)
@given(
    v=st.floats(-1.5, 1.5),
    omega=st.floats(-1.0, 1.0),
    theta=st.floats(-np.pi, np.pi),
)
def test_linearization_matches_finite_differences(plant, v, omega, theta):
    vehicle = Vehicle(PLANTS[plant])
    lin = linearize(vehicle, v=v, omega=omega, theta=theta)
    rates = vehicle.derivative(lin.x0, lin.u0)
    np.testing.assert_allclose(rates[3:], 0.0, atol=1e-9)  # a steady operating point
    a, b = finite_difference_jacobians(vehicle, lin.x0, lin.u0)
    scale = max(1.0, np.abs(lin.A).max())
    np.testing.assert_allclose(lin.A, a, atol=1e-7 * scale)
    np.testing.assert_allclose(lin.B, b, atol=1e-7 * max(1.0, np.abs(lin.B).max()))


def test_plant_state_space_and_outputs():
    ss = to_control(Vehicle(), v=0.5, omega=0.2)
    assert isinstance(ss, control.StateSpace) and ss.isctime()
    assert ss.input_labels == ["E_R", "E_L"] and ss.nstates == 5
    loop = linearize(outputs=("theta", "v")).to_control()
    assert loop.output_labels == ["theta", "v"]
    # on a straight line the speed decouples: v/E_R = g_v/(s + d_v), with (Table 1-2 values)
    # g_v = k_m/(R_a r m) and d_v = (d11 + 2 k_m k_b/(R_a r^2))/m
    p = VehicleParams()
    g_v = p.torque_constant / (p.armature_resistance * p.wheel_radius * p.mass)
    d_v = (
        p.friction_linear
        + 2 * p.torque_constant * p.backemf_constant / (p.armature_resistance * p.wheel_radius**2)
    ) / p.mass
    s = 1j * np.array([0.1, 1.0, 10.0])
    np.testing.assert_allclose(loop[1, 0](s), g_v / (s + d_v), rtol=1e-12)


def test_refusals(monkeypatch):
    with pytest.raises(ConfigError, match="gl_memory"):
        to_control(FOPIDChannel(kp=1.0, ki=1.0, lam=0.5, realization="gl"))
    with pytest.raises(ConfigError, match="dt"):
        to_control(PIDChannel(kp=1.0))
    with pytest.raises(ConfigError, match="outputs"):
        linearize(outputs=("speed",))
    with pytest.raises(ConfigError, match="scalar parameters"):
        linearize(VehicleParams(mass=np.array([20.0, 25.0])))
    with pytest.raises(ConfigError, match="system"):
        to_control("s^0.5")
    monkeypatch.setitem(sys.modules, "control", None)
    with pytest.raises(ConfigError, match=r"agvtrack\[control\]"):
        to_control(oustaloup(0.5))
