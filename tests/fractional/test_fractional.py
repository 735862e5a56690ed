"""Fractional operators, Oustaloup filters and discretisation against exact answers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import signal
from scipy.special import erfcx, gamma, zeta

from agvtrack.errors import ConfigError
from agvtrack.fractional import (
    GLStream,
    SOSFilter,
    approximation_error,
    caputo_l1,
    crossover_warning,
    discretize,
    fopid_frequency_response,
    fractional_power_response,
    gain_crossovers,
    gl_derivative,
    gl_weights,
    lubich_weights,
    oustaloup,
    power_series_power,
    zpk_frequency_response,
)
from agvtrack.fractional.frequency import BandEdgeWarning

# Exact values (lower terminal 0), design note table.
D05_T_AT_1 = 1.1283791670955126  # D^0.5 t = 2/sqrt(pi)
D05_T2_AT_1 = 1.5045055561273501  # D^0.5 t^2
D05_ONE_AT_1 = 0.5641895835477563  # RL D^0.5 1
I05_ONE_AT_1 = 1.1283791670955126  # I^0.5 1
I05_T_AT_1 = 0.7522527780636750  # I^0.5 t


def grid(h: float, t_end: float = 1.0) -> np.ndarray:
    return np.arange(int(round(t_end / h)) + 1) * h


# ----------------------------------------------------------------------------- weights
def test_gl_weights_are_binomial_coefficients():
    # w_j = (-1)^j binom(alpha, j): for alpha = 0.5: 1, -1/2, -1/8, -1/16, -5/128
    np.testing.assert_allclose(gl_weights(0.5, 5), [1, -0.5, -0.125, -0.0625, -5 / 128], rtol=1e-15)
    # integer order: alpha = 2 gives (1 - z)^2 = 1 - 2z + z^2 exactly, then zeros
    np.testing.assert_array_equal(gl_weights(2.0, 6), [1, -2, 1, 0, 0, 0])
    # alpha = -1 (integral): all ones
    np.testing.assert_array_equal(gl_weights(-1.0, 5), np.ones(5))


def test_miller_recurrence_matches_closed_forms():
    # (1 - z)^alpha by Miller equals the GL recursion
    np.testing.assert_allclose(power_series_power([1.0, -1.0], 0.3, 200), gl_weights(0.3, 200))
    # (3/2 - 2z + z^2/2)^alpha = (3/2)^alpha (1 - z)^alpha (1 - z/3)^alpha
    n, a = 300, 0.7
    w = gl_weights(a, n)
    factor = 1.5**a * np.convolve(w, w * 3.0 ** -np.arange(n))[:n]
    np.testing.assert_allclose(lubich_weights(a, n, order=2), factor, rtol=1e-12, atol=1e-15)
    # (1 + z)^2 squared is (1 + z)^4 = 1, 4, 6, 4, 1, 0, ...
    np.testing.assert_allclose(power_series_power([1.0, 2.0, 1.0], 2.0, 7), [1, 4, 6, 4, 1, 0, 0])


# ----------------------------------------------------------------------------- GL values
def test_gl_half_derivative_of_t_first_order_errors():
    errors = []
    for h in (1e-2, 1e-3, 1e-4):
        t = grid(h)
        errors.append(gl_derivative(t, 0.5, h)[-1] - D05_T_AT_1)
    # leading GL error term -(alpha h / 2) D^(alpha+1) f: for f = t, alpha = 0.5 at t = 1 that is
    # -(h/4) t^-0.5 / Gamma(0.5) = -h / (4 sqrt(pi)) (1.41e-3, 1.41e-4, 1.41e-5); the next term
    # is O(h^2), i.e. a relative deviation O(h) (0.063 h here)
    hs = np.array([1e-2, 1e-3, 1e-4])
    leading = -hs / (4.0 * math.sqrt(math.pi))
    assert np.all(np.abs(np.array(errors) / leading - 1.0) < 0.1 * hs)
    orders = np.log10(np.abs(np.array(errors[:-1]) / np.array(errors[1:])))
    np.testing.assert_allclose(orders, 1.0, atol=0.01)


@pytest.mark.parametrize(
    ("func", "alpha", "exact", "h", "tol"),
    [
        (lambda t: t**2, 0.5, D05_T2_AT_1, 1e-4, 5e-5),
        (lambda t: np.ones_like(t), 0.5, D05_ONE_AT_1, 1e-4, 5e-5),  # RL derivative of 1
        (lambda t: np.ones_like(t), -0.5, I05_ONE_AT_1, 1e-4, 5e-5),  # I^0.5 1
        (lambda t: t, -0.5, I05_T_AT_1, 1e-4, 5e-5),  # I^0.5 t
    ],
)
def test_gl_exact_values(func, alpha, exact, h, tol):
    # first order: the relative error is c h with c = alpha/2 D^(alpha+1)f / D^alpha f for t and
    # t^2 (|c| = 0.375), and c = alpha (1 - alpha)/2 for the constant (Gamma-ratio asymptotics of
    # the summed weights; |c| = 0.125 and 0.375); tol = h/2 bounds all four
    t = grid(h)
    value = gl_derivative(func(t), alpha, h)[-1]
    assert abs(value - exact) < tol * abs(exact)
    # and the error is first order: ten times smaller step, about ten times smaller error
    coarse = gl_derivative(func(grid(10 * h)), alpha, 10 * h)[-1]
    assert 5 < abs(coarse - exact) / abs(value - exact) < 20


def test_gl_integral_and_derivative_of_powers_at_every_sample():
    # D^alpha t^k = Γ(k+1)/Γ(k+1-alpha) t^(k-alpha) at every sample, batch of orders/powers
    h = 1e-3
    t = grid(h, 2.0)
    x = np.stack([t, t**2])
    for alpha in (0.3, -0.4):
        y = gl_derivative(x, alpha, h)
        for row, k in zip(y, (1, 2), strict=True):
            exact = gamma(k + 1) / gamma(k + 1 - alpha) * t ** (k - alpha)
            # first order: the error is the leading term (|alpha| h / 2) D^(alpha+1) t^k at every
            # sample; t^k vanishes at 0 to order k >= 1, so no start-up term of the same order.
            # Measured: between 0.86 and 1.03 times it (the low end at the first samples)
            lead = abs(alpha) * h / 2 * gamma(k + 1) / gamma(k - alpha) * t[1:] ** (k - alpha - 1)
            ratio = np.abs(row[1:] - exact[1:]) / lead
            assert np.all(ratio < 1.05) and np.all(ratio > 0.8)


@pytest.mark.parametrize("order", [2, 3])
def test_higher_order_gl_convergence(order):
    # f = t^4 vanishes at 0 with its first three derivatives: the Lubich schemes reach order p
    exact = gamma(5) / gamma(4.5)
    hs = (1e-2, 5e-3, 2.5e-3)
    errors = [gl_derivative(grid(h) ** 4, 0.5, h, order=order)[-1] - exact for h in hs]
    observed = np.log2(np.abs(np.array(errors[:-1]) / np.array(errors[1:])))
    np.testing.assert_allclose(observed, order, atol=0.02)
    # much better than first order at the same step
    first = gl_derivative(grid(hs[-1]) ** 4, 0.5, hs[-1])[-1] - exact
    assert abs(errors[-1]) < abs(first) / 50


def test_l1_scheme_order_one_and_a_half():
    hs = np.array([1e-2, 1e-3, 1e-4])
    errors = [caputo_l1(grid(h) ** 2, 0.5, h)[-1] - D05_T2_AT_1 for h in hs]
    # L1 replaces f = t^2 by its chords; f - chord is the periodic bump (s - t_j)(t_j+1 - s) of
    # mean h^2/6. Its oscillating part gives f'' zeta(alpha - 1) h^(2-alpha) / Gamma(2 - alpha)
    # (the known L1 error constant), its mean (h^2/6) t^-alpha / Gamma(1 - alpha) at t = 1
    a = 0.5
    expected = 2.0 * (zeta(a - 1.0) * hs ** (2 - a) / gamma(2 - a) + hs**2 / (12 * gamma(1 - a)))
    np.testing.assert_allclose(errors, expected, rtol=1e-6)
    observed = np.log10(np.abs(np.array(errors[:-1]) / np.array(errors[1:])))
    np.testing.assert_allclose(observed, 1.5, atol=0.02)


def test_l1_is_exact_for_linear_functions():
    h = 0.01
    t = grid(h)
    y = caputo_l1(3.0 + 2.0 * t, 0.4, h)
    np.testing.assert_allclose(y, 2.0 * t**0.6 / gamma(1.6), rtol=1e-12, atol=1e-14)


# ----------------------------------------------------------------------------- every sample
def test_fft_gl_is_correct_at_every_sample():
    rng = np.random.default_rng(0)
    n, h = 3000, 0.01
    x = np.cumsum(rng.standard_normal((2, n)), axis=-1) + 5.0
    direct = gl_derivative(x, 0.6, h, method="direct")
    fast = gl_derivative(x, 0.6, h, method="fft")
    scale = np.max(np.abs(direct))
    np.testing.assert_allclose(fast, direct, rtol=0, atol=1e-11 * scale)
    # the same convolution done circularly (FFT without padding) is wrong at almost every
    # sample except the last: this test would catch it
    w = gl_weights(0.6, n) * h**-0.6
    circular = np.real(np.fft.ifft(np.fft.fft(x) * np.fft.fft(w)))
    bad = np.abs(circular - direct) > 1e-6 * scale
    assert bad[:, :-1].mean() > 0.9
    # automatic method for a long signal uses the FFT and is as exact
    np.testing.assert_allclose(gl_derivative(x, 0.6, h), direct, rtol=0, atol=1e-11 * scale)


def test_fft_gl_exact_against_closed_form_at_every_sample_long():
    h = 1e-4
    t = grid(h, 2.0)  # 20001 samples, FFT path
    y = gl_derivative(t, 0.5, h)
    exact = 2.0 * np.sqrt(t / math.pi)
    # GL error on f = t is first order with leading term (h/4) D^1.5 t = h t^-0.5 / (4 sqrt(pi))
    err = np.abs(y[1:] - exact[1:])
    lead = h * t[1:] ** -0.5 / (4.0 * math.sqrt(math.pi))
    assert np.all(err <= 1.05 * lead) and np.all(err >= 0.8 * lead)


def test_batch_axes_are_independent():
    rng = np.random.default_rng(1)
    x = rng.standard_normal((2, 3, 700))
    y = gl_derivative(x, 0.35, 0.01, order=2)
    for i in range(2):
        for j in range(3):
            np.testing.assert_allclose(y[i, j], gl_derivative(x[i, j], 0.35, 0.01, order=2))


# ----------------------------------------------------------------------------- streaming
@pytest.mark.parametrize("order", [1, 2, 3])
def test_streaming_gl_equals_batch_gl(order):
    rng = np.random.default_rng(2)
    x = rng.standard_normal((4, 700))  # longer than the initial 256-sample buffer
    stream = GLStream(0.45, 0.01, batch_size=4, order=order)
    y = np.stack([stream.step(x[:, k]) for k in range(x.shape[1])], axis=1)
    np.testing.assert_allclose(y, gl_derivative(x, 0.45, 0.01, order=order), rtol=1e-12, atol=1e-12)
    stream.reset()
    w0 = lubich_weights(0.45, 1, order)[0]
    np.testing.assert_allclose(stream.step(x[:, 0]), w0 * x[:, 0] * 0.01**-0.45, rtol=1e-14)


def test_short_memory_stream_equals_truncated_convolution():
    rng = np.random.default_rng(3)
    x = rng.standard_normal((3, 500))
    memory = 64
    stream = GLStream(-0.3, 0.02, memory=memory, batch_size=3)
    y = np.stack([stream.step(x[:, k]) for k in range(500)], axis=1)
    w = gl_weights(-0.3, memory) * 0.02**0.3
    expected = np.stack([np.convolve(row, w)[:500] for row in x])
    np.testing.assert_allclose(y, expected, rtol=1e-12, atol=1e-12)
    # memory in seconds
    assert GLStream(0.5, 0.01, memory_time=0.5).memory == 50


def test_streaming_per_member_orders():
    rng = np.random.default_rng(4)
    x = rng.standard_normal((3, 300))
    alphas = np.array([0.2, -0.5, 0.0])
    stream = GLStream(alphas, 0.01, batch_size=3)
    y = np.stack([stream.step(x[:, k]) for k in range(300)], axis=1)
    for i, a in enumerate(alphas):
        np.testing.assert_allclose(y[i], gl_derivative(x[i], a, 0.01), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(y[2], x[2])  # order 0 is exactly the identity


def test_step_response_of_half_order_system():
    """y for 1/(s^0.5 + 1) driven by a unit step: 1 - erfcx(sqrt(t)).

    Simulated by the implicit GL scheme ``h^-a Σ w_j y_{n-j} + y_n = 1``. Its error is first
    order in h (about 1.3e-4 at t = 0.5 for h = 1e-3, ten times that for h = 1e-2), so one
    Richardson step ``2 y_{h/2} - y_h`` removes the leading term; the remaining error is
    below 1e-5 at every checked time, which is the tolerance used.
    """
    times = np.array([0.5, 1.0, 2.0, 5.0, 10.0])
    exact = np.array(
        [0.47684341626975, 0.57241642384419, 0.66379599755366, 0.76767370562353, 0.82942228167403]
    )
    np.testing.assert_allclose(1.0 - erfcx(np.sqrt(times)), exact, rtol=1e-12)

    def simulate(h: float) -> np.ndarray:
        n = int(round(10.0 / h))
        w = gl_weights(0.5, n + 1)
        c = h**-0.5
        y = np.zeros(n + 1)
        for k in range(1, n + 1):
            y[k] = (1.0 - c * np.dot(w[1 : k + 1], y[k - 1 :: -1])) / (c + 1.0)
        return y[np.round(times / h).astype(int)]

    coarse, fine = simulate(1e-3), simulate(5e-4)
    assert np.max(np.abs(coarse - exact)) < 1.4e-4
    np.testing.assert_allclose(2 * fine - coarse, exact, rtol=0, atol=1e-5)


def test_step_response_through_oustaloup_filter():
    """Same step response with s^0.5 replaced by the default Oustaloup filter.

    The filter's frequency error is <= 0.024 dB / 2.75 deg over [1e-2, 1e2] rad/s, the band that
    shapes the response for 0.5 s <= t <= 10 s; the measured time-domain error is < 1e-3.
    """
    times = np.array([0.5, 1.0, 2.0, 5.0, 10.0])
    exact = 1.0 - erfcx(np.sqrt(times))
    z, p, k = oustaloup(0.5)
    num, den = k * np.poly(z), np.poly(p)
    closed = signal.lti(np.real(den), np.real(np.polyadd(num, den)))
    t = np.linspace(0.0, 10.0, 20001)
    _, y = signal.step(closed, T=t)
    np.testing.assert_allclose(np.interp(times, t, y), exact, rtol=0, atol=1e-3)


# ----------------------------------------------------------------------------- Oustaloup
def test_oustaloup_in_band_error_bounds():
    w = np.logspace(-2, 2, 801)
    ideal = fractional_power_response(0.5, w)
    mag, ph = approximation_error(zpk_frequency_response(oustaloup(0.5), w), ideal)
    assert np.max(np.abs(mag)) <= 0.024
    assert np.max(np.abs(ph)) <= 2.75
    assert np.max(np.abs(ph)) > 2.5  # the known ripple is there (not a different filter)
    _, ph_refined = approximation_error(
        zpk_frequency_response(oustaloup(0.5, refined=True), w), ideal
    )
    assert np.max(np.abs(ph_refined)) <= 0.18
    # band edges: 1.4 dB and 22.5 deg (design note, to its printed precision)
    edges = np.array([1e-3, 1e3])
    edge_mag, edge_ph = approximation_error(
        zpk_frequency_response(oustaloup(0.5), edges), fractional_power_response(0.5, edges)
    )
    np.testing.assert_allclose(np.abs(edge_mag), 1.4, atol=0.05)
    np.testing.assert_allclose(np.abs(edge_ph), 22.5, atol=0.05)


def _oustaloup_textbook(r, w, wb=1e-3, wh=1e3, n=5):
    """Oustaloup's recursive filter for s^r, written out from the formula (0 < r < 1)."""
    k = np.arange(-n, n + 1)
    zeros = -wb * (wh / wb) ** ((k + n + 0.5 * (1 - r)) / (2 * n + 1))
    poles = -wb * (wh / wb) ** ((k + n + 0.5 * (1 + r)) / (2 * n + 1))
    s = 1j * np.asarray(w)[:, None]
    return wh**r * np.prod(s - zeros, axis=1) / np.prod(s - poles, axis=1)


