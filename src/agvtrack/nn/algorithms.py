"""One function per training algorithm of :func:`agvtrack.nn.train`: a single epoch each.

Every algorithm takes the :class:`Run` (the shared :class:`~agvtrack.nn.objective.Objective`,
the validated settings and the algorithm's own state) and the :class:`State` of the current
epoch, and returns the state after one epoch. The loop around them (stop tests, the training
record, the best network) is :func:`agvtrack.nn.train`'s, the same for all of them, as
``scipy.optimize.least_squares`` dispatches to ``trf``, ``dogbox`` and ``lm``.

The Levenberg–Marquardt family (``lm``, ``br``) uses the damping rule, the damped solve and the
geodesic acceleration of :mod:`agvtrack.optim.lm`, and the trial loop
:func:`agvtrack.optim.lm.damped_trials`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from agvtrack.nn.network import MLP, _fd_hessian
from agvtrack.nn.objective import Objective
from agvtrack.nn.options import AdamOptions, GDOptions, LMOptions, NewtonOptions
from agvtrack.optim.linalg import factor_damped, solve_damped
from agvtrack.optim.lm import DampingRule, damped_trials, geodesic_acceleration

__all__ = ["EPOCHS", "AlgorithmOptions", "Run", "State"]

GD_FAMILY = ("gd", "gdm", "gda", "gdx")

#: The options object of one algorithm family (:mod:`agvtrack.nn.options`).
AlgorithmOptions = LMOptions | GDOptions | AdamOptions | NewtonOptions


@dataclass
class State:
    """The network and its measures after an epoch."""

    theta: np.ndarray
    sse_out: np.ndarray = field(default_factory=lambda: np.zeros(0))
    perf: float = math.nan
    vperf: float = math.nan
    tperf: float = math.nan
    gradient: float = math.nan
    mu: float = math.nan
    je: np.ndarray | None = None
    jj: np.ndarray | None = None
    g: np.ndarray | None = None
    detail: str = ""

    def unchanged(self) -> State:
        """The state after an epoch that changed nothing (no accepted step)."""
        return replace(self, detail="")


class Run:
    """What the algorithms share in one :func:`~agvtrack.nn.train` call.

    Parameters
    ----------
    net : MLP
        The network being trained (its structure; the weights travel in :class:`State`).
    objective : Objective
        Data subsets and derivatives.
    algorithm : str
        One of :data:`agvtrack.nn.train.ALGORITHMS`.
    options : LMOptions, GDOptions, AdamOptions or NewtonOptions
        The algorithm family's options, its algorithm-dependent defaults resolved (μ, momentum,
        adaptive rate); the epoch function of the algorithm reads them.
    rule : DampingRule
        The μ rule of ``lm`` and ``br``.
    """

    def __init__(
        self,
        net: MLP,
        objective: Objective,
        algorithm: str,
        options: AlgorithmOptions,
        rule: DampingRule,
    ) -> None:
        self.net = net
        self.obj = objective
        self.options = options
        self.algorithm = algorithm
        self.rule = rule
        self.n_err = objective.n_err
        self.uses_jacobian = self.algorithm in ("lm", "br", "gauss-newton")
        self.uses_mu = self.algorithm in ("lm", "br")
        n_par = net.n_params
        self.lr: float = getattr(options, "lr", math.nan)
        self.velocity = np.zeros(n_par)
        self.adam_m = np.zeros(n_par)
        self.adam_v = np.zeros(n_par)
        self.br: dict[str, float] = {}
        self.n_fev = 0  # LM: training-set error evaluations outside the Jacobian passes

    def evaluate(self, theta: np.ndarray) -> State:
        """Performance (and the derivatives the algorithm needs) at ``theta``."""
        obj = self.obj
        st = State(theta=theta)
        if not np.isfinite(theta).all():
            st.sse_out = np.full(obj.m, math.nan)
            st.perf = st.vperf = st.tperf = st.gradient = math.nan
            return st
        with np.errstate(over="ignore", invalid="ignore"):
            if self.uses_jacobian:
                st.sse_out, st.je, st.jj = obj.jejj(theta)
                st.gradient = 2.0 * float(np.linalg.norm(st.je)) / self.n_err
            else:
                st.sse_out, g = obj.grad(theta)
                st.g = g / self.n_err
                st.gradient = float(np.linalg.norm(st.g))
            st.perf = float(st.sse_out @ obj.scale2) / self.n_err
            st.vperf = obj.mse(theta, 1)
            st.tperf = obj.mse(theta, 2)
        return st

    def start(self, theta: np.ndarray) -> State:
        """Epoch 0: the initial network, and the algorithm's initial state."""
        st = self.evaluate(theta)
        st.mu = self.options.mu if isinstance(self.options, LMOptions) else math.nan
        if self.algorithm == "br":
            _br_start(self, st)
        return st

    def extra_row(self) -> dict[str, float]:
        """The algorithm's own record columns for the current epoch."""
        if self.algorithm in GD_FAMILY:
            return {"lr": self.lr}
        if self.algorithm == "br":
            return dict(self.br)
        if self.algorithm == "lm":
            return {"nfev": self.n_fev}
        return {}

    def train_sse(self, theta: np.ndarray) -> float:
        """Training SSE in performance units at a trial point (overflow gives inf or NaN)."""
        with np.errstate(over="ignore", invalid="ignore"):
            return float(self.obj.sse_out(theta, 0) @ self.obj.scale2)


