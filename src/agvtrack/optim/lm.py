"""Levenberg–Marquardt for nonlinear least squares ``min ½‖r(x)‖²``.

One solver serves both network training (MATLAB ``trainlm`` behaviour by default) and general
curve fitting (Marquardt scaling with Nielsen's damping rule, optionally with Transtrum's geodesic
acceleration). The work per iteration is one Jacobian ``J``, one product ``JᵀJ`` and, per trial
step, one ``n × n`` Cholesky solve and one residual evaluation.

See ``docs/optim.md`` for the user guide and the NIST StRD scores.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from enum import IntEnum
from numbers import Integral, Real
from typing import Any, ClassVar

import numpy as np

from agvtrack._validate import (
    NONE,
    ArrayLike,
    Boolean,
    Callable_,
    InstanceOf,
    Interval,
    Rule,
    StrOptions,
    check_constraints,
    check_fields,
)
from agvtrack.errors import ConfigError
from agvtrack.optim.linalg import DampedFactor, factor_damped
from agvtrack.optim.threads import blas_threads

__all__ = [
    "DAMPING_RULES",
    "SCALINGS",
    "TRAINLM",
    "DampingRule",
    "damped_trials",
    "GeodesicAcceleration",
    "geodesic_acceleration",
    "LMHistory",
    "LMIteration",
    "LMResult",
    "LMStatus",
    "LM_CONSTRAINTS",
    "SolverOptions",
    "finite_difference_jacobian",
    "levenberg_marquardt",
]

DAMPING_RULES = ("matlab", "nielsen", "delayed")
#: Options of :func:`levenberg_marquardt` that select MATLAB ``trainlm``'s iteration (its μ rule,
#: no scaling, no acceleration) instead of the general solver's robust defaults.
TRAINLM: dict[str, Any] = {"damping": "matlab", "scaling": "identity", "geodesic": False}
SCALINGS = ("identity", "marquardt", "marquardt-current")

_EPS = np.finfo(float).eps
#: Default relative finite-difference step: optimal order for central differences.
DEFAULT_FD_STEP = _EPS ** (1.0 / 3.0)

# Per-rule default (decrease, increase) factors for the multiplicative rules.
_FACTORS = {"matlab": (0.1, 10.0), "delayed": (1.0 / 3.0, 2.0)}


class DampingRule:
    """The μ update of Levenberg–Marquardt, shared by :func:`levenberg_marquardt` and
    :func:`agvtrack.nn.train`.

    A trial step is accepted when it lowers the cost (that decision is the caller's); the rule
    then only decides the next μ.

    * ``"matlab"`` (MATLAB ``trainlm``): μ ← max(μ·dec, floor) on accept (dec = 0.1), μ ← μ·inc
      on reject (inc = 10).
    * ``"delayed"`` (delayed gratification, Transtrum & Sethna): the same with dec = 1/3,
      inc = 2; the unequal factors stop μ from cycling.
    * ``"nielsen"``: with the gain ratio ρ = actual / predicted reduction, on accept
      μ ← max(μ·max(1/3, 1 − (2ρ − 1)³), floor), ν ← 2; on reject μ ← μν, ν ← 2ν.

    Parameters
    ----------
    rule : {"matlab", "delayed", "nielsen"}
        The rule.
    mu : float
        Initial μ (> 0).
    mu_dec, mu_inc : float, optional
        Decrease (in (0, 1)) and increase (> 1) factors of ``"matlab"`` and ``"delayed"``; the
        rule's defaults when omitted. Must be omitted for ``"nielsen"``.
    mu_floor, mu_ceiling : float
        μ never drops below ``mu_floor``; :attr:`exhausted` is true once μ exceeds
        ``mu_ceiling``.
    names : tuple of str
        Option names used in error messages for ``(mu_dec, mu_inc)``.

    Attributes
    ----------
    mu : float
        Current damping factor.
    nu : float
        Nielsen's growth factor ν (2 after every accepted step).
    dec, inc : float
        The resolved factors (0 for ``"nielsen"``).
    """

    def __init__(
        self,
        rule: str,
        mu: float,
        *,
        mu_dec: float | None = None,
        mu_inc: float | None = None,
        mu_floor: float = 1e-20,
        mu_ceiling: float = 1e10,
        names: tuple[str, str] = ("mu_dec", "mu_inc"),
    ) -> None:
        if rule not in DAMPING_RULES:
            raise ConfigError("damping", rule, f"one of {DAMPING_RULES}")
        if rule == "nielsen":
            if mu_inc is not None or mu_dec is not None:
                raise ConfigError(
                    "/".join(reversed(names)),
                    (mu_inc, mu_dec),
                    "None with damping='nielsen' (ρ-based rule)",
                )
            dec = inc = 0.0
        else:
            dec, inc = _FACTORS[rule]
            dec = dec if mu_dec is None else float(mu_dec)
            inc = inc if mu_inc is None else float(mu_inc)
            if not (0.0 < dec < 1.0):
                raise ConfigError(names[0], mu_dec, "a number in (0, 1)")
            if not (np.isfinite(inc) and inc > 1.0):
                raise ConfigError(names[1], mu_inc, "a finite number > 1")
        self.rule = rule
        self.dec = dec
        self.inc = inc
        self.mu = float(mu)
        self.nu = 2.0
        self.mu_floor = float(mu_floor)
        self.mu_ceiling = float(mu_ceiling)

    @property
    def needs_ratio(self) -> bool:
        """Whether :meth:`update` uses the gain ratio (only ``"nielsen"``)."""
        return self.rule == "nielsen"

    @property
    def exhausted(self) -> bool:
        """True once μ exceeds the ceiling (no further trial should be made)."""
        return not (self.mu <= self.mu_ceiling)

    def update(self, accepted: bool, rho: float = math.nan) -> float:
        """Update μ after a trial step and return the new μ.

        Parameters
        ----------
        accepted : bool
            Whether the trial lowered the cost and was taken.
        rho : float
            Gain ratio of the trial (used by ``"nielsen"`` only; a non-finite ratio of an
            accepted step counts as a very good one, μ ÷ 3).
        """
        if self.rule == "nielsen":
            if accepted:
                factor = 1.0 - (2.0 * rho - 1.0) ** 3 if np.isfinite(rho) else 1.0 / 3.0
                self.mu = max(self.mu * max(1.0 / 3.0, factor), self.mu_floor)
                self.nu = 2.0
            else:
                self.mu *= self.nu
                self.nu *= 2.0
        elif accepted:
            self.mu = max(self.mu * self.dec, self.mu_floor)
        else:
            self.mu *= self.inc
        return self.mu

    @classmethod
    def members(cls, rule: str, mu: np.ndarray, **kwargs: Any) -> DampingRule:
        """One μ per member of a batch of independent problems (the online trainer's networks).

        ``mu`` (and ``nu``) are arrays of shape ``(B,)``; use :meth:`update_members` and
        :meth:`active` instead of :meth:`update` and :attr:`exhausted`. Options as the
        constructor.
        """
        out = cls(rule, 1.0, **kwargs)
        out.mu = np.array(mu, dtype=float).reshape(-1)
        out.nu = np.full(out.mu.shape, 2.0)
        return out

    def active(self) -> np.ndarray:
        """Per member: μ is still within the ceiling (a further trial may be made)."""
        return np.asarray(self.mu) <= self.mu_ceiling

    def update_members(
        self, members: np.ndarray, accepted: np.ndarray, rho: np.ndarray | None = None
    ) -> None:
        """:meth:`update` of the members ``members`` (indices), each with its own outcome.

        Parameters
        ----------
        members : ndarray of int, shape (k,)
            Which members made a trial.
        accepted : ndarray of bool, shape (k,)
            Whether each one's trial was accepted.
        rho : ndarray, shape (k,), optional
            Gain ratios (``"nielsen"`` only).
        """
        good = members[accepted]
        bad = members[~accepted]
        mu = self.mu
        if self.rule == "nielsen":
            ratio = np.full(members.shape, np.nan) if rho is None else np.asarray(rho, float)
            r = ratio[accepted]
            with np.errstate(invalid="ignore"):
                factor = np.where(np.isfinite(r), 1.0 - (2.0 * r - 1.0) ** 3, 1.0 / 3.0)
            mu[good] = np.maximum(mu[good] * np.maximum(1.0 / 3.0, factor), self.mu_floor)
            self.nu[good] = 2.0
            mu[bad] = mu[bad] * self.nu[bad]
            self.nu[bad] *= 2.0
        else:
            mu[good] = np.maximum(mu[good] * self.dec, self.mu_floor)
            mu[bad] = mu[bad] * self.inc


def damped_trials(
    rule: DampingRule,
    trial: Callable[[float], tuple[bool, float]],
    should_stop: Callable[[], bool] | None = None,
) -> bool:
    """The inner loop of one Levenberg–Marquardt iteration: trial steps until one is accepted.

    ``trial(mu)`` solves the damped system at ``mu``, evaluates the step and returns
    ``(accepted, rho)`` (``rho``, the gain ratio, is read by ``"nielsen"`` only). After each
    trial ``rule`` updates μ; the loop ends at the first accepted trial, once μ exceeds the
    rule's ceiling, or after a rejected trial when ``should_stop()`` is true (the general
    solver's step and cost tests). Used by :func:`levenberg_marquardt` and by the training
    algorithms of :mod:`agvtrack.nn.algorithms`; a ``trial`` may raise to leave the loop (the
    general solver's evaluation budget).

    Returns
    -------
    bool
        Whether a trial was accepted (``rule.mu`` is then the μ after the accepting update).
    """
    while not rule.exhausted:
        accepted, rho = trial(rule.mu)
        rule.update(accepted, rho)
        if accepted:
            return True
        if should_stop is not None and should_stop():
            return False
    return False


@dataclass(frozen=True)
class GeodesicAcceleration:
    """Outcome of :func:`geodesic_acceleration`.

    Attributes
    ----------
    step : ndarray, shape (n,)
        ``v + a/2``, the trial step.
    acceleration : ndarray, shape (n,)
        ``a``.
    ratio : float
        ``2‖a‖/‖v‖`` (D^½-weighted norms); ``inf`` when ``v = 0`` or ``a`` is not finite.
    usable : bool
        ``ratio <= alpha``: the trial may be evaluated; otherwise it counts as rejected.
    """

    step: np.ndarray
    acceleration: np.ndarray
    ratio: float
    usable: bool


def geodesic_acceleration(
    factor: DampedFactor,
    velocity: np.ndarray,
    jt_rvv: np.ndarray,
    alpha: float,
    weights: np.ndarray | None = None,
) -> GeodesicAcceleration:
    """Transtrum's geodesic acceleration of one trial, reusing the step's factorisation.

    With the LM velocity ``v = −(A + μD)⁻¹ g`` and the second directional derivative of the
    residuals along it, ``r_vv ≈ (2/h)[(r(x + hv) − r(x))/h − Jv]``, the acceleration is
    ``a = −(A + μD)⁻¹ Jᵀ r_vv`` and the trial step ``v + a/2``, usable only if
    ``2‖a‖/‖v‖ <= alpha``. ``Jᵀ r_vv`` can be formed as ``(2/h)[Jᵀ(r(x + hv) − r(x))/h − Av]``,
    one product with ``Jᵀ`` instead of two with ``J``.

    Parameters
    ----------
    factor : DampedFactor
        Factorisation of ``A + μD`` used for the velocity (no second factorisation is made).
    velocity : ndarray, shape (n,)
        ``v``.
    jt_rvv : ndarray, shape (n,)
        ``Jᵀ r_vv`` in the same units as the gradient that gave ``v``.
    alpha : float
        Acceptance bound α (> 0; Transtrum: 0.75).
    weights : ndarray, shape (n,), optional
        D of the norms (Marquardt scaling); plain Euclidean norms when omitted.

    Returns
    -------
    GeodesicAcceleration
    """
    accel = factor.solve(-jt_rvv)
    if weights is None:
        vnorm = math.sqrt(float(velocity @ velocity))
        anorm = math.sqrt(float(accel @ accel))
    else:
        vnorm = math.sqrt(float(velocity * velocity @ weights))
        anorm = math.sqrt(float(accel * accel @ weights))
    finite = vnorm > 0 and math.isfinite(anorm)
    ratio = 2.0 * anorm / vnorm if finite else math.inf
    usable = bool(finite and 2.0 * anorm <= alpha * vnorm)
    return GeodesicAcceleration(
        step=velocity + 0.5 * accel, acceleration=accel, ratio=ratio, usable=usable
    )


class _OutOfBudget(Exception):
    """Raised inside a trial when ``max_nfev`` leaves no evaluation for it."""


class LMStatus(IntEnum):
    """Why the solver stopped. Positive values mean a convergence test was met."""

    GTOL = 1
    FTOL = 2
    XTOL = 3
    ZERO_RESIDUAL = 4
    MAX_ITER = 0
    MAX_NFEV = -1
    MU_MAX = -2
    NONFINITE_JACOBIAN = -3
    CALLBACK = -4
    NONFINITE_COST = -5
    LINALG_ERROR = -6


_MESSAGES = {
    LMStatus.GTOL: "gradient test met: max_j |J_jᵀr| / (‖J_j‖ ‖r‖) <= gtol",
    LMStatus.FTOL: "cost test met: actual and predicted relative reductions <= ftol",
    LMStatus.XTOL: "step test met: ‖D^½ Δ‖ <= xtol (xtol + ‖D^½ x‖)",
    LMStatus.ZERO_RESIDUAL: "residual is exactly zero",
    LMStatus.MAX_ITER: "maximum number of iterations (max_iter) reached",
    LMStatus.MAX_NFEV: "maximum number of function evaluations (max_nfev) reached",
    LMStatus.MU_MAX: "damping factor mu exceeded mu_max without reducing the cost",
    LMStatus.NONFINITE_JACOBIAN: "the Jacobian contains non-finite values at the current point",
    LMStatus.CALLBACK: "stopped by the callback",
    LMStatus.NONFINITE_COST: (
        "the cost ½‖r‖² or the normal equations JᵀJ, Jᵀr overflow (are not finite) at the "
        "current point; rescale the residuals or the parameters"
    ),
    LMStatus.LINALG_ERROR: "the damped normal equations could not be solved",
}


@dataclass(frozen=True)
class LMHistory:
    """Per-iteration record; entry 0 is the starting point, entry k the point after iteration k.

    Attributes
    ----------
    cost : ndarray, shape (nit + 1,)
        ½‖r‖² at the accepted point.
    mu : ndarray, shape (nit + 1,)
        Damping factor that the next iteration starts from.
    gradient_norm : ndarray, shape (nit + 1,)
        ‖Jᵀr‖₂, the Euclidean norm of the gradient of the cost.
    nfev : ndarray, shape (nit + 1,)
        Cumulative residual evaluations (finite-difference ones included).
    """

    cost: np.ndarray
    mu: np.ndarray
    gradient_norm: np.ndarray
    nfev: np.ndarray


@dataclass(frozen=True)
class LMIteration:
    """What the callback receives after each iteration (arrays are copies)."""

    nit: int
    x: np.ndarray
    cost: float
    mu: float
    gradient_norm: float
    nfev: int


@dataclass(frozen=True)
class LMResult:
    """Outcome of :func:`levenberg_marquardt`.

    Attributes
    ----------
    x : ndarray, shape (n,)
        Final parameters.
    cost : float
        ½‖r(x)‖².
    fun : ndarray, shape (m,)
        Residuals r(x).
    jac : ndarray, shape (m, n)
        Jacobian at ``x`` (stale only after a ``MAX_NFEV`` or ``NONFINITE_JACOBIAN`` stop).
    grad : ndarray, shape (n,)
        Jᵀr, the gradient of ``cost``.
    nit, nfev, njev : int
        Iterations (each one Jacobian plus the trial steps until one is accepted), residual
        evaluations (including those of the finite-difference Jacobian), Jacobian evaluations.
    mu : float
        Final damping factor.
    success : bool
        True when a convergence test was met (``status > 0``).
    status : LMStatus
        Stop reason (an ``int``).
    message : str
        Human-readable stop reason.
    history : LMHistory
        Per-iteration cost, μ and gradient norm.
    """

    x: np.ndarray
    cost: float
    fun: np.ndarray
    jac: np.ndarray
    grad: np.ndarray
    nit: int
    nfev: int
    njev: int
    mu: float
    success: bool
    status: LMStatus
    message: str
    history: LMHistory


def finite_difference_jacobian(
    fun: Callable[..., Any],
    x: np.ndarray,
    *,
    step: float | np.ndarray | None = None,
    typical: np.ndarray | None = None,
    args: Sequence[Any] = (),
    vectorized: bool = False,
) -> np.ndarray:
    """Central-difference Jacobian of ``fun`` at ``x``.

    The step of parameter j is ``h_j = step_j · max(|x_j|, typical_j)``, rounded so that
    ``x_j ± h_j`` are exactly representable; the truncation error is O(h²) and the round-off
    error O(eps/h), balanced by the default relative step eps^(1/3) ≈ 6.1e-6 (about 10 correct
    digits for smooth residuals). The step is relative to each parameter's own magnitude, so
    parameters of very different scales (NIST Hahn1: 1 down to 1e-7) each get a sensible step.

    Parameters
    ----------
    fun : callable
        ``fun(x, *args) -> (m,)``; with ``vectorized=True`` ``fun(X, *args) -> (k, m)`` for
        ``X`` of shape ``(k, n)`` (all 2n perturbed points are evaluated in one call).
    x : ndarray, shape (n,)
        Point of evaluation.
    step : float or ndarray of shape (n,), optional
        Relative step(s); default eps^(1/3).
    typical : ndarray, shape (n,), optional
        Typical magnitudes, used when |x_j| is smaller. Default: 0 for non-zero x_j (the step
        is purely relative) and 1 where x_j = 0.
    args : sequence
        Extra arguments of ``fun``.
    vectorized : bool
        Whether ``fun`` accepts a batch of points.

    Returns
    -------
    ndarray, shape (m, n)
    """
    x = np.asarray(x, dtype=float)
    n = x.size
    rel = DEFAULT_FD_STEP if step is None else np.asarray(step, dtype=float)
    if typical is None:
        typ = np.where(x != 0.0, 0.0, 1.0)
    else:
        typ = np.asarray(typical, dtype=float)
    h = rel * np.maximum(np.abs(x), typ)
    x_plus = x + h
    x_minus = x - h
    width = x_plus - x_minus
    points = np.concatenate(
        [np.where(np.eye(n, dtype=bool), x_plus, x), np.where(np.eye(n, dtype=bool), x_minus, x)]
    )
    if vectorized:
        values = np.asarray(fun(points, *args), dtype=float)
    else:
        values = np.stack([np.asarray(fun(p, *args), dtype=float) for p in points])
    return (values[:n] - values[n:]).T / width


_NONNEGATIVE = Interval(Real, 0, None, closed="left")
_POSITIVE = Interval(Real, 0, None, closed="neither")
_POSITIVE_OR_INF = Interval(Real, 0, None, closed="neither", allow_inf=True)


@dataclass(frozen=True)
class SolverOptions:
    """The validated options of one :func:`levenberg_marquardt` run (see it for their meaning).

    Every field is checked at construction against :attr:`CONSTRAINTS`
    (:func:`agvtrack._validate.check_fields`), with the cross-field rules (``mu_max > mu_min``,
    no factors with ``"nielsen"``), so the solver never sees a bad value.

    Raises
    ------
    ConfigError
        Naming the first bad field.
    """

    damping: str = "nielsen"
    scaling: str = "marquardt"
    geodesic: bool = True
    mu0: float | None = None
    mu_inc: float | None = None
    mu_dec: float | None = None
    mu_min: float = 1e-20
    mu_max: float = 1e10
    tau: float = 1e-3
    ftol: float = 1e-15
    xtol: float = 1e-12
    gtol: float = 1e-12
    max_iter: int = 1000
    max_nfev: int | None = None
    fd_step: Any = None
    vectorized: bool = False
    geodesic_step: float = 0.1
    geodesic_alpha: float = 0.75

    CONSTRAINTS: ClassVar[dict[str, Rule]] = {
        "damping": StrOptions(DAMPING_RULES),
        "scaling": StrOptions(SCALINGS),
        "geodesic": Boolean(),
        "mu0": (_POSITIVE, NONE),
        "mu_inc": (Interval(Real, 1, None, closed="neither"), NONE),
        "mu_dec": (Interval(Real, 0, 1, closed="neither"), NONE),
        "mu_min": _NONNEGATIVE,
        "mu_max": _POSITIVE_OR_INF,
        "tau": _POSITIVE,
        "ftol": _NONNEGATIVE,
        "xtol": _NONNEGATIVE,
        "gtol": _NONNEGATIVE,
        "max_iter": Interval(Integral, 0, None, closed="left"),
        "max_nfev": (Interval(Integral, 1, None, closed="left"), NONE),
        # the shape (scalar or (n,)) and the values are checked against x0 by the solver
        "fd_step": (_POSITIVE, ArrayLike("finite relative step(s) > 0, scalar or (n,)"), NONE),
        "vectorized": Boolean(),
        "geodesic_step": _POSITIVE,
        "geodesic_alpha": _POSITIVE_OR_INF,
    }

    def __post_init__(self) -> None:
        check_fields(self, self.CONSTRAINTS)
        if not self.mu_max > self.mu_min:
            raise ConfigError("mu_max", self.mu_max, f"a number > mu_min = {self.mu_min}")
        DampingRule(self.damping, 1.0, mu_dec=self.mu_dec, mu_inc=self.mu_inc)  # nielsen: none


#: What :func:`levenberg_marquardt` accepts, parameter by parameter.
LM_CONSTRAINTS: dict[str, Rule] = {
    "fun": Callable_(),
    "x0": ArrayLike("a finite 1-D array of numbers"),
    "jac": (Callable_(), NONE),
    **SolverOptions.CONSTRAINTS,
    "args": InstanceOf(Iterable, "a sequence of extra arguments"),
    "callback": (Callable_(), NONE),
    "threads": (Interval(Integral, 1, None, closed="left"), NONE),
}


def levenberg_marquardt(
    fun: Callable[..., Any],
    x0: Any,
    jac: Callable[..., Any] | None = None,
    *,
    damping: str = "nielsen",
    scaling: str = "marquardt",
    geodesic: bool = True,
    mu0: float | None = None,
    mu_inc: float | None = None,
    mu_dec: float | None = None,
    mu_min: float = 1e-20,
    mu_max: float = 1e10,
    tau: float = 1e-3,
    ftol: float = 1e-15,
    xtol: float = 1e-12,
    gtol: float = 1e-12,
    max_iter: int = 1000,
    max_nfev: int | None = None,
    fd_step: float | np.ndarray | None = None,
    vectorized: bool = False,
    geodesic_step: float = 0.1,
    geodesic_alpha: float = 0.75,
    args: Sequence[Any] = (),
    callback: Callable[[LMIteration], Any] | None = None,
    threads: int | None = 1,
) -> LMResult:
    """Minimise ``½‖r(x)‖²`` by Levenberg–Marquardt.

    Each iteration evaluates the Jacobian ``J`` once, forms ``A = JᵀJ`` and ``g = Jᵀr``, then
    solves ``(A + μD)Δ = −g`` (Cholesky, eigen-decomposition fallback) for trial steps until one
    reduces the cost, adapting μ by the chosen damping rule.

    Parameters
    ----------
    fun : callable
        Residuals ``fun(x, *args) -> array of shape (m,)``. With ``vectorized=True`` it must
        accept a batch ``X`` of shape ``(k, n)`` and return ``(k, m)``.
    x0 : array_like, shape (n,)
        Starting point; must be finite.
    jac : callable, optional
        ``jac(x, *args) -> (m, n)`` (not vectorized). Default: the solver's central-difference
        Jacobian (2n residual evaluations), see :func:`finite_difference_jacobian`.
    damping : {"nielsen", "matlab", "delayed"}
        How μ adapts. The defaults (``"nielsen"``, ``scaling="marquardt"``, ``geodesic=True``)
        are the robust configuration for general fitting; ``**TRAINLM`` selects MATLAB
        ``trainlm``'s rule without scaling or acceleration (what network training uses).

        * ``"matlab"`` (MATLAB ``trainlm``): μ0 = 1e-3; accept a step only if the cost
          drops, then μ ← max(μ·mu_dec, μ_min) with mu_dec = 0.1, else μ ← μ·mu_inc (10) and
          retry; stop when μ > mu_max = 1e10.
        * ``"nielsen"`` (default): gain ratio ρ = actual / predicted reduction; if ρ > 0 accept,
          μ ← μ·max(1/3, 1 − (2ρ − 1)³), ν ← 2; else μ ← μν, ν ← 2ν.
          μ0 = tau · max_j(A_jj / D_j).
        * ``"delayed"`` (delayed gratification, Transtrum & Sethna): accept if the cost drops and
          μ ← μ·mu_dec (1/3), else μ ← μ·mu_inc (2). μ0 as for ``"nielsen"``.
    scaling : {"marquardt", "marquardt-current", "identity"}
        Damping matrix D: Marquardt's ``diag(JᵀJ)``, kept as the running maximum over iterations
        (as MINPACK does) so the method is invariant to parameter scaling (default);
        ``"marquardt-current"``, ``diag(JᵀJ)`` at the current point only (forgets the scale of a
        far-away start: it reaches NIST MGH10 from Start 1 in about 1200 iterations, where the
        running maximum stalls, but misses BoxBOD and MGH17 from Start 1); or the identity
        (``trainlm``). Zero columns of J get D_j = 1. The norms of the ``xtol`` test and of the
        geodesic acceptance test are D^½-weighted.
    geodesic : bool
        Transtrum's geodesic acceleration (default on): with the velocity v = Δ, estimate the second
        directional derivative ``r_vv ≈ (2/h)[(r(x + hv) − r(x))/h − Jv]`` (h = geodesic_step,
        one extra residual evaluation per trial), the acceleration ``a = −(A + μD)⁻¹ Jᵀ r_vv``,
        and try ``v + a/2`` only if ``2‖a‖/‖v‖ <= geodesic_alpha``; otherwise the trial counts as
        rejected and μ grows.
    mu0 : float, optional
        Initial damping (> 0), overriding the rule's default.
    mu_inc, mu_dec : float, optional
        Increase (> 1) and decrease (in (0, 1)) factors of the ``"matlab"`` and ``"delayed"``
        rules.
    mu_min, mu_max : float
        Floor and ceiling of μ. For ``"matlab"`` they are absolute (1e-20 and 1e10 as in
        ``trainlm``); for the other rules they are relative to ``max_j(A_jj / D_j)`` at ``x0``,
        the natural unit of μ. Exceeding the ceiling stops with ``LMStatus.MU_MAX``.
    tau : float
        Factor of the ``"nielsen"``/``"delayed"`` initial damping.
    ftol : float
        Stop (``FTOL``) after a trial step whose actual relative reduction
        ``|Δcost| / cost`` and predicted relative reduction are both ``<= ftol`` (and ρ <= 2),
        as in MINPACK. The default 1e-15 is a few eps: the cost is then minimised to round-off.
        A trial whose predicted and actual reductions are both within min(ftol, 16 eps) of zero
        (below the round-off of the cost itself) is accepted before stopping, so the last
        Gauss–Newton step is not lost to noise in the cost.
    xtol : float
        Stop (``XTOL``) after a trial step with ``‖D^½Δ‖ <= xtol (xtol + ‖D^½x‖)``.
    gtol : float
        Stop (``GTOL``) when the largest cosine between the residual and a column of J,
        ``max_j |J_jᵀr| / (‖J_j‖ ‖r‖)``, is ``<= gtol`` (scale invariant, as in MINPACK).
        An absolute gradient test (``trainlm``'s ``min_grad``) is available through ``callback``
        and the ``gradient_norm`` it receives.
    max_iter : int
        Maximum number of iterations (Jacobian evaluations after the first).
    max_nfev : int, optional
        Stop (``MAX_NFEV``) before a trial evaluation once this many residual evaluations have
        been spent. A Jacobian in progress is completed, so ``nfev`` may exceed it by 2n.
    fd_step : float or ndarray of shape (n,), optional
        Relative step of the finite-difference Jacobian; default eps^(1/3).
    vectorized : bool
        ``fun`` takes a batch of points; the 2n points of a finite-difference Jacobian are then
        evaluated in one call.
    geodesic_step, geodesic_alpha : float
        h and α of the geodesic acceleration.
    args : sequence
        Extra arguments passed to ``fun`` and ``jac``.
    callback : callable, optional
        ``callback(LMIteration)`` after every iteration; a truthy return value stops the solver
        with ``LMStatus.CALLBACK``.
    threads : int or None
        BLAS threads while solving (``fun``, ``jac`` and ``callback`` included), see
        :func:`agvtrack.optim.threads.blas_threads`. The default 1 gives the same bits whatever
        ``OPENBLAS_NUM_THREADS`` is; more threads may help when ``JᵀJ`` is large (thousands of
        parameters); ``None`` leaves the environment's setting.

    Returns
    -------
    LMResult
        ``success`` is False, never an exception, when the cost or JᵀJ overflows
        (``LMStatus.NONFINITE_COST``) or the damped system cannot be solved (``LINALG_ERROR``).

    Raises
    ------
    ValueError
        If ``x0`` is not a finite 1-D array, ``fun`` does not return a finite 1-D array at
        ``x0``, ``jac`` returns the wrong shape or non-finite values at ``x0``, or an option is
        invalid (:class:`agvtrack.errors.ConfigError`, naming the option).
    """
    check_constraints(
        LM_CONSTRAINTS,
        {"fun": fun, "x0": x0, "jac": jac, "args": args, "callback": callback, "threads": threads},
    )
    # the fields of SolverOptions are the option parameters, in the same order
    options = SolverOptions(
        damping, scaling, geodesic, mu0, mu_inc, mu_dec, mu_min, mu_max, tau, ftol, xtol, gtol,
        max_iter, max_nfev, fd_step, vectorized, geodesic_step, geodesic_alpha,
    )  # fmt: skip
    with blas_threads(threads):
        return _solve(fun, x0, jac, tuple(args), callback, options)


def _start_point(x0: Any, fd_step: Any) -> np.ndarray:
    """``x0`` as a finite, non-empty 1-D float array; ``fd_step`` checked against its size."""
    x = np.array(x0, dtype=float)
    if x.ndim == 0:
        x = x.reshape(1)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"x0 must be a non-empty 1-D array; got shape {np.shape(x0)}")
    if not np.all(np.isfinite(x)):
        bad = np.flatnonzero(~np.isfinite(x))
        raise ValueError(f"x0 must be finite; got {x[bad].tolist()} at indices {bad.tolist()}")
    if fd_step is not None:
        try:
            fd_arr = np.broadcast_to(np.asarray(fd_step, dtype=float), (x.size,))
        except (TypeError, ValueError):
            fd_arr = np.full(x.size, np.nan)
        if not np.all(np.isfinite(fd_arr) & (fd_arr > 0)):
            raise ConfigError("fd_step", fd_step, "finite relative step(s) > 0, scalar or (n,)")
    return x


class _Problem:
    """The residuals and Jacobian of one run, with their evaluation counts and shape checks."""

    def __init__(
        self,
        fun: Callable[..., Any],
        jac: Callable[..., Any] | None,
        args: tuple[Any, ...],
        x0: np.ndarray,
        options: SolverOptions,
    ) -> None:
        self.fun = fun
        self.jac = jac
        self.args = args
        self.vectorized = options.vectorized
        self.fd_step = options.fd_step
        self.n = x0.size
        self.m = -1
        self.nfev = 0
        self.njev = 0
        self.typical = np.where(x0 != 0.0, 1e-3 * np.abs(x0), 1.0)

    def residual(self, point: np.ndarray) -> np.ndarray:
        """``r(point)``, shape ``(m,)`` (counted)."""
        m = self.m
        self.nfev += 1
        if self.vectorized:
            out = np.asarray(self.fun(point[None, :], *self.args), dtype=float)
            if out.ndim != 2 or out.shape[0] != 1:
                raise ValueError(
                    f"vectorized fun must return shape (1, m) for one point; got {out.shape}"
                )
            out = out[0]
        else:
            out = np.asarray(self.fun(point, *self.args), dtype=float)
        if out.ndim != 1 or (m >= 0 and out.shape[0] != m):
            expected = f"({m},)" if m >= 0 else "(m,)"
            raise ValueError(f"fun must return a 1-D array of shape {expected}; got {out.shape}")
        return out

    def _batch_fun(self, points: np.ndarray, *fargs: Any) -> np.ndarray:
        self.nfev += points.shape[0]
        out = np.asarray(self.fun(points, *fargs), dtype=float)
        if out.shape != (points.shape[0], self.m):
            raise ValueError(
                f"vectorized fun must return shape ({points.shape[0]}, {self.m}); got {out.shape}"
            )
        return out

    def _point_fun(self, point: np.ndarray, *fargs: Any) -> np.ndarray:
        return self.residual(point)

    def jacobian(self, point: np.ndarray) -> np.ndarray:
        """``J(point)``, shape ``(m, n)``: ``jac``'s or central differences (counted)."""
        self.njev += 1
        if self.jac is None:
            out = finite_difference_jacobian(
                self._batch_fun if self.vectorized else self._point_fun,
                point,
                step=self.fd_step,
                typical=self.typical,
                args=self.args,
                vectorized=self.vectorized,
            )
        else:
            out = np.asarray(self.jac(point, *self.args), dtype=float)
        if out.shape != (self.m, self.n):
            raise ValueError(
                f"jac must return an array of shape ({self.m}, {self.n}); got {out.shape}"
            )
        return out


class _Iteration:
    """The state of the iteration (point, residuals, J, JᵀJ, Jᵀr, D, μ rule) and its steps."""

    def __init__(self, problem: _Problem, x: np.ndarray, options: SolverOptions) -> None:
        self.problem = problem
        self.options = options
        self.x = x
        r = problem.residual(x)
        problem.m = r.shape[0]
        if not np.all(np.isfinite(r)):
            bad = np.flatnonzero(~np.isfinite(r))
            raise ValueError(
                f"fun returned non-finite residuals at x0 (indices {bad[:10].tolist()}"
                f"{'...' if bad.size > 10 else ''}); the starting point must give finite "
                "residuals"
            )
        self.r = r
        self.cost = 0.5 * float(r @ r)
        self.J = problem.jacobian(x)
        if not np.all(np.isfinite(self.J)):
            raise ValueError(
                "the Jacobian at x0 contains non-finite values"
                + (
                    " (finite differences: fun is not finite near x0)"
                    if problem.jac is None
                    else ""
                )
            )
        self.A = self.J.T @ self.J
        self.g = self.J.T @ r
        diag_a = np.diag(self.A).copy()
        self.marquardt = options.scaling != "identity"
        self.D = np.where(diag_a > 0, diag_a, 1.0) if self.marquardt else np.ones(x.size)
        self.rule = self._damping_rule(diag_a)
        # relative round-off level of a cost evaluation, capped by ftol (see trial)
        self.noise = min(16.0 * _EPS, options.ftol)
        self.pending: LMStatus | None = None
        self.nit = 0
        self.history: dict[str, list[float]] = {
            "cost": [self.cost],
            "mu": [self.rule.mu],
            "gradient_norm": [float(np.linalg.norm(self.g))],
            "nfev": [problem.nfev],
        }

    def _damping_rule(self, diag_a: np.ndarray) -> DampingRule:
        """The μ rule with its initial μ; floor and ceiling in the rule's unit of μ."""
        opts = self.options
        if opts.damping == "matlab":
            unit = 1.0
            mu = 1e-3 if opts.mu0 is None else float(opts.mu0)
        else:
            ratio = diag_a / self.D
            unit = float(ratio.max()) if np.isfinite(ratio).all() and ratio.max() > 0 else 1.0
            mu = opts.tau * unit if opts.mu0 is None else float(opts.mu0)
        return DampingRule(
            opts.damping,
            mu,
            mu_dec=opts.mu_dec,
            mu_inc=opts.mu_inc,
            mu_floor=opts.mu_min * unit,
            mu_ceiling=float(opts.mu_max) * unit,
        )

    def finite(self) -> bool:
        """Whether the cost and the normal equations at the current point are finite."""
        return bool(
            math.isfinite(self.cost) and np.isfinite(self.A).all() and np.isfinite(self.g).all()
        )

    def dnorm(self, v: np.ndarray) -> float:
        return float(np.sqrt(v * v @ self.D)) if self.marquardt else float(np.linalg.norm(v))

    def converged(self) -> LMStatus | None:
        """The tests at the current point (J, A, g current), in order; ``None`` to go on."""
        if self.cost == 0.0:
            return LMStatus.ZERO_RESIDUAL
        col_norms = np.sqrt(np.maximum(np.diag(self.A), 0.0))
        rnorm = np.sqrt(2.0 * self.cost)
        nz = col_norms > 0
        g = self.g
        cosine = float(np.max(np.abs(g[nz]) / col_norms[nz]) / rnorm) if nz.any() else 0.0
        if cosine <= self.options.gtol:
            return LMStatus.GTOL
        if self.pending is not None:
            return self.pending
        if self.nit >= self.options.max_iter:
            return LMStatus.MAX_ITER
        return None

    def step(self, mu: float) -> np.ndarray | None:
        """The trial step at ``mu`` (with the geodesic acceleration); ``None`` if unusable."""
        opts = self.options
        problem = self.problem
        D = self.D if self.marquardt else None
        # one factorisation of A + μD serves the velocity and the acceleration
        factor = factor_damped(self.A, mu, D)
        step = factor.solve(-self.g)
        if not opts.geodesic:
            return step
        velocity = step
        if opts.max_nfev is not None and problem.nfev + 1 >= opts.max_nfev:
            raise _OutOfBudget
        h = opts.geodesic_step
        r_h = problem.residual(self.x + h * velocity)
        # Jᵀ r_vv with r_vv = (2/h)[(r(x + hv) − r(x))/h − Jv], by linearity:
        # one product with Jᵀ and one with the n × n matrix A instead of two with J
        jt_rvv = (2.0 / h) * ((self.J.T @ (r_h - self.r)) / h - self.A @ velocity)
        geo = geodesic_acceleration(factor, velocity, jt_rvv, opts.geodesic_alpha, D)
        return geo.step if geo.usable else None

    def trial(self, mu: float) -> tuple[bool, float]:
        """One trial step at ``mu``: evaluate, test, take it if accepted (see damped_trials)."""
        opts = self.options
        if opts.max_nfev is not None and self.problem.nfev >= opts.max_nfev:
            raise _OutOfBudget
        step = self.step(mu)
        if step is None:
            return False, -np.inf
        cost = self.cost
        x_new = self.x + step
        r_new = self.problem.residual(x_new)
        cost_new = 0.5 * float(r_new @ r_new)
        if not np.isfinite(cost_new):
            cost_new = np.inf
        pred = -float(self.g @ step + 0.5 * step @ (self.A @ step))
        if np.isfinite(cost_new):
            # ½(‖r‖² − ‖r + d‖²) = −(d·r + ½ d·d): exact to round-off in the
            # difference, where cost − cost_new would cancel below eps·cost
            d = r_new - self.r
            actred = -float(d @ self.r + 0.5 * (d @ d))
        else:
            actred = -np.inf
        rho = actred / pred if pred > 0 else (np.inf if actred > 0 else -np.inf)
        accepted = actred > 0
        noise = self.noise
        if not accepted and pred <= noise * cost and actred >= -noise * cost:
            # both reductions are below the round-off of the cost itself (and meet the ftol
            # test, so the solver stops here): the gain ratio is meaningless, so trust the
            # quadratic model, exact at this scale
            accepted = True
            rho = 1.0
        if abs(actred) <= opts.ftol * cost and 0 <= pred <= opts.ftol * cost and rho <= 2.0:
            self.pending = LMStatus.FTOL
        elif self.dnorm(step) <= opts.xtol * (opts.xtol + self.dnorm(self.x)):
            self.pending = LMStatus.XTOL
        if accepted:
            self.x, self.r, self.cost = x_new, r_new, cost_new
        return accepted, rho

    def refresh(self) -> LMStatus | None:
        """New J, A, g (and D) at the accepted point; a failure status if they are not finite."""
        self.nit += 1
        self.J = self.problem.jacobian(self.x)
        if not np.all(np.isfinite(self.J)):
            return LMStatus.NONFINITE_JACOBIAN
        self.A = self.J.T @ self.J
        self.g = self.J.T @ self.r
        if self.options.scaling == "marquardt":
            self.D = np.maximum(self.D, np.diag(self.A))
        elif self.options.scaling == "marquardt-current":
            diag_a = np.diag(self.A)
            self.D = np.where(diag_a > 0, diag_a, 1.0)
        gnorm = float(np.linalg.norm(self.g))
        for key, value in (
            ("cost", self.cost),
            ("mu", self.rule.mu),
            ("gradient_norm", gnorm),
            ("nfev", self.problem.nfev),
        ):
            self.history[key].append(value)
        if not self.finite():
            return LMStatus.NONFINITE_COST
        return None

    def report(self) -> LMIteration:
        """What the callback receives (copies)."""
        return LMIteration(
            nit=self.nit,
            x=self.x.copy(),
            cost=self.cost,
            mu=self.rule.mu,
            gradient_norm=self.history["gradient_norm"][-1],
            nfev=self.problem.nfev,
        )


def _iterate(it: _Iteration, callback: Callable[[LMIteration], Any] | None) -> tuple[LMStatus, str]:
    """Iterations until a test is met: ``(status, detail)``; ``detail`` is set only for
    :attr:`LMStatus.LINALG_ERROR` (the error's text)."""
    if not it.finite():
        return LMStatus.NONFINITE_COST, ""
    while True:
        status = it.converged()
        if status is not None:
            return status, ""
        try:
            if not damped_trials(it.rule, it.trial, lambda: it.pending is not None):
                return (LMStatus.MU_MAX if it.pending is None else it.pending), ""
        except _OutOfBudget:
            return LMStatus.MAX_NFEV, ""
        except np.linalg.LinAlgError as exc:
            return LMStatus.LINALG_ERROR, str(exc)
        status = it.refresh()
        if status is not None:
            return status, ""
        if callback is not None and callback(it.report()):
            return LMStatus.CALLBACK, ""


def _solve(
    fun: Callable[..., Any],
    x0: Any,
    jac: Callable[..., Any] | None,
    args: tuple[Any, ...],
    callback: Callable[[LMIteration], Any] | None,
    options: SolverOptions,
) -> LMResult:
    """The iteration of :func:`levenberg_marquardt` (options already validated)."""
    x = _start_point(x0, options.fd_step)
    problem = _Problem(fun, jac, args, x, options)
    # Trial points may overflow; non-finite trials are detected and rejected explicitly, and
    # an overflowing cost or JᵀJ ends the run with NONFINITE_COST.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        it = _Iteration(problem, x, options)
        status, detail = _iterate(it, callback)
    message = _MESSAGES[status] + (f": {detail}" if detail else "")
    history = LMHistory(**{key: np.array(values) for key, values in it.history.items()})
    return LMResult(
        x=it.x,
        cost=it.cost,
        fun=it.r,
        jac=it.J,
        grad=it.g,
        nit=it.nit,
        nfev=problem.nfev,
        njev=problem.njev,
        mu=it.rule.mu,
        success=status > 0 and math.isfinite(it.cost),
        status=status,
        message=message,
        history=history,
    )