@pytest.mark.parametrize("r", [0.5, 0.3, 0.85])
def test_oustaloup_equals_the_textbook_formula(r):
    # zeros w_b (w_h/w_b)^((k + N + (1 - r)/2)/(2N + 1)), poles the same with (1 + r)/2, gain w_h^r
    w = np.logspace(-5, 5, 201)
    np.testing.assert_allclose(
        zpk_frequency_response(oustaloup(r), w), _oustaloup_textbook(r, w), rtol=1e-12
    )


def test_oustaloup_structure_and_integer_part():
    z, p, k = oustaloup(0.5)
    assert len(z) == len(p) == 11 and k == pytest.approx(1e3**0.5)
    assert np.all(np.real(p) < 0) and np.all(np.real(z) < 0)
    # alpha = 1.5: one exact zero at the origin plus the s^0.5 filter
    z15, p15, k15 = oustaloup(1.5)
    assert np.sum(z15 == 0) == 1 and len(p15) == 11 and k15 == pytest.approx(k)
    # alpha = -0.5: a pole at the origin times s^0.5
    zm, pm, _ = oustaloup(-0.5)
    assert np.sum(pm == 0) == 1 and len(zm) == 11
    w = np.logspace(-1, 1, 50)
    for a in (1.5, -0.5, 2.3):
        mag, ph = approximation_error(
            zpk_frequency_response(oustaloup(a), w), fractional_power_response(a, w)
        )
        assert np.max(np.abs(mag)) < 0.03 and np.max(np.abs(ph)) < 3.0
    # integer order: exact, no filter
    z2, p2, k2 = oustaloup(2.0)
    assert len(z2) == 2 and len(p2) == 0 and k2 == 1.0