# ---------------------------------------------------------------------- Levenberg–Marquardt
#: One damped trial of the LM family at μ: ``(accepted, rho, candidate)`` (``candidate`` the
#: trial point, ``None`` where there is none; ``rho`` read by ``"nielsen"`` only).
Trial = Callable[[float], tuple[bool, float, np.ndarray | None]]


def _damped_epoch(run: Run, st: State, trial: Trial) -> tuple[State, np.ndarray | None]:
    """The trials of one LM-family epoch from ``st.mu`` (:func:`~agvtrack.optim.lm.damped_trials`
    with ``run.rule``): the state at the accepted point, or ``st`` unchanged, with the rule's
    final μ; and the accepted point (``None`` if no trial was accepted)."""
    rule = run.rule
    rule.mu = st.mu
    accepted: list[np.ndarray] = []

    def judged(mu: float) -> tuple[bool, float]:
        ok, rho, candidate = trial(mu)
        if ok:
            accepted.append(candidate)
        return ok, rho

    damped_trials(rule, judged)
    new = run.evaluate(accepted[0]) if accepted else st.unchanged()
    new.mu = rule.mu
    return new, accepted[0] if accepted else None


def lm_epoch(run: Run, st: State, epoch: int) -> State:
    """MATLAB ``trainlm``: trial steps ``(JᵀJ/N + μI)Δ = −Jᵀe/N`` until the MSE drops.

    With ``geodesic`` each trial is the velocity plus half Transtrum's acceleration; the damping
    rule (``trainlm``'s, delayed gratification or Nielsen's) decides μ after each trial.
    """
    opts = run.options
    assert isinstance(opts, LMOptions)
    theta = st.theta
    n_err = run.n_err
    # cost c = MSE/2: gradient je/N, Gauss–Newton matrix jj/N (MATLAB's scaling)
    jj_n = st.jj / n_err
    je_n = st.je / n_err
    neg_je_n = -je_n
    rule = run.rule

    def trial(mu: float) -> tuple[bool, float, np.ndarray | None]:
        # one factorisation per μ: the velocity and the acceleration share it
        factor = factor_damped(jj_n, mu)
        step = factor.solve(neg_je_n)
        if opts.geodesic:
            with np.errstate(over="ignore", invalid="ignore"):
                jt_rvv = run.obj.geodesic_rhs(theta, step, opts.geodesic_step, st.jj)
            run.n_fev += 1
            geo = geodesic_acceleration(factor, step, jt_rvv / n_err, opts.geodesic_alpha)
            if not geo.usable:
                return False, -math.inf, None
            step = geo.step
        candidate = theta + step
        perf2 = run.train_sse(candidate) / n_err
        run.n_fev += 1
        ok = perf2 < st.perf
        rho = -math.inf
        if rule.needs_ratio:
            pred = -float(je_n @ step + 0.5 * step @ (jj_n @ step))
            actred = 0.5 * (st.perf - perf2) if math.isfinite(perf2) else -math.inf
            rho = actred / pred if pred > 0 else (math.inf if ok else -math.inf)
        return ok, rho, candidate

    new, _ = _damped_epoch(run, st, trial)
    return new


def _br_start(run: Run, st: State) -> None:
    """MacKay's initial α, β (``trainbr``) and the objective gradient of epoch 0."""
    n_par = run.net.n_params
    ssw = float(st.theta @ st.theta)
    sse = float(st.sse_out @ run.obj.scale2)
    gam = float(n_par)
    beta = 1.0 if sse == 0 else (run.n_err - gam) / (2.0 * sse)
    if beta <= 0:
        beta = 1.0
    alpha = 1.0 if ssw == 0 else gam / (2.0 * ssw)
    run.br = {"alpha": alpha, "beta": beta, "gamma": gam, "ssw": ssw}
    run.br["objective"] = beta * sse + alpha * ssw
    st.gradient = 2.0 * float(np.linalg.norm(beta * st.je + alpha * st.theta))


