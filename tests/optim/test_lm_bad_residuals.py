"""levenberg_marquardt on residuals that return NaN/inf or raise: an error or an honest failure.

Property-based (hypothesis): a non-finite residual at the start is an error naming the start,
never a "converged" result; non-finite residuals at trial points are rejected steps, so the
solver either improves on finite points only or stops without claiming success.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agvtrack.optim import TRAINLM, LMStatus, levenberg_marquardt

T = np.linspace(0.0, 2.0, 12)
Y = 1.5 * np.exp(-0.7 * T)


def exp_residual(b):
    return b[0] * np.exp(-b[1] * T) - Y


BAD = st.sampled_from([np.nan, np.inf, -np.inf])
CONFIGS = st.sampled_from([{}, TRAINLM, {"damping": "delayed"}])


@settings(max_examples=40, deadline=None)
@given(index=st.integers(0, T.size - 1), bad=BAD, options=CONFIGS, analytic=st.booleans())
def test_nonfinite_residual_at_start_is_an_error(index, bad, options, analytic):
    def fun(b):
        r = exp_residual(b)
        r[index] = bad
        return r

    jac = (lambda b: np.ones((T.size, 2))) if analytic else None
    with pytest.raises(ValueError, match="non-finite residuals at x0") as info:
        levenberg_marquardt(fun, [1.0, 0.5], jac, **options)
    assert f"indices [{index}]" in str(info.value)


@settings(max_examples=40, deadline=None)
@given(
    threshold=st.floats(0.6, 1.4),
    bad=BAD,
    options=CONFIGS,
)
def test_nonfinite_trials_are_rejected_never_accepted(threshold, bad, options):
    # residuals are non-finite wherever b[0] > threshold: the solver must stay where they are
    # finite, and whatever it reports, its point and cost are finite and consistent
    visited = []

    def fun(b):
        visited.append(b.copy())
        r = exp_residual(b)
        return np.full_like(r, bad) if b[0] > threshold else r

    result = levenberg_marquardt(fun, [0.5, 0.5], **options)
    assert result.x[0] <= threshold and np.isfinite(result.cost)
    np.testing.assert_allclose(result.cost, 0.5 * np.sum(exp_residual(result.x) ** 2))
    assert np.all(np.diff(result.history.cost) <= 0)
    if result.success:
        # convergence may only be claimed at a point whose residuals are finite around it
        assert np.all(np.isfinite(result.fun))


def test_residual_everywhere_nonfinite_but_the_start_is_a_failure():
    x0 = np.array([1.0, 2.0])

    def fun(x):
        return x.copy() if np.array_equal(x, x0) else np.full(2, np.nan)

    result = levenberg_marquardt(fun, x0, lambda x: np.eye(2))
    assert not result.success and result.status == LMStatus.MU_MAX
    np.testing.assert_array_equal(result.x, x0)


class Boom(RuntimeError):
    pass


@pytest.mark.parametrize("when", [0, 1, 5])
def test_exception_in_residual_propagates_unchanged(when):
    calls = []

    def fun(b):
        calls.append(1)
        if len(calls) > when:
            raise Boom("model failed")
        return exp_residual(b)

    with pytest.raises(Boom, match="model failed"):
        levenberg_marquardt(fun, [1.0, 0.5])


def test_exception_in_jacobian_propagates_unchanged():
    def jac(b):
        raise Boom("jacobian failed")

    with pytest.raises(Boom, match="jacobian failed"):
        levenberg_marquardt(exp_residual, [1.0, 0.5], jac)


NUMERIC_OPTIONS = [
    "mu0",
    "mu_min",
    "mu_max",
    "tau",
    "ftol",
    "xtol",
    "gtol",
    "geodesic_step",
    "geodesic_alpha",
    "fd_step",
]
COUNT_OPTIONS = ["max_iter", "max_nfev", "threads"]
FLAG_OPTIONS = ["geodesic", "vectorized"]


@settings(max_examples=80, deadline=None)
@given(
    name=st.sampled_from(NUMERIC_OPTIONS + COUNT_OPTIONS + FLAG_OPTIONS),
    value=st.sampled_from([np.nan, -np.inf, -1.0, "fast", [1.0, 2.0, 3.0], None, 2.5, 0]),
)
def test_bad_option_values_are_config_errors_naming_the_option(name, value):
    # every value a user could mistype is either accepted (and the fit still works) or refused
    # with a ConfigError naming the option; never a TypeError or a raw NumPy error
    from agvtrack.errors import ConfigError

    try:
        result = levenberg_marquardt(exp_residual, [1.0, 0.5], **{name: value})
    except ConfigError as exc:
        assert exc.field.startswith(name), (name, value, exc.field)
        return
    assert np.isfinite(result.cost)


@pytest.mark.parametrize("options", [{}, TRAINLM, {"damping": "delayed"}], ids=str)
def test_an_overflowing_cost_is_a_failure_not_a_success(options):
    # finite residuals whose ½‖r‖² overflows: the tests on the gradient and the step would
    # otherwise pass vacuously on inf and report convergence
    result = levenberg_marquardt(lambda x: x, [1e308, 1.0], lambda x: np.eye(2), **options)
    assert not result.success and result.status == LMStatus.NONFINITE_COST
    assert "overflow" in result.message and result.nit == 0
    np.testing.assert_array_equal(result.x, [1e308, 1.0])


def test_an_overflowing_normal_matrix_is_a_failure():
    # residuals 1e200·(b - 1) near b = 1: r and ½‖r‖² are finite, JᵀJ = 1e400 is not
    start = np.array([1.0 + 1e-150, 1.0 + 1e-150])
    result = levenberg_marquardt(lambda b: 1e200 * (b - 1.0), start, lambda b: 1e200 * np.eye(2))
    assert np.isfinite(result.cost)
    assert not result.success and result.status == LMStatus.NONFINITE_COST


def test_a_linear_algebra_failure_is_a_status_not_an_exception(monkeypatch):
    from agvtrack.optim import lm

    def failing_factor(*args, **kwargs):
        raise np.linalg.LinAlgError("Eigenvalues did not converge")

    monkeypatch.setattr(lm, "factor_damped", failing_factor)
    result = levenberg_marquardt(exp_residual, [1.0, 0.5])
    assert not result.success and result.status == LMStatus.LINALG_ERROR
    assert "Eigenvalues did not converge" in result.message
    np.testing.assert_array_equal(result.x, [1.0, 0.5])
