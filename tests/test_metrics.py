"""Tests of agvtrack.metrics: closed-form integrals, wrapping, frames and shape checks."""

from __future__ import annotations

import numpy as np
import pytest

from agvtrack import metrics as m


def _grid(t_end: float, n: int) -> np.ndarray:
    return np.linspace(0.0, t_end, n)


# ---------------------------------------------------------------- integrals, closed form
def test_constant_error_textbook_values():
    t = _grid(40.0, 4001)
    e = np.ones((2, 3, t.size))
    np.testing.assert_allclose(m.iae(e, t), 40.0, rtol=1e-13)
    np.testing.assert_allclose(m.ise(e, t), 40.0, rtol=1e-13)
    np.testing.assert_allclose(m.itae(e, t), 800.0, rtol=1e-13)
    np.testing.assert_allclose(m.itse(e, t), 800.0, rtol=1e-13)
    np.testing.assert_allclose(m.rmse(e, t), 1.0, rtol=1e-13)
    assert m.iae(e, t).shape == (2, 3)
    # the sign of the error does not matter for absolute or squared criteria
    np.testing.assert_allclose(m.itae(-e, t), 800.0, rtol=1e-13)


def test_ramp_trapezoid_exact_error_terms():
    # e = t on [0, 2]: the trapezoid rule is exact for linear integrands and its error is known
    # in closed form for polynomials (Euler-Maclaurin): h^2/12 (f'(b) - f'(a)).
    n = 201
    t = _grid(2.0, n)
    h = t[1] - t[0]
    e = t.copy()
    np.testing.assert_allclose(m.iae(e, t), 2.0, rtol=1e-13)
    np.testing.assert_allclose(m.ise(e, t), 8.0 / 3.0 + h**2 / 3.0, rtol=1e-13)  # f = t^2
    np.testing.assert_allclose(m.itae(e, t), 8.0 / 3.0 + h**2 / 3.0, rtol=1e-13)
    np.testing.assert_allclose(m.itse(e, t), 4.0 + h**2, rtol=1e-13)  # f = t^3
    np.testing.assert_allclose(m.rmse(e, t), np.sqrt((8.0 / 3.0 + h**2 / 3.0) / 2.0), rtol=1e-13)
    assert m.max_abs(-e, t) == pytest.approx(2.0)
    assert m.final_abs(-e, t) == pytest.approx(2.0)


def test_sine_over_one_period():
    n = 2001  # grid contains pi exactly (index 1000)
    t = _grid(2.0 * np.pi, n)
    h = t[1] - t[0]
    e = np.sin(t)
    # sin^2 is smooth and periodic: trapezoid is exact to rounding
    np.testing.assert_allclose(m.ise(e, t), np.pi, rtol=1e-12)
    np.testing.assert_allclose(m.rmse(e, t), 1.0 / np.sqrt(2.0), rtol=1e-12)
    # |sin| has kinks at 0, pi, 2 pi: two halves, each with error h^2/12 (f'(b) - f'(a)) = -h^2/6
    assert abs(m.iae(e, t) - (4.0 - h**2 / 3.0)) < h**4
    # ITAE: int_0^{2pi} t |sin t| dt = 4 pi (pi from the first half, 3 pi from the second);
    # trapezoid error h^2/12 * sum of f'(b) - f'(a) over the halves = h^2/12 (-pi - 3 pi)
    assert abs(m.itae(e, t) - (4.0 * np.pi - np.pi * h**2 / 3.0)) < 10 * h**4


def test_time_weighting_uses_absolute_time():
    t = np.linspace(10.0, 20.0, 1001)
    e = np.ones(t.size)
    np.testing.assert_allclose(m.itae(e, t), (20.0**2 - 10.0**2) / 2.0, rtol=1e-13)
    np.testing.assert_allclose(m.rmse(e, t), 1.0, rtol=1e-13)


# ---------------------------------------------------------------- settling time
def test_settling_time_of_decaying_exponentials():
    t = _grid(10.0, 10001)
    tau = np.array([0.5, 1.0, 2.0])[:, None]
    band = 0.05
    e = np.exp(-t / tau) * np.array([1.0, -1.0, 1.0])[:, None]
    expected = tau[:, 0] * np.log(1.0 / band)
    # linear interpolation between samples 1 ms apart: error O(h^2 / tau) < 1e-6 s
    np.testing.assert_allclose(m.settling_time(e, t, band), expected, atol=1e-6)
    # a coarser grid still interpolates (not just picks a sample): linear interpolation of
    # exp(-t/tau) misplaces the crossing by at most h^2/8 |f''/f'| = h^2 / (8 tau) = 6.25e-4 s
    tc = _grid(10.0, 101)
    ec = np.exp(-tc / 2.0)
    assert abs(m.settling_time(ec, tc, band) - 2.0 * np.log(20.0)) < 0.1**2 / (8 * 2.0)


