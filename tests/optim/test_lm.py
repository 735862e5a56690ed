"""Levenberg–Marquardt solver: exact fits, damping rules, stop reasons, Jacobians, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from agvtrack.errors import ConfigError
from agvtrack.optim import (
    DAMPING_RULES,
    LMIteration,
    LMStatus,
    finite_difference_jacobian,
    levenberg_marquardt,
    solve_damped,
)
from agvtrack.optim.linalg import factor_damped
from agvtrack.optim.lm import DampingRule, geodesic_acceleration

ALL_OPTIONS = [
    {"damping": d, "scaling": s, "geodesic": geo}
    for d in DAMPING_RULES
    for s in ("identity", "marquardt")
    for geo in (False, True)
]


#: MATLAB ``trainlm``'s rule without the general solver's scaling and acceleration: the
#: configuration these tests were written against before the robust options became the default
TRAINLM = {"damping": "matlab", "scaling": "identity", "geodesic": False}
PLAIN = {"scaling": "identity", "geodesic": False}


def _ids(options):
    return f"{options['damping']}-{options['scaling']}{'-geodesic' if options['geodesic'] else ''}"


# ----------------------------------------------------------------------------- problems
def rosenbrock(x):
    return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])


def rosenbrock_jac(x):
    return np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])


T = np.linspace(0.0, 4.0, 41)
TRUE_EXP = np.array([2.5, 1.3, 0.5])
Y_EXP = TRUE_EXP[0] * np.exp(-TRUE_EXP[1] * T) + TRUE_EXP[2]


def exp_residual(b, t=T, y=Y_EXP):
    return b[0] * np.exp(-b[1] * t) + b[2] - y


def exp_jac(b, t=T, y=Y_EXP):
    e = np.exp(-b[1] * t)
    return np.column_stack([e, -b[0] * t * e, np.ones_like(t)])


RNG = np.random.default_rng(7)
A_LIN = RNG.normal(size=(50, 4))
B_LIN = RNG.normal(size=50)
X_LSTSQ = np.linalg.lstsq(A_LIN, B_LIN, rcond=None)[0]


def lin_residual(x):
    return A_LIN @ x - B_LIN


def lin_jac(x):
    return A_LIN


# ----------------------------------------------------------------------------- exact fits
@pytest.mark.parametrize("options", ALL_OPTIONS, ids=_ids)
def test_rosenbrock_every_rule_reaches_minimum(options):
    result = levenberg_marquardt(rosenbrock, [-1.2, 1.0], rosenbrock_jac, **options)
    assert result.success, result.message
    np.testing.assert_allclose(result.x, [1.0, 1.0], rtol=0, atol=1e-10)
    assert result.cost <= 1e-20


@pytest.mark.parametrize("options", ALL_OPTIONS, ids=_ids)
@pytest.mark.parametrize("analytic", [False, True], ids=["fd", "analytic"])
def test_zero_noise_exponential_recovers_parameters(options, analytic):
    result = levenberg_marquardt(
        exp_residual, [1.0, 0.5, 0.0], exp_jac if analytic else None, **options
    )
    assert result.success, result.message
    np.testing.assert_allclose(result.x, TRUE_EXP, rtol=1e-10)
    assert result.cost <= 1e-24


@pytest.mark.parametrize("damping", DAMPING_RULES)
def test_linear_least_squares_matches_lstsq_in_few_iterations(damping):
    result = levenberg_marquardt(
        lin_residual, np.zeros(4), lin_jac, **{**PLAIN, "damping": damping}
    )
    assert result.success, result.message
    np.testing.assert_allclose(result.x, X_LSTSQ, rtol=1e-12)
    np.testing.assert_allclose(result.cost, 0.5 * np.sum((A_LIN @ X_LSTSQ - B_LIN) ** 2))
    # damped Gauss–Newton on a linear model: each accepted step removes most of the error
    assert result.nit <= 5


# ----------------------------------------------------------------------------- damping rules
def test_damping_rules_first_update():
    # on a linear model the gain ratio is exactly 1, which fixes each rule's first update
    diag_max = np.max(np.sum(A_LIN**2, axis=0))
    matlab = levenberg_marquardt(lin_residual, np.zeros(4), lin_jac, **TRAINLM)
    assert matlab.history.mu[0] == 1e-3 and matlab.history.mu[1] == pytest.approx(1e-4)
    nielsen = levenberg_marquardt(lin_residual, np.zeros(4), lin_jac, damping="nielsen", **PLAIN)
    assert nielsen.history.mu[0] == pytest.approx(1e-3 * diag_max, rel=1e-14)
    # ρ = 1: μ ← μ·max(1/3, 1 − (2ρ − 1)³) = μ/3
    assert nielsen.history.mu[1] == pytest.approx(nielsen.history.mu[0] / 3.0, rel=1e-9)
    delayed = levenberg_marquardt(lin_residual, np.zeros(4), lin_jac, damping="delayed", **PLAIN)
    assert delayed.history.mu[1] == pytest.approx(delayed.history.mu[0] / 3.0, rel=1e-14)
    scaled = levenberg_marquardt(
        lin_residual, np.zeros(4), lin_jac, damping="nielsen", scaling="marquardt", geodesic=False
    )
    assert scaled.history.mu[0] == pytest.approx(1e-3, rel=1e-14)


def test_nielsen_rejection_doubles_nu():
    # a residual that is finite only at x0 rejects every trial: μ grows by ν = 2, 4, 8, ...
    x0 = np.array([1.0, 2.0])
    trials = []

    def fun(x):
        if np.array_equal(x, x0):
            return x.copy()
        trials.append(x.copy())
        return np.full(2, np.nan)

    result = levenberg_marquardt(
        fun, x0, lambda x: np.eye(2), damping="nielsen", max_nfev=5, xtol=0, **PLAIN
    )
    assert result.status == LMStatus.MAX_NFEV and len(trials) == 4
    # step = −g/(1 + μ) with g = x0 and μ0 = 1e-3·1: check the μ sequence 1e-3·(1, 2, 8, 64)
    mus = [1e-3, 2e-3, 8e-3, 64e-3]
    for trial, mu in zip(trials, mus, strict=True):
        np.testing.assert_allclose(trial, x0 - x0 / (1.0 + mu), rtol=1e-12)
    np.testing.assert_array_equal(result.x, x0)


def test_marquardt_scaling_is_invariant_to_parameter_units():
    scale = np.array([1e4, 1e-3, 1e2])
    plain = levenberg_marquardt(
        exp_residual,
        [1.0, 0.5, 0.0],
        exp_jac,
        damping="nielsen",
        scaling="marquardt",
        geodesic=False,
    )
    scaled = levenberg_marquardt(
        lambda z: exp_residual(z * scale),
        np.array([1.0, 0.5, 0.0]) / scale,
        lambda z: exp_jac(z * scale) * scale,
        damping="nielsen",
        scaling="marquardt",
        geodesic=False,
    )
    assert scaled.nit == plain.nit
    np.testing.assert_allclose(scaled.x * scale, plain.x, rtol=1e-10)
    np.testing.assert_allclose(scaled.history.cost, plain.history.cost, rtol=1e-6, atol=1e-26)


def test_geodesic_acceleration_uses_one_extra_evaluation_and_helps_on_curved_valley():
    base = dict(damping="nielsen", scaling="marquardt", xtol=1e-15, ftol=1e-15)
    plain = levenberg_marquardt(rosenbrock, [-1.2, 1.0], rosenbrock_jac, geodesic=False, **base)
    accel = levenberg_marquardt(rosenbrock, [-1.2, 1.0], rosenbrock_jac, geodesic=True, **base)
    np.testing.assert_allclose(accel.x, [1.0, 1.0], atol=1e-12)
    assert accel.nit < plain.nit
    # analytic Jacobian: the only residual evaluations are x0, trials and the geodesic probes
    assert accel.nfev > accel.nit + 1 and accel.njev == accel.nit + 1


def test_accepted_costs_decrease_and_callback_sees_each_iteration():
    seen: list[LMIteration] = []
    result = levenberg_marquardt(
        rosenbrock, [-1.2, 1.0], rosenbrock_jac, callback=lambda it: seen.append(it)
    )
    assert [it.nit for it in seen] == list(range(1, result.nit + 1))
    assert np.all(np.diff(result.history.cost) <= 0)
    np.testing.assert_allclose([it.cost for it in seen], result.history.cost[1:])
    assert result.history.cost.shape == result.history.mu.shape == (result.nit + 1,)
    # the reported Jacobian and gradient belong to the final point
    np.testing.assert_array_equal(result.jac, rosenbrock_jac(result.x))
    np.testing.assert_allclose(result.grad, result.jac.T @ result.fun)
    assert result.history.gradient_norm[-1] == pytest.approx(np.linalg.norm(result.grad))


# ----------------------------------------------------------------------------- stop reasons
def test_stop_gtol_at_the_solution():
    result = levenberg_marquardt(lin_residual, X_LSTSQ, lin_jac)
    assert result.status == LMStatus.GTOL and result.success and result.nit == 0
    assert "gradient" in result.message


def test_stop_zero_residual():
    result = levenberg_marquardt(exp_residual, TRUE_EXP, exp_jac)
    assert result.status == LMStatus.ZERO_RESIDUAL and result.success and result.cost == 0.0


def test_stop_ftol():
    noisy = Y_EXP + 0.01 * np.sin(7.0 * T)
    result = levenberg_marquardt(
        exp_residual, [1.0, 0.5, 0.0], exp_jac, args=(T, noisy), ftol=1e-3, xtol=0, gtol=0
    )
    assert result.status == LMStatus.FTOL and result.success and "cost" in result.message
    tight = levenberg_marquardt(exp_residual, [1.0, 0.5, 0.0], exp_jac, args=(T, noisy))
    assert result.nit < tight.nit and result.cost >= tight.cost


def test_stop_xtol():
    result = levenberg_marquardt(rosenbrock, [-1.2, 1.0], rosenbrock_jac, xtol=1e-2, ftol=0, gtol=0)
    assert result.status == LMStatus.XTOL and result.success and "step" in result.message
    tight = levenberg_marquardt(rosenbrock, [-1.2, 1.0], rosenbrock_jac)
    assert result.nit < tight.nit


def test_stop_max_iter():
    result = levenberg_marquardt(rosenbrock, [-1.2, 1.0], rosenbrock_jac, max_iter=2)
    assert result.status == LMStatus.MAX_ITER and not result.success
    assert result.nit == 2 and result.history.cost.size == 3 and "max_iter" in result.message


def test_stop_max_nfev():
    result = levenberg_marquardt(rosenbrock, [-1.2, 1.0], rosenbrock_jac, max_nfev=5, **PLAIN)
    assert result.status == LMStatus.MAX_NFEV and not result.success
    assert result.nfev == 5 and "max_nfev" in result.message
    # a geodesic trial costs two evaluations (probe and step): it is not started with one left
    accel = levenberg_marquardt(rosenbrock, [-1.2, 1.0], rosenbrock_jac, max_nfev=5)
    assert accel.status == LMStatus.MAX_NFEV and accel.nfev == 4


def test_stop_mu_max():
    x0 = np.array([1.0, 2.0])

    def fun(x):
        return x.copy() if np.array_equal(x, x0) else np.full(2, np.inf)

    result = levenberg_marquardt(fun, x0, lambda x: np.eye(2), xtol=0, **TRAINLM)
    assert result.status == LMStatus.MU_MAX and not result.success
    # μ0 = 1e-3 multiplied by 10 until it exceeds 1e10: 13 + 1 trials after x0
    assert result.mu > 1e10 and result.nfev == 1 + 14
    np.testing.assert_array_equal(result.x, x0)


def test_stop_nonfinite_jacobian_and_callback():
    calls = []

    def bad_jac(x):
        calls.append(1)
        return rosenbrock_jac(x) * (np.nan if len(calls) > 1 else 1.0)

    result = levenberg_marquardt(rosenbrock, [-1.2, 1.0], bad_jac)
    assert result.status == LMStatus.NONFINITE_JACOBIAN and not result.success
    assert result.cost < 0.5 * np.sum(rosenbrock(np.array([-1.2, 1.0])) ** 2)

    result = levenberg_marquardt(rosenbrock, [-1.2, 1.0], rosenbrock_jac, callback=lambda it: True)
    assert result.status == LMStatus.CALLBACK and result.nit == 1 and not result.success


# ----------------------------------------------------------------------------- FD Jacobian
def test_finite_difference_jacobian_accuracy_across_parameter_scales():
    # parameters from 1e-7 to 1e3, as in NIST Hahn1
    b = np.array([1.5e3, 2e-7, -3.0])
    x = np.linspace(1.0, 800.0, 30)

    def f(p):
        return p[0] / (1.0 + p[1] * x**3) + p[2] * np.sin(x / 100.0)

    exact = np.column_stack(
        [
            1.0 / (1.0 + b[1] * x**3),
            -b[0] * x**3 / (1.0 + b[1] * x**3) ** 2,
            np.sin(x / 100.0),
        ]
    )
    fd = finite_difference_jacobian(f, b)
    # round-off is relative to each column's scale (|f| ≈ 1500 dominates small entries)
    column_scale = np.abs(exact).max(axis=0)
    assert np.all(np.abs(fd - exact) <= 1e-8 * column_scale)
    batched = finite_difference_jacobian(lambda P: np.stack([f(p) for p in P]), b, vectorized=True)
    np.testing.assert_array_equal(batched, fd)


def test_vectorized_fun_gives_same_fit_and_counts():
    def batch(points):
        e = np.exp(-points[:, 1:2] * T)
        return points[:, 0:1] * e + points[:, 2:3] - Y_EXP

    points = []

    def counted(b):
        points.append(b.copy())
        return exp_residual(b)

    loop = levenberg_marquardt(counted, [1.0, 0.5, 0.0], damping="nielsen", **PLAIN)
    vec = levenberg_marquardt(batch, [1.0, 0.5, 0.0], damping="nielsen", vectorized=True, **PLAIN)
    np.testing.assert_allclose(vec.x, loop.x, rtol=1e-12)
    assert vec.nfev == loop.nfev == len(points) and vec.njev == loop.njev == loop.nit + 1
    # each central-difference Jacobian costs 2n = 6 evaluations; the rest are x0 and trials
    trials = loop.nfev - 6 * loop.njev - 1
    assert loop.nit <= trials <= loop.nit + 5


# ----------------------------------------------------------------------------- bad input
def test_bad_x0():
    with pytest.raises(ValueError, match=r"x0 must be finite; got \[nan\] at indices \[1\]"):
        levenberg_marquardt(rosenbrock, [1.0, np.nan])
    with pytest.raises(ValueError, match="x0 must be a non-empty 1-D array"):
        levenberg_marquardt(rosenbrock, np.ones((2, 2)))


def test_bad_fun_output():
    with pytest.raises(ValueError, match="fun must return a 1-D array"):
        levenberg_marquardt(lambda x: np.ones((2, 2)), [1.0, 2.0])
    with pytest.raises(ValueError, match="non-finite residuals at x0"):
        levenberg_marquardt(lambda x: np.array([1.0, np.nan]) * x, [1.0, -2.0])
    with pytest.raises(ValueError, match=r"jac must return an array of shape \(2, 2\)"):
        levenberg_marquardt(rosenbrock, [1.0, 2.0], lambda x: np.ones((2, 3)))
    with pytest.raises(ValueError, match="Jacobian at x0 contains non-finite"):
        levenberg_marquardt(rosenbrock, [1.0, 2.0], lambda x: np.full((2, 2), np.nan))
    # a residual whose length changes between calls
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        levenberg_marquardt(lambda x: np.ones(2) if x[0] == 1.0 else np.ones(3), [1.0, 2.0])


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"damping": "bfgs"}, "damping"),
        ({"scaling": "unit"}, "scaling"),
        ({"ftol": -1.0}, "ftol"),
        ({"xtol": np.nan}, "xtol"),
        ({"max_iter": 1.5}, "max_iter"),
        ({"max_nfev": 0}, "max_nfev"),
        ({"mu0": 0.0}, "mu0"),
        ({"damping": "nielsen", "mu_inc": 3.0}, "mu_inc/mu_dec"),
        ({"damping": "matlab", "mu_dec": 2.0}, "mu_dec"),
        ({"damping": "matlab", "mu_inc": 0.5}, "mu_inc"),
        ({"fd_step": -1e-6}, "fd_step"),
    ],
)
def test_bad_options_name_the_field(options, field):
    with pytest.raises(ConfigError, match=f"^{field}: got") as info:
        levenberg_marquardt(rosenbrock, [1.0, 2.0], **options)
    assert info.value.field == field


# ----------------------------------------------------------------------------- shared pieces
def test_damped_factor_solves_several_right_hand_sides_and_falls_back():
    jtj = A_LIN.T @ A_LIN
    d = np.array([1.0, 2.0, 3.0, 4.0])
    factor = factor_damped(jtj, 0.5, d)
    assert factor.cholesky
    rhs = np.stack([B_LIN[:4], np.arange(4.0)])
    for b in rhs:
        np.testing.assert_allclose(factor.solve(b), np.linalg.solve(jtj + 0.5 * np.diag(d), b))
    np.testing.assert_array_equal(
        solve_damped(jtj, B_LIN[:4], 0.5, d), factor_damped(jtj, 0.5, d).solve(-B_LIN[:4])
    )
    # rank-deficient with μ = 0: Cholesky fails, the minimum-norm solution is returned
    a = np.column_stack([A_LIN[:, :2], A_LIN[:, :2].sum(axis=1)])
    singular = factor_damped(a.T @ a, 0.0)
    g = a.T @ B_LIN
    np.testing.assert_allclose(
        singular.solve(-g), -np.linalg.pinv(a.T @ a) @ g, rtol=1e-8, atol=1e-12
    )


def test_damping_rule_updates():
    matlab = DampingRule("matlab", 1e-3)
    assert matlab.update(True) == pytest.approx(1e-4) and matlab.update(False) == pytest.approx(
        1e-3
    )
    floor = DampingRule("matlab", 1e-20)
    assert floor.update(True) == 1e-20
    delayed = DampingRule("delayed", 1.0)
    assert delayed.update(True) == pytest.approx(1 / 3) and delayed.update(False) == pytest.approx(
        2 / 3
    )
    nielsen = DampingRule("nielsen", 1.0)
    assert nielsen.update(True, 0.5) == 1.0  # 1 − (2ρ − 1)³ = 1 at ρ = ½
    assert nielsen.update(True, 0.25) == pytest.approx(1.125)  # 1 − (−½)³
    nielsen.update(False)
    nielsen.update(False)
    assert nielsen.mu == pytest.approx(1.125 * 2 * 4) and nielsen.nu == 8.0
    capped = DampingRule("matlab", 1e9, mu_ceiling=1e10)
    capped.update(False)
    assert not capped.exhausted
    capped.update(False)
    assert capped.exhausted


def test_geodesic_acceleration_reuses_the_factor_and_applies_the_bound():
    jtj = A_LIN.T @ A_LIN
    factor = factor_damped(jtj, 1.0)
    v = np.array([1.0, -2.0, 0.5, 0.0])
    rhs = np.array([0.3, 0.1, -0.2, 0.4])
    geo = geodesic_acceleration(factor, v, rhs, 0.75)
    a = -np.linalg.solve(jtj + np.eye(4), rhs)
    np.testing.assert_allclose(geo.acceleration, a)
    np.testing.assert_allclose(geo.step, v + 0.5 * a)
    assert geo.ratio == pytest.approx(2 * np.linalg.norm(a) / np.linalg.norm(v))
    assert geo.usable == (geo.ratio <= 0.75)
    assert geodesic_acceleration(factor, v, rhs, 0.999 * geo.ratio).usable is False
    assert geodesic_acceleration(factor, v, rhs, 1.001 * geo.ratio).usable is True
    assert geodesic_acceleration(factor, np.zeros(4), rhs, 1e300).usable is False


def test_tiny_geodesic_alpha_rejects_every_trial():
    # no acceleration passes 2‖a‖/‖v‖ <= α: only geodesic probes are evaluated, μ grows ×10
    # from 1e-3 until it exceeds 1e10 (14 values), and the solver stops where it started
    result = levenberg_marquardt(
        rosenbrock,
        [-1.2, 1.0],
        rosenbrock_jac,
        damping="matlab",
        scaling="identity",
        geodesic=True,
        geodesic_alpha=1e-300,
    )
    assert result.status == LMStatus.MU_MAX and result.nit == 0
    assert result.nfev == 1 + 14
    np.testing.assert_array_equal(result.x, [-1.2, 1.0])


def test_batched_damped_solve_equals_member_by_member_solves() -> None:
    from agvtrack.optim.linalg import DampedFactor, solve_damped_batch

    rng = np.random.default_rng(3)
    jac = rng.standard_normal((4, 20, 6))
    jtj = np.einsum("bri,brj->bij", jac, jac)
    jtj[2] = np.outer(jac[2, 0], jac[2, 0])  # rank one: needs the fallback with mu = 0
    rhs = rng.standard_normal((4, 6))
    mu = np.array([1e-3, 1.0, 0.0, 1e3])
    x = solve_damped_batch(jtj, rhs, mu)
    for b in range(4):
        expected = DampedFactor(jtj[b], mu[b]).solve(rhs[b])
        np.testing.assert_allclose(x[b], expected, rtol=1e-9, atol=1e-12)
    healthy = solve_damped_batch(jtj[[0, 1, 3]], rhs[[0, 1, 3]], mu[[0, 1, 3]])
    for k, b in enumerate((0, 1, 3)):
        exact = np.linalg.solve(jtj[b] + mu[b] * np.eye(6), rhs[b])
        np.testing.assert_allclose(healthy[k], exact, rtol=1e-10)