@pytest.mark.parametrize(
    ("kwargs", "field", "allowed"),
    [
        ({"alpha": float("nan")}, "alpha", "finite"),
        ({"alpha": 0.5, "wb": 10.0, "wh": 1.0}, "wb", "below wh"),
        ({"alpha": 0.5, "wb": 1.0, "wh": 1.0}, "wb", "below wh"),
        ({"alpha": 0.5, "wb": -1.0}, "wb", "> 0"),
        ({"alpha": 0.5, "n": 0}, "n", ">= 1"),
        ({"alpha": 0.5, "n": 2.5}, "n", "integer"),
    ],
)
def test_oustaloup_rejects_bad_input(kwargs, field, allowed):
    with pytest.raises(ConfigError) as info:
        oustaloup(**kwargs)
    assert info.value.field == field
    assert str(info.value).startswith(f"{field}: got")
    assert allowed in str(info.value)


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda: gl_derivative(np.ones(5), 0.5, 0.01, order=4), "order"),
        (lambda: gl_derivative(np.ones(5), 0.5, 0.0), "dt"),
        (lambda: gl_derivative(np.ones(5), float("inf"), 0.01), "alpha"),
        (lambda: gl_derivative(np.ones(5), 0.5, 0.01, method="circular"), "method"),
        (lambda: caputo_l1(np.ones(5), 1.2, 0.01), "alpha"),
        (lambda: gl_weights(0.5, 0), "n"),
        (lambda: GLStream(0.5, 0.01, memory=0), "memory"),
        (lambda: discretize(oustaloup(0.5), 0.01, method="euler"), "method"),
        (lambda: discretize(oustaloup(0.5), 0.01, "tustin", prewarp=400.0), "prewarp"),
    ],
)
def test_operators_reject_bad_input(call, field):
    with pytest.raises(ConfigError) as info:
        call()
    assert info.value.field == field