def test_settling_time_edge_cases():
    t = _grid(5.0, 51)
    inside = 0.01 * np.ones(t.size)
    assert m.settling_time(inside, t, 0.02) == 0.0
    outside = np.ones(t.size)
    assert m.settling_time(outside, t, 0.02) == np.inf
    assert m.settling_time(outside, t, 0.02, unsettled=-1.0) == -1.0
    # leaves the band once in the middle: the crossing back in is the settling time
    blip = np.zeros(t.size)
    blip[20] = 1.0  # t = 2.0 s; back to 0 at t = 2.1 s; crosses 0.5 at 2.05 s
    assert m.settling_time(blip, t, 0.5) == pytest.approx(2.05, abs=1e-12)
    with pytest.raises(ValueError, match="band"):
        m.settling_time(blip, t, 0.0)


# ---------------------------------------------------------------- late window, recovery
def test_late_rmse_of_a_step_a_ramp_and_a_batch():
    t = _grid(20.0, 2001)  # h = 0.01 s, 10 s is sample 1000
    h = t[1] - t[0]
    # a start transient that is over at 10 s counts for rmse but not for the late window
    step = np.where(t < 10.0, 1.0, 0.0)
    assert m.rmse(step, t) > 0.5
    assert m.late_rmse(step, t) == 0.0
    # e = t on [10, 20]: the trapezoid's ISE is 7000/3 + h^2/12 (f'(20) - f'(10)), f = t^2
    ramp_ise = 7000.0 / 3.0 + h**2 * 20.0 / 12.0
    np.testing.assert_allclose(m.late_rmse(t, t), np.sqrt(ramp_ise / 10.0), rtol=1e-13)
    # the window starts at the first sample at or after start (no interpolation)
    np.testing.assert_allclose(m.late_rmse(t, t, 10.005), m.rmse(t[1001:], t[1001:]), rtol=1e-15)
    # batch axes lead, time last; the RMS scales with the signal
    scale = np.array([[1.0, 2.0, 3.0], [-1.0, 0.5, 0.0]])
    batch = scale[..., None] * np.where(t >= 10.0, 1.0, 7.0)
    out = m.late_rmse(batch, t, start=10.0)
    assert out.shape == (2, 3)
    np.testing.assert_allclose(out, np.abs(scale), rtol=1e-13)


def test_late_rmse_needs_two_samples_in_its_window():
    t = _grid(5.0, 51)
    assert m.late_rmse(np.ones(t.size), t, start=4.9) == pytest.approx(1.0)
    for start in (5.0, 6.0, np.nan):
        with pytest.raises(ValueError, match="start"):
            m.late_rmse(np.ones(t.size), t, start=start)


def test_recovery_time_of_an_exponential_decay_a_step_and_a_batch():
    t = _grid(10.0, 10001)
    tau = np.array([0.5, 1.0, 2.0])[:, None]
    start_offset = np.array([0.3, -0.1, 0.05])[:, None]  # m
    e = start_offset * np.exp(-t / tau)
    # |e| = 0.02 m at t = tau ln(|e0| / 0.02); interpolation error O(h^2 / tau) < 1e-6 s
    expected = tau[:, 0] * np.log(np.abs(start_offset[:, 0]) / m.RECOVERY_THRESHOLD)
    np.testing.assert_allclose(m.recovery_time(e, t), expected, atol=1e-6)
    # another threshold, in the units of e
    np.testing.assert_allclose(
        m.recovery_time(e, t, threshold=0.01),
        tau[:, 0] * np.log(np.abs(start_offset[:, 0]) / 0.01),
        atol=1e-6,
    )
    # a step down from 5 cm to 0 between samples k and k+1: crossing at 0.6 of the step
    tc = _grid(5.0, 51)
    step = np.where(tc < 1.95, 0.05, 0.0)  # last sample outside: t = 1.9 s
    assert m.recovery_time(step, tc) == pytest.approx(1.9 + 0.6 * 0.1, abs=1e-12)
    # never outside the band: recovered from the start
    assert m.recovery_time(np.full(tc.size, 0.01), tc) == 0.0


def test_a_run_that_never_recovers_gets_the_end_of_the_run():
    t = _grid(20.0, 201)
    # crosses into the band at 8 s, out again at 12 s (|0.1 - 0.01 t| > 0.02) and never back
    ramp = 0.1 - 0.01 * t
    assert m.recovery_time(ramp, t) == 20.0
    # finite, so the statistics over seeds take it as it is; t[0] = 2 s shifts the end too
    assert m.recovery_time(np.ones(t.size), t + 2.0) == 22.0
    # a run that recovers at the very end ranks just before it
    late = np.where(t < 19.95, 1.0, 0.0)
    assert m.recovery_time(late, t) == pytest.approx(19.9 + 0.098, abs=1e-12)
    with pytest.raises(ValueError, match="band"):
        m.recovery_time(ramp, t, threshold=-0.02)


