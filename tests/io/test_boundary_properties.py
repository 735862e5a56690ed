"""Property-based tests of public boundaries: the checks, VehicleParams, references, the
fractional operators. Good values are accepted and keep their meaning (closed forms); bad
values raise ConfigError naming the field, never another exception."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agvtrack import _validate
from agvtrack.errors import ConfigError
from agvtrack.fractional.operators import caputo_l1, gl_derivative
from agvtrack.trajectory import Circle, Line, make_reference
from agvtrack.vehicle import _NUMERIC_FIELDS, Vehicle, VehicleParams

SETTINGS = settings(max_examples=80, deadline=None, database=None)

FINITE = st.floats(allow_nan=False, allow_infinity=False)
NON_NUMBERS = st.one_of(
    st.booleans(), st.text(max_size=5), st.none(), st.lists(st.integers(), max_size=2)
)
NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])


# ------------------------------------------------------------------------------- the checks
@SETTINGS
@given(value=FINITE, rule=st.sampled_from(["pos", "nonneg", "any"]))
def test_number_accepts_exactly_the_values_of_its_rule(value: float, rule: str) -> None:
    allowed = rule == "any" or (rule == "pos" and value > 0) or (rule == "nonneg" and value >= 0)
    if allowed:
        assert _validate.number("f", value, rule, "s") == value
    else:
        with pytest.raises(ConfigError, match=r"^f: got .*; expected a finite number .*\[s\]$"):
            _validate.number("f", value, rule, "s")


@SETTINGS
@given(value=st.one_of(NON_NUMBERS, NON_FINITE), rule=st.sampled_from(["pos", "nonneg", "any"]))
def test_number_refuses_non_numbers_and_non_finite_values(value: object, rule: str) -> None:
    with pytest.raises(ConfigError) as info:
        _validate.number("a.b", value, rule)
    assert info.value.field == "a.b"


@SETTINGS
@given(
    value=st.one_of(st.integers(-5, 5), st.floats(-5, 5), st.booleans()),
    low=st.integers(-3, 3),
    span=st.integers(0, 4),
)
def test_integer_in_range(value: object, low: int, span: int) -> None:
    high = low + span
    ok = isinstance(value, int) and not isinstance(value, bool) and low <= value <= high
    if ok:
        assert _validate.integer("n", value, low, high) == value
    else:
        with pytest.raises(ConfigError, match=rf"^n: got .*; expected an integer in \[{low}, "):
            _validate.integer("n", value, low, high)


@SETTINGS
@given(n=st.integers(0, 5), want=st.integers(1, 4))
def test_array_shape_is_checked(n: int, want: int) -> None:
    values = [0.5] * n
    if n == want:
        np.testing.assert_array_equal(_validate.array("v", values, (want,)), values)
    else:
        with pytest.raises(ConfigError, match=rf"^v: got 'shape \({n},\)'; expected .*\({want},\)"):
            _validate.array("v", values, (want,))


# ---------------------------------------------------------------------------- VehicleParams
def _good(rule: str) -> st.SearchStrategy[float]:
    if rule == "pos":
        return st.floats(1e-3, 1e3)
    if rule == "nonneg":
        return st.one_of(st.just(0.0), st.floats(1e-3, 1e3))
    return st.floats(-1e3, 1e3)


@SETTINGS
@given(data=st.data())
def test_vehicle_params_accept_every_valid_value_and_the_plant_stays_finite(data) -> None:  # noqa: ANN001
    values = {
        name: data.draw(_good(rule), label=name)
        for name, (rule, _) in _NUMERIC_FIELDS.items()
        if name != "armature_inductance"
    }
    params = VehicleParams(**values)
    for name, value in values.items():
        assert getattr(params, name) == value
    vehicle = Vehicle(params)
    state = np.array([0.0, 0.0, 0.3, 0.2, 0.1])
    derivative = vehicle.derivative(state, np.array([1.0, 2.0]))
    assert np.all(np.isfinite(derivative))
    # kinematics do not depend on the dynamics' parameters
    np.testing.assert_allclose(derivative[:3], [0.2 * math.cos(0.3), 0.2 * math.sin(0.3), 0.1])


def _bad(rule: str) -> st.SearchStrategy[object]:
    negative = st.floats(max_value=-1e-6, allow_nan=False, allow_infinity=False)
    if rule == "pos":
        return st.one_of(NON_NUMBERS, NON_FINITE, negative, st.just(0.0))
    if rule == "nonneg":
        return st.one_of(NON_NUMBERS, NON_FINITE, negative)
    return st.one_of(NON_NUMBERS, NON_FINITE)


@SETTINGS
@given(name=st.sampled_from(sorted(_NUMERIC_FIELDS)), data=st.data())
def test_vehicle_params_refuse_a_bad_value_by_its_field(name: str, data) -> None:  # noqa: ANN001
    rule, unit = _NUMERIC_FIELDS[name]
    value = data.draw(_bad(rule))
    if isinstance(value, list) and value:  # a non-empty list of ints is a valid array
        value = [*value, math.nan]
    with pytest.raises(ConfigError) as info:
        VehicleParams(**{name: value})
    assert info.value.field == f"vehicle.{name}"
    assert f"[{unit}]" in str(info.value)


@SETTINGS
@given(size=st.integers(2, 6), at=st.integers(0, 5), bad=NON_FINITE)
def test_an_array_field_names_its_bad_element(size: int, at: int, bad: float) -> None:
    values = np.full(size, 20.0)
    values[at % size] = bad
    with pytest.raises(ConfigError, match=rf"at index \({at % size},\)"):
        VehicleParams(mass=values)


# ------------------------------------------------------------------------------- references
@SETTINGS
@given(
    speed=st.floats(1e-2, 10.0),
    period=st.floats(1.0, 1e3),
    t=st.floats(0.0, 100.0),
    clockwise=st.booleans(),
)
def test_a_circle_keeps_its_speed_and_yaw_rate(
    speed: float, period: float, t: float, clockwise: bool
) -> None:
    sample = Circle(speed=speed, period=period, clockwise=clockwise).sample(np.array([t]))
    sign = -1.0 if clockwise else 1.0
    np.testing.assert_allclose(sample.v, speed, rtol=1e-12)
    np.testing.assert_allclose(sample.omega, sign * 2 * math.pi / period, rtol=1e-12)
    radius = speed * period / (2 * math.pi)
    # the circle passes through the origin, its centre on the y axis on the turning side
    distance = np.hypot(sample.x, sample.y - sign * radius)
    np.testing.assert_allclose(distance, radius, rtol=1e-9)


@SETTINGS
@given(speed=st.floats(1e-2, 10.0), heading=st.floats(-3.0, 3.0), t=st.floats(0.0, 100.0))
def test_a_line_moves_at_its_speed_along_its_heading(
    speed: float, heading: float, t: float
) -> None:
    sample = Line(speed=speed, heading=heading).sample(np.array([t]))
    np.testing.assert_allclose(
        [sample.x[0], sample.y[0]],
        [speed * t * math.cos(heading), speed * t * math.sin(heading)],
        rtol=1e-12,
        atol=1e-12,
    )
    np.testing.assert_allclose(sample.theta, heading)
    np.testing.assert_allclose(sample.omega, 0.0)


@SETTINGS
@given(
    name=st.sampled_from(["circle", "line", "lemniscate", "sinusoid", "rounded_square"]),
    key=st.sampled_from(["speed", "duration"]),
    value=st.one_of(
        NON_NUMBERS.filter(lambda v: v is not None),  # None: the reference's own duration
        NON_FINITE,
        st.floats(max_value=0.0, allow_nan=False),
    ),
)
def test_a_reference_refuses_a_bad_speed_or_duration_by_name(
    name: str, key: str, value: object
) -> None:
    with pytest.raises(ConfigError) as info:
        make_reference(name, **{key: value})
    assert info.value.field == f"reference.{key}"


# ------------------------------------------------------------------------------- fractional
SIGNALS = st.lists(st.floats(-10.0, 10.0), min_size=1, max_size=60).map(np.array)


@SETTINGS
@given(x=SIGNALS, alpha=st.floats(0.05, 2.5), dt=st.floats(1e-3, 1.0))
def test_gl_derivative_inverts_the_gl_integral(x: np.ndarray, alpha: float, dt: float) -> None:
    # the weights of (1 - z)^alpha and (1 - z)^-alpha convolve to the unit impulse
    integral = gl_derivative(x, -alpha, dt, method="direct")
    back = gl_derivative(integral, alpha, dt, method="direct")
    scale = np.max(np.abs(integral)) * dt**-alpha + np.max(np.abs(x)) + 1.0
    np.testing.assert_allclose(back, x, atol=1e-10 * scale)


@SETTINGS
@given(x=SIGNALS, dt=st.floats(1e-3, 1.0))
def test_gl_derivative_of_order_one_is_the_backward_difference(x: np.ndarray, dt: float) -> None:
    expected = np.diff(x, prepend=0.0) / dt
    np.testing.assert_allclose(gl_derivative(x, 1.0, dt), expected, rtol=1e-12, atol=1e-9 / dt)


@SETTINGS
@given(
    # dt^-alpha overflows a float for alpha > 709.8 / |ln dt| (308 at dt = 0.1)
    alpha=st.one_of(NON_FINITE, st.floats(310.0, 1e6), NON_NUMBERS),
    dt=st.floats(1e-4, 0.1),
)
def test_gl_derivative_refuses_bad_orders_with_a_config_error(alpha: object, dt: float) -> None:
    with pytest.raises(ConfigError) as info:
        gl_derivative(np.ones(10), alpha, dt)
    assert info.value.field == "alpha"


@SETTINGS
@given(dt=st.one_of(NON_FINITE, st.floats(max_value=0.0, allow_nan=False), NON_NUMBERS))
def test_operators_refuse_a_bad_step(dt: object) -> None:
    for operator in (gl_derivative, caputo_l1):
        with pytest.raises(ConfigError) as info:
            operator(np.ones(5), 0.5, dt)
        assert info.value.field == "dt"


@SETTINGS
@given(slope=st.floats(-5.0, 5.0), alpha=st.floats(0.05, 0.95), n=st.integers(2, 80))
def test_caputo_l1_is_exact_for_a_line(slope: float, alpha: float, n: int) -> None:
    dt = 0.01
    t = np.arange(n) * dt
    expected = slope * t ** (1 - alpha) / math.gamma(2 - alpha)
    np.testing.assert_allclose(caputo_l1(slope * t, alpha, dt), expected, rtol=1e-9, atol=1e-12)


# --------------------------------------------------------------------------- controller gains
@SETTINGS
@given(
    value=st.one_of(
        st.floats(max_value=-1e-9, allow_nan=False, allow_infinity=False),
        NON_FINITE,
        st.text(min_size=1, max_size=4),
        st.booleans(),
    ),
    gain=st.sampled_from(["kp", "ki", "kd"]),
)
def test_pid_gains_follow_the_rule_of_kanayama_gains(value: object, gain: str) -> None:
    from agvtrack.control.kanayama import KanayamaController
    from agvtrack.control.pid import PIDChannel

    with pytest.raises(ConfigError) as pid:
        PIDChannel(**{gain: value})
    assert pid.value.field == f"pid.{gain}"
    assert "a finite number >= 0" in pid.value.allowed
    if not isinstance(value, str | bool):  # Kanayama's own check reads numbers only
        with pytest.raises(ConfigError, match="a finite number >= 0"):
            KanayamaController(kx=value)