def test_nonfinite_samples_rejected():
    with pytest.raises(ValueError, match="non-finite"):
        gl_derivative(np.array([0.0, np.nan, 1.0]), 0.5, 0.01)


# ----------------------------------------------------------------------------- discretisation
@pytest.mark.parametrize("method", ["tustin", "matched"])
@pytest.mark.parametrize("refined", [False, True])
def test_discretized_filter_stable_and_close_in_band(method, refined):
    f = discretize(oustaloup(0.5, refined=refined), 0.01, method=method)
    assert f.is_stable()
    assert np.max(np.abs(f.zpk[1])) < 1.0
    w = np.logspace(-2, 0, 100)  # well below Nyquist (314 rad/s)
    mag, ph = approximation_error(f.frequency_response(w), zpk_frequency_response(f.continuous, w))
    assert np.max(np.abs(mag)) < 0.01 and np.max(np.abs(ph)) < 0.5


def test_tustin_prewarp_exact_at_prewarp_frequency():
    zpk = oustaloup(0.5)
    f = discretize(zpk, 0.01, "tustin", prewarp=100.0)
    np.testing.assert_allclose(
        f.frequency_response(np.array([100.0])),
        zpk_frequency_response(zpk, np.array([100.0])),
        rtol=1e-10,
    )