def test_voltage_tv_per_second_is_the_total_variation_over_the_run_length():
    t = _grid(4.0, 401)
    # a ramp a t on both motors varies by a * 4 s on each: 2 a V/s together
    u = np.stack((0.5 * t, -0.5 * t), axis=-1)[None]
    np.testing.assert_allclose(m.voltage_tv_per_second(u, t), [1.0], rtol=1e-12)
    # a ±1 V square wave on one motor switching every sample: 2 V per sample step
    square = np.zeros((2, t.size, 2))
    square[1, :, 0] = np.where(np.arange(t.size) % 2, 1.0, -1.0)
    expected = [0.0, 2.0 * (t.size - 1) / 4.0]
    np.testing.assert_allclose(m.voltage_tv_per_second(square, t), expected, rtol=1e-12)
    np.testing.assert_array_equal(m.voltage_tv_per_second(square, t), m.smoothness(square, t) / 4.0)


def test_compute_per_second_counts_the_controllers_own_rate():
    # 4000 us per step at 20 Hz against 50 us per step at 100 Hz: 80 000 against 5000 us/s
    out = m.compute_per_second(np.array([4000.0, 50.0]), np.array([0.05, 0.01]))
    np.testing.assert_allclose(out, [80_000.0, 5000.0], rtol=1e-12)
    # a batch of per-step costs with one sample time
    np.testing.assert_allclose(m.compute_per_second(np.ones((2, 3)), 0.01), 100.0 * np.ones((2, 3)))
    for step, period, field in ((1.0, 0.0, "sample_time"), (-1.0, 0.01, "compute_per_step")):
        with pytest.raises(ValueError, match=field):
            m.compute_per_second(step, period)


# ---------------------------------------------------------------- error signals
def test_heading_error_no_jump_across_minus_pi():
    # the paper's reference heading theta_d = -2 pi t / 40 passes -pi at t = 20 s; a measured
    # heading is wrapped to (-pi, pi], so it jumps by 2 pi there. The error must not.
    t = np.linspace(19.0, 21.0, 2001)
    theta_d = -2.0 * np.pi * t / 40.0
    theta = np.arctan2(np.sin(theta_d + 0.003), np.cos(theta_d + 0.003))
    assert np.max(np.abs(np.diff(theta))) > 6.0  # the measurement does jump
    e = m.heading_error(theta_d, theta)
    np.testing.assert_allclose(e, -0.003, atol=1e-12)
    assert m.heading_error(-np.pi - 0.01, np.pi - 0.005) == pytest.approx(-0.005, abs=1e-12)
    # range is (-pi, pi]
    big = m.heading_error(np.linspace(-20, 20, 1001), 0.0)
    assert np.all(np.abs(big) <= np.pi)


def test_speed_and_position_error():
    assert m.speed_error(0.25, np.array([0.2, 0.3])) == pytest.approx([0.05, -0.05])
    d = m.position_error(1.0, 2.0, np.array([[4.0], [1.0]]), np.array([6.0, 2.0]))
    np.testing.assert_allclose(d, [[5.0, 3.0], [np.hypot(0.0, 4.0), 0.0]])


def test_robot_frame_errors_known_case():
    # robot at the origin heading +y, reference 1 m ahead of it on the +y axis and 2 m to its
    # right (+x): along-track +1, cross-track -2 (reference to the right is negative).
    e1, e2, e3 = m.robot_frame_errors(2.0, 1.0, np.pi / 2 + 0.1, 0.0, 0.0, np.pi / 2)
    assert e1 == pytest.approx(1.0)
    assert e2 == pytest.approx(-2.0)
    assert e3 == pytest.approx(0.1)


def test_robot_frame_errors_rigid_motion_invariance():
    rng = np.random.default_rng(1)
    n = 200
    xr, yr, xa, ya = rng.normal(size=(4, n))
    thr, tha = rng.uniform(-10, 10, size=(2, n))
    e = m.robot_frame_errors(xr, yr, thr, xa, ya, tha)
    # rotate the whole scene by phi about the origin and translate it: errors unchanged
    phi, tx, ty = 1.234, -3.0, 5.0
    c, s = np.cos(phi), np.sin(phi)

    def move(x, y):
        return c * x - s * y + tx, s * x + c * y + ty

    xr2, yr2 = move(xr, yr)
    xa2, ya2 = move(xa, ya)
    e_moved = m.robot_frame_errors(xr2, yr2, thr + phi, xa2, ya2, tha + phi)
    for a, b in zip(e, e_moved, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12)
    # the frame change is a rotation: it preserves the distance
    np.testing.assert_allclose(np.hypot(e[0], e[1]), m.position_error(xr, yr, xa, ya), rtol=1e-12)
    # a 2 pi offset in either heading changes nothing
    e_2pi = m.robot_frame_errors(xr, yr, thr + 2 * np.pi, xa, ya, tha - 4 * np.pi)
    for a, b in zip(e, e_2pi, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12)


