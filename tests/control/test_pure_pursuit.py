"""Tests of agvtrack.control.pure_pursuit: the steering law on geometric closed forms, the
linearised lateral dynamics on a line, the steady state on a circle, and anti-windup."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agvtrack.control import make_controller
from agvtrack.control.base import Observation
from agvtrack.control.pure_pursuit import (
    PurePursuitController,
    arc_window,
    lookahead_point,
)
from agvtrack.errors import ConfigError
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle, Lemniscate, Line
from agvtrack.vehicle import Vehicle, VehicleParams

RADIUS = 0.25 * 40 / (2 * np.pi)


def _observe(ctl, reference, t, state):
    ctl.reset(state.shape[0])
    return Observation(t, state, reference.sample(np.asarray(t)))


@pytest.mark.parametrize("with_path", [False, True], ids=["arc", "reference"])
@pytest.mark.parametrize("lookahead", [0.2, 0.7, 2.0])
def test_point_on_a_circle_ahead_gives_curvature_one_over_r(with_path, lookahead):
    # on the circle, heading along it: the look-ahead point is on the circle, and the arc
    # tangent to the heading through it is the circle itself: κ = −1/R (clockwise)
    circle = Circle(duration=80.0)
    ctl = PurePursuitController(reference=circle if with_path else None, lookahead=lookahead)
    t = np.array([0.0, 7.0, 23.0])
    ref = circle.sample(t)
    state = np.column_stack((ref.x, ref.y, ref.theta, ref.v, ref.omega))
    kappa = np.array(
        [ctl.steering(_observe(ctl, circle, tk, state[k : k + 1]))[0] for k, tk in enumerate(t)]
    )
    # the target is interpolated on a chord of the sampled circle: within its sagitta
    np.testing.assert_allclose(kappa, -1.0 / RADIUS, rtol=2e-4)


@pytest.mark.parametrize("offset", [-0.3, 0.05, 0.4])
def test_offset_from_a_straight_line_gives_two_d_over_l_squared(offset):
    # heading parallel to the line, lateral offset d: the target is (sqrt(L² − d²), −d) in the
    # robot frame, so κ = 2 sin α / L = −2 d / L²
    line = Line(duration=60.0)
    lookahead = 0.8
    ctl = PurePursuitController(reference=line, lookahead=lookahead)
    state = np.array([[1.0, offset, 0.0, 0.25, 0.0]])
    kappa = ctl.steering(_observe(ctl, line, 4.0, state))[0]
    np.testing.assert_allclose(kappa, -2 * offset / lookahead**2, rtol=1e-12)
    # with a heading error ψ on the line: target (L, 0) ahead, κ = −2 sin ψ / L
    psi = 0.3
    state = np.array([[1.0, 0.0, psi, 0.25, 0.0]])
    kappa = ctl.steering(_observe(ctl, line, 4.0, state))[0]
    np.testing.assert_allclose(kappa, -2 * np.sin(psi) / lookahead, rtol=1e-12)


def test_lookahead_point_is_on_the_path_at_distance_l():
    rng = np.random.default_rng(3)
    tau = np.linspace(-2.0, 8.0, 201)
    b = 50
    x, y, th = rng.normal(size=b), rng.normal(size=b), rng.uniform(-np.pi, np.pi, b)
    # turning radius v/|ω| > 1.6 m > L: the circle of radius L meets the path once ahead
    v, w = rng.uniform(0.5, 1.0, b), rng.uniform(-0.3, 0.3, b)
    px, py, _ = arc_window(x, y, th, v, w, tau)
    # vehicles near the path, closer than L
    vx = x + rng.uniform(-0.1, 0.1, b)
    vy = y + rng.uniform(-0.1, 0.1, b)
    lookahead = rng.uniform(0.3, 1.0, b)
    tx, ty = lookahead_point(px, py, vx, vy, lookahead)
    np.testing.assert_allclose(np.hypot(tx - vx, ty - vy), lookahead, rtol=1e-12)
    # on the polyline: the distance to the nearest segment is zero
    ax, ay = np.diff(px, axis=1), np.diff(py, axis=1)
    s = ((tx[:, None] - px[:, :-1]) * ax + (ty[:, None] - py[:, :-1]) * ay) / (ax**2 + ay**2)
    s = np.clip(s, 0, 1)
    gap = np.hypot(px[:, :-1] + s * ax - tx[:, None], py[:, :-1] + s * ay - ty[:, None])
    assert np.max(gap.min(axis=1)) < 1e-12


def test_arc_window_is_the_exact_circle():
    circle = Circle()
    tau = np.linspace(-2.0, 8.0, 11)
    ref = circle.sample(np.asarray(5.0))
    one = lambda a: np.atleast_1d(np.asarray(a, float))  # noqa: E731
    px, py, pth = arc_window(
        *(one(getattr(ref, f)) for f in ("x", "y", "theta", "v", "omega")), tau
    )
    exact = circle.sample(5.0 + tau)
    np.testing.assert_allclose(px[0], exact.x, atol=1e-13)
    np.testing.assert_allclose(py[0], exact.y, atol=1e-13)
    np.testing.assert_allclose(pth[0], exact.theta, atol=1e-13)


@pytest.mark.slow
@pytest.mark.parametrize("lookahead", [0.5, 1.0])
def test_converges_to_a_line_as_the_linearised_law_predicts(lookahead):
    # linearised kinematics along the path, lateral offset y(s): y'' = κ = −2 (y' + y / L) / L,
    # i.e. ω_n = √2/L per metre, ζ = 1/√2; from y(0) = y0, y'(0) = 0:
    # y(s) = y0 e^{−s/L} (cos(s/L) + sin(s/L)). The velocity loops add a small lag, which the
    # stiffer loops shrink (measured 1.6 % / 0.43 % of y0 at L = 0.5 m, 0.76 % / 0.21 % at 1 m).
    y0 = -0.01
    state = np.array([[0.0, y0, 0.0, 0.25, 0.0]])
    mismatch = {}
    for label, gains in {
        "default": {},
        "stiff": {"kp_speed": 40.0, "ki_speed": 400.0, "k_yaw_rate": 40.0},
    }.items():
        ctl = PurePursuitController(lookahead=lookahead, k_along=0.0, **gains)
        r = simulate(Vehicle(), ctl, Line(), initial_state=state, duration=20.0)
        s = r.state[0, :, 0]
        y = -r.cross_track[0]
        y_closed = y0 * np.exp(-s / lookahead) * (np.cos(s / lookahead) + np.sin(s / lookahead))
        mismatch[label] = np.max(np.abs(y - y_closed)) / abs(y0)
    assert mismatch["default"] < 0.025
    assert mismatch["stiff"] < 0.006
    assert mismatch["stiff"] < 0.5 * mismatch["default"]


def test_circle_steady_cross_track_error_and_transient_versus_lookahead():
    # Geometry: on a circle the arc through the vehicle tangent to its heading and through a
    # look-ahead point on the circle is the circle itself, so the circle is the steady state
    # for every L, up to the target's interpolation on a chord of the sampled path (the
    # sagitta Δs² / (8R) = 1.2e-5 m with Δs = 0.25 m/s · 0.05 s). Started on it, the vehicle
    # stays within that. From an offset a longer look-ahead converges more slowly (the lateral
    # time constant is L / v).
    sagitta = (0.25 * 0.05) ** 2 / (8 * RADIUS)
    lookahead = np.array([0.3, 0.6, 1.2])
    ctl = PurePursuitController(lookahead=lookahead)
    start = Vehicle().initial_state(v=0.25, omega=-2 * np.pi / 40, batch_shape=3)
    r = simulate(Vehicle(), ctl, Circle(duration=10.0), initial_state=start)
    assert np.max(np.abs(r.cross_track)) <= 1.05 * sagitta
    ctl = PurePursuitController(lookahead=lookahead)
    r = simulate(Vehicle(), ctl, Circle(duration=25.0), pose_offset=[[0.0, 0.05, 0.0]] * 3)
    cross = np.abs(r.cross_track)
    settle = [r.t[np.flatnonzero(cross[k] > 0.005)[-1]] for k in range(3)]
    assert settle[0] < settle[1] < settle[2] < 25.0


@pytest.mark.slow
def test_true_path_cuts_the_lemniscate_inside_the_local_arc_does_not():
    # pure pursuit on the true path aims at a chord of a curving path: on the lemniscate the
    # cross-track error is centimetres (corner cutting); the local arc carries the current
    # curvature and stays within a millimetre. Measured over the first half lap, 24 V limit:
    # 27 mm and 0.05 mm RMS.
    lem = Lemniscate(duration=30.0)
    path = simulate(Vehicle(), PurePursuitController(reference=lem), lem, voltage_limit=24.0)
    arc = simulate(Vehicle(), PurePursuitController(), lem, voltage_limit=24.0)
    assert path.metrics()["cross_track_rmse"][0] > 0.01
    assert arc.metrics()["cross_track_rmse"][0] < 0.001


@pytest.mark.parametrize("where", ["controller", "actuator"])
def test_anti_windup_keeps_the_speed_integrator_bounded(where):
    # 3 V cannot hold 0.25 m/s (that needs ~3.7 V per motor): the speed error persists and the
    # voltages stay clipped. Without anti-windup the integrator would grow by k_i h e_v every
    # sample (≈ 6.25 · 0.01 · 0.05 · 1000 ≈ 3 m/s² over 10 s); with it, it stops growing.
    limit = 3.0
    ctl = PurePursuitController(voltage_limit=limit if where == "controller" else None)
    r = simulate(
        Vehicle(),
        ctl,
        Line(),
        duration=10.0,
        voltage_limit=limit if where == "actuator" else None,
    )
    assert np.all(np.abs(r.voltages) <= limit + 1e-12)
    assert r.speed_error[0, -1] > 0.01  # still too slow: saturated throughout
    unlimited_growth = 6.25 * 0.01 * r.speed_error[0, 500:].sum()
    assert abs(ctl.integral[0]) < 0.05 * unlimited_growth


def test_per_member_lookahead_equals_separate_runs():
    offsets = np.array([[0.0, 0.1, 0.0]] * 2)
    both = simulate(
        Vehicle(),
        PurePursuitController(lookahead=np.array([0.4, 0.9])),
        Circle(),
        pose_offset=offsets,
        duration=3.0,
    )
    single = simulate(
        Vehicle(),
        PurePursuitController(lookahead=0.9),
        Circle(),
        pose_offset=offsets[1],
        duration=3.0,
    )
    np.testing.assert_allclose(both.state[1], single.state[0], rtol=0, atol=1e-12)


def test_registry_and_config():
    ctl = make_controller({"name": "pure_pursuit", "lookahead": 0.8}, VehicleParams())
    assert isinstance(ctl, PurePursuitController)
    cfg = ctl.config()
    assert cfg["lookahead"] == 0.8 and cfg["reference"] is None
    assert PurePursuitController.default().config() == PurePursuitController().config()
    cfg = PurePursuitController(reference=Circle()).config()
    assert cfg["reference"]["name"] == "circle"


@settings(max_examples=30, deadline=None)
@given(
    field=st.sampled_from(list(PurePursuitController.TUNABLE)),
    value=st.one_of(st.floats(max_value=-1e-9, allow_nan=False), st.just(float("nan"))),
)
def test_bad_gains_raise_a_config_error_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        PurePursuitController(**{field: value})


def test_bad_configuration_raises():
    with pytest.raises(ConfigError, match="lookahead"):
        PurePursuitController(lookahead=0.0)
    with pytest.raises(ConfigError, match="window"):
        PurePursuitController(window=(0.5, 2.0))
    with pytest.raises(ConfigError, match="window_points"):
        PurePursuitController(window_points=2)
    with pytest.raises(ConfigError, match="reference"):
        PurePursuitController(reference="circle")
    with pytest.raises(ConfigError, match="kp_speed"):
        PurePursuitController(kp_speed=np.ones(3)).reset(2)
    with pytest.raises(RuntimeError, match="reset"):
        PurePursuitController().step(Observation(0.0, np.zeros((1, 5)), Circle().sample(0.0)))


def test_reference_table_builds_the_path():
    ctl = make_controller(
        {"name": "pure_pursuit", "reference": {"name": "circle", "clockwise": False}},
        VehicleParams(),
    )
    assert isinstance(ctl.reference, Circle) and not ctl.reference.clockwise
    with pytest.raises(ConfigError, match="reference.name"):
        PurePursuitController(reference={"speed": 0.3})
    with pytest.raises(ConfigError, match="reference.speed"):
        PurePursuitController(reference={"name": "circle", "speed": -1.0})