def test_matched_maps_roots_by_exponential():
    zpk = oustaloup(0.5)
    f = discretize(zpk, 0.01, "matched")
    np.testing.assert_allclose(np.sort(np.real(f.zpk[1])), np.sort(np.exp(np.real(zpk[1]) * 0.01)))
    # DC gain matched: wb^0.5 for the plain filter
    np.testing.assert_allclose(f.frequency_response(np.array([1e-9])).real, 1e-3**0.5, rtol=1e-6)


def _cascade_extended(sos: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Transposed-direct-form-II cascade evaluated in extended precision (np.longdouble)."""
    out = x.astype(np.longdouble)
    for b0, b1, b2, _, a1, a2 in sos.astype(np.longdouble):
        s0 = np.zeros(out.shape[:-1], np.longdouble)
        s1 = np.zeros_like(s0)
        result = np.empty_like(out)
        for k in range(out.shape[-1]):
            u = out[..., k]
            y = b0 * u + s0
            s0 = b1 * u - a1 * y + s1
            s1 = b2 * u - a2 * y
            result[..., k] = y
        out = result
    return out


def test_sos_filter_realises_the_cascade_to_round_off():
    """Streaming filter vs an extended-precision cascade, and vs scipy's sosfilt.

    With poles within 1e-4 of z = 1 the float64 cascade (sosfilt) itself carries errors of a
    few 1e-12; the streaming state-space evaluation of the same cascade is checked against the
    extended-precision result to 1e-13 of the output scale, and agrees with sosfilt to within
    sosfilt's own error.
    """
    rng = np.random.default_rng(5)
    f = discretize(oustaloup(0.5), 0.01)
    x = rng.standard_normal((5, 400))
    stream = f.stream(batch_size=5)
    y = np.stack([stream.step(x[:, k]) for k in range(400)], axis=1)
    exact = _cascade_extended(f.sos, x)
    scale = float(np.abs(exact).max())
    assert float(np.abs(y - exact).max()) < 1e-13 * scale
    sosfilt_error = float(np.abs(signal.sosfilt(f.sos, x, axis=-1) - exact).max())
    assert (
        float(np.abs(y - signal.sosfilt(f.sos, x, axis=-1)).max())
        <= 1.01 * sosfilt_error + 1e-13 * scale
    )
    # per-member sections: member i uses sos_i
    g = discretize(oustaloup(0.3), 0.01)
    both = SOSFilter(np.stack([f.sos, g.sos[: f.n_sections]]), batch_size=2)
    yy = np.stack([both.step(x[:2, k]) for k in range(400)], axis=1)
    for member, sos in enumerate((f.sos, g.sos[: f.n_sections])):
        exact = _cascade_extended(sos, x[member])
        assert float(np.abs(yy[member] - exact).max()) < 1e-13 * float(np.abs(exact).max())


def test_export_json_and_c_header(tmp_path):
    f = discretize(oustaloup(0.5), 0.01)
    path = f.to_json(tmp_path / "filt.json")
    doc = json.loads(path.read_text())
    assert doc["schema_version"] == 1 and doc["kind"] == "digital_filter"
    np.testing.assert_array_equal(np.asarray(doc["sos"]), f.sos)
    back = type(f).from_json(path)
    np.testing.assert_array_equal(back.sos, f.sos)
    header = f.to_c_header(tmp_path / "filt.h", "half_diff", ctype="float").read_text()
    assert f"static const float half_diff_b[{f.n_sections}][3]" in header
    assert "#define HALF_DIFF_N_SECTIONS 6" in header
    # the numbers in the header are the coefficients (float literals round-trip)
    numbers = [float(v.rstrip("f")) for v in _c_numbers(header.split("half_diff_b")[1])]
    np.testing.assert_allclose(numbers[: 3 * f.n_sections], f.sos[:, :3].ravel(), rtol=1e-6)
    with pytest.raises(ConfigError) as info:
        f.c_header("9bad")
    assert info.value.field == "name"


def _c_numbers(text: str) -> list[str]:
    import re

    body = text.split("{", 1)[1].split("};", 1)[0]
    return re.findall(r"-?\d+\.?\d*(?:e-?\d+)?f?", body.replace("][", ""))


# ----------------------------------------------------------------------------- frequency tools
def test_fopid_frequency_response_values():
    c = fopid_frequency_response(1, 1, 1, 0.5, 0.5, np.array([1.0, 10.0]))
    np.testing.assert_allclose(c[0], 1 + math.sqrt(2), rtol=1e-15)
    # kp + ki (j w)^-0.5 + kd (j w)^0.5 at w = 10, with (10 j)^0.5 = sqrt(10) e^(j pi/4)
    root = math.sqrt(10.0) * complex(math.cos(math.pi / 4), math.sin(math.pi / 4))
    np.testing.assert_allclose(c[1], 1 + 1 / root + root, rtol=1e-14)


def test_fractional_power_response_magnitude_and_phase():
    w = np.array([0.1, 1.0, 7.0])
    h = fractional_power_response(0.7, w)
    np.testing.assert_allclose(np.abs(h), w**0.7, rtol=1e-14)
    np.testing.assert_allclose(np.angle(h), 0.7 * math.pi / 2, rtol=1e-14)


def test_gain_crossovers_and_warning():
    w = np.logspace(-3, 3, 2001)
    loop = 2.0 / (1j * w)  # crosses 1 at w = 2
    np.testing.assert_allclose(gain_crossovers(w, loop), [2.0], rtol=1e-6)
    assert crossover_warning(2.0, 1e-3, 1e3) is None
    with pytest.warns(BandEdgeWarning, match="within a decade"):
        message = crossover_warning(200.0, 1e-3, 1e3)
    assert "200" in message
    with pytest.warns(BandEdgeWarning):
        crossover_warning([5e-3, 1.0], 1e-3, 1e3)