def test_circle_path_error_signed():
    centre = (0.0, -1.5)
    ang = np.linspace(0, 2 * np.pi, 7)
    r = np.array([1.6, 1.5, 1.0])[:, None]
    x = r * np.cos(ang)
    y = -1.5 + r * np.sin(ang)
    d = m.circle_path_error(x, y, centre, 1.5)
    np.testing.assert_allclose(d, np.broadcast_to(r - 1.5, d.shape), atol=1e-12)
    with pytest.raises(ValueError, match="radius"):
        m.circle_path_error(x, y, centre, -1.0)
    with pytest.raises(ValueError, match="centre"):
        m.circle_path_error(x, y, (0.0, 1.0, 2.0), 1.0)


# ---------------------------------------------------------------- actuator metrics
def test_voltage_metrics():
    t = _grid(10.0, 11)
    u = np.zeros((2, t.size, 2))
    u[0, :, 0] = 3.0
    u[0, :, 1] = -4.0
    u[1, :, 0] = np.arange(t.size) % 2  # 0 1 0 1 ... : 10 unit steps
    i = 0.5 * np.ones_like(u)
    np.testing.assert_allclose(m.control_energy(u, t), [250.0, 5.0])
    # member 0: (3 * 0.5 - 4 * 0.5) * 10 s = -5 J (left motor regenerates)
    np.testing.assert_allclose(m.electrical_energy(u, i, t), [-5.0, 2.5])
    np.testing.assert_allclose(m.peak_voltage(u, t), [4.0, 1.0])
    np.testing.assert_allclose(m.smoothness(u, t), [0.0, 10.0])


# ---------------------------------------------------------------- summary
def test_tracking_summary_matches_individual_metrics():
    rng = np.random.default_rng(0)
    t = _grid(4.0, 401)
    b = 3
    h, s, p, c = (0.1 * rng.normal(size=(b, t.size)) for _ in range(4))
    u = rng.normal(size=(b, t.size, 2))
    i = rng.normal(size=(b, t.size, 2))
    out = m.tracking_summary(t, h, s, np.abs(p), c, u, i)
    assert tuple(out) == m.SUMMARY_KEYS
    for key, value in out.items():
        assert value.shape == (b,), key
    np.testing.assert_array_equal(out["heading_itae"], m.itae(h, t))
    np.testing.assert_array_equal(out["speed_rmse"], m.rmse(s, t))
    np.testing.assert_array_equal(out["cross_track_rmse"], m.rmse(c, t))
    np.testing.assert_array_equal(out["heading_settling"], m.settling_time(h, t, 0.02))
    np.testing.assert_array_equal(out["speed_settling"], m.settling_time(s, t, 0.01))
    np.testing.assert_array_equal(out["electrical_energy"], m.electrical_energy(u, i, t))
    with pytest.raises(ValueError, match="speed_error"):
        m.tracking_summary(t, h, s[:2], p, c, u, i)
    with pytest.raises(ValueError, match="voltages"):
        m.tracking_summary(t, h, s, p, c, u[:2], i)


# ---------------------------------------------------------------- bad input
def test_bad_shapes_and_values_raise_clear_errors():
    t = _grid(1.0, 11)
    with pytest.raises(ValueError, match=r"e: expected time on the last axis.*\(3, 10\)"):
        m.iae(np.zeros((3, 10)), t)
    with pytest.raises(ValueError, match="t: expected a 1-D"):
        m.ise(np.zeros(11), t[None, :])
    with pytest.raises(ValueError, match="strictly increasing"):
        m.ise(np.zeros(11), t[::-1])
    with pytest.raises(ValueError, match="non-finite"):
        m.rmse(np.full(11, np.nan), t)
    with pytest.raises(ValueError, match=r"voltages: expected shape \(\.\.\., 11, 2\)"):
        m.control_energy(np.zeros((11, 3)), t)
    with pytest.raises(ValueError, match="currents"):
        m.electrical_energy(np.zeros((2, 11, 2)), np.zeros((3, 11, 2)), t)
    with pytest.raises(ValueError, match="do not broadcast"):
        m.heading_error(np.zeros(3), np.zeros(4))
    with pytest.raises(TypeError, match="theta"):
        m.heading_error(0.0, "north")