def br_epoch(run: Run, st: State, epoch: int) -> State:
    """MATLAB ``trainbr``: LM on ``F = β·SSE + α·‖w‖²``, then MacKay's α, β re-estimation."""
    opts = run.options
    assert isinstance(opts, LMOptions)
    br = run.br
    n_par = run.net.n_params
    theta = st.theta
    alpha, beta = br["alpha"], br["beta"]
    lhs = beta * st.jj
    lhs[np.diag_indices(n_par)] += alpha
    rhs = beta * st.je + alpha * theta

    def trial(mu: float) -> tuple[bool, float, np.ndarray | None]:
        candidate = theta + solve_damped(lhs, rhs, mu)
        with np.errstate(over="ignore", invalid="ignore"):
            sse2 = run.train_sse(candidate)
            ssw2 = float(candidate @ candidate)
            f2 = beta * sse2 + alpha * ssw2
        return f2 < br["objective"], math.nan, candidate

    new, point = _damped_epoch(run, st, trial)
    if point is not None and run.rule.mu <= opts.mu_max:
        sse = float(new.sse_out @ run.obj.scale2)
        ssw = float(point @ point)
        hess = beta * new.jj
        hess[np.diag_indices(n_par)] += alpha
        try:
            trace_inv = float(np.trace(np.linalg.inv(hess)))
            gam = n_par - alpha * trace_inv
        except np.linalg.LinAlgError:
            gam = br["gamma"]
        alpha = 1.0 if ssw == 0 else gam / (2.0 * ssw)
        beta_new = 1.0 if sse == 0 else (run.n_err - gam) / (2.0 * sse)
        beta = beta_new if beta_new > 0 else beta
        br.update(alpha=alpha, beta=beta, gamma=gam, ssw=ssw)
        br["objective"] = beta * sse + alpha * ssw
    new.gradient = 2.0 * float(np.linalg.norm(br["beta"] * new.je + br["alpha"] * new.theta))
    return new


# ---------------------------------------------------------------------- Newton family
def gauss_newton_epoch(run: Run, st: State, epoch: int) -> State:
    """Pure Gauss–Newton ``Δ = −(JᵀJ)⁻¹Jᵀe`` (minimum-norm when singular), no step control."""
    step = solve_damped(st.jj / run.n_err, st.je / run.n_err, 0.0)
    return run.evaluate(st.theta + step)


def newton_epoch(run: Run, st: State, epoch: int) -> State:
    """Pure Newton ``Δ = −H⁻¹g`` with the finite-difference Hessian of the MSE."""
    obj = run.obj
    with np.errstate(over="ignore", invalid="ignore"):
        hess = _fd_hessian(run.net, obj.sets[0][0], obj.sets[0][1], obj.scale, st.theta)
        hess /= run.n_err
    try:
        if not np.all(np.isfinite(hess)):
            raise np.linalg.LinAlgError("non-finite Hessian")
        step = np.linalg.solve(hess, -st.g)
    except np.linalg.LinAlgError as exc:
        new = st.unchanged()
        new.detail = f"Newton step failed: {exc}"
        return new
    return run.evaluate(st.theta + step)


# ---------------------------------------------------------------------- first-order
def gradient_descent_epoch(run: Run, st: State, epoch: int) -> State:
    """``traingd`` with optional momentum (``traingdm``) and adaptive rate (``traingda``)."""
    opts = run.options
    assert isinstance(opts, GDOptions) and opts.momentum is not None
    momentum = opts.momentum
    direction = -st.g
    if momentum > 0:
        dx = momentum * run.velocity + (1.0 - momentum) * run.lr * direction
    else:
        dx = run.lr * direction
    candidate = st.theta + dx
    if not opts.adaptive_lr:
        run.velocity = dx
        return run.evaluate(candidate)
    perf2 = run.train_sse(candidate) / run.n_err
    if not perf2 / st.perf <= opts.max_perf_inc:
        run.lr *= opts.lr_dec
        run.velocity[:] = 0.0
        return st.unchanged()
    if perf2 < st.perf:
        run.lr *= opts.lr_inc
    run.velocity = dx
    return run.evaluate(candidate)


def adam_epoch(run: Run, st: State, epoch: int) -> State:
    """Full-batch Adam."""
    opts = run.options
    assert isinstance(opts, AdamOptions)
    b1, b2 = opts.adam_betas
    t_step = epoch + 1
    run.adam_m = b1 * run.adam_m + (1.0 - b1) * st.g
    run.adam_v = b2 * run.adam_v + (1.0 - b2) * st.g * st.g
    m_hat = run.adam_m / (1.0 - b1**t_step)
    v_hat = run.adam_v / (1.0 - b2**t_step)
    return run.evaluate(st.theta - run.lr * m_hat / (np.sqrt(v_hat) + opts.adam_eps))


#: algorithm name → its epoch
EPOCHS: dict[str, Callable[[Run, State, int], State]] = {
    "lm": lm_epoch,
    "br": br_epoch,
    "gauss-newton": gauss_newton_epoch,
    "newton": newton_epoch,
    **dict.fromkeys(GD_FAMILY, gradient_descent_epoch),
    "adam": adam_epoch,
}
