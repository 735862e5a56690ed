"""Beyond the paper: the two networks optimised by LM directly on closed-loop tracking residuals.

The residual vector of a weight vector θ (both networks' parameters, orientation first) is the
heading error, the speed error and optionally the position error of one simulated run on the
reference, sampled every ``subsample`` controller samples and weighted. Its Jacobian with respect
to all weights is taken by forward finite differences of the WHOLE simulation: one batched
:func:`agvtrack.sim.simulate` of ``1 + n_params`` members, member 0 with θ and member ``i`` with
θ + h_i e_i, every member running its own networks (per-member weights, see
:func:`agvtrack.control.neural.forward_members`). :func:`agvtrack.optim.levenberg_marquardt`
takes it as a user Jacobian. Diverged members (``on_divergence="flag"``) contribute a zero
column (no information along that weight); a diverged trial run gets a large constant residual,
so LM rejects the step and raises its damping.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agvtrack.control.neural import NeuralController
from agvtrack.errors import ConfigError
from agvtrack.optim.lm import levenberg_marquardt
from agvtrack.sim import SimResult, simulate
from agvtrack.trajectory import Reference
from agvtrack.vehicle import Vehicle

# Residual of a diverged run (per entry); the weighted errors of a working run are far smaller.
DIVERGED_RESIDUAL = 10.0


@dataclass
class ClosedLoopProblem:
    """Closed-loop residuals of a neural controller as a function of its weights.

    Parameters
    ----------
    controller : NeuralController
        Structure, features and the starting weights.
    vehicle : Vehicle
    reference : Reference
    duration : float
        Simulated horizon [s].
    subsample : int
        Use every ``subsample``-th sample of the error signals.
    heading_weight, speed_weight, position_weight : float
        Residual weights [1/rad, s/m, 1/m]; ``position_weight = 0`` leaves position out.
    voltage_limit : float, optional
        Actuator limit of the simulation [V].
    fd_step : float
        Relative forward-difference step: ``h_i = fd_step · max(1, |θ_i|)``.
    dt : float
        Simulation step [s].
    members_per_run : int, optional
        Simulate about this many members at once (>= 2): the Jacobian's ``1 + n_params``
        members then run in several simulations of equal size, each reduced to its residuals
        before the next, so that only one part's time series is held (their memory grows with
        the members; the residuals are a tenth of a series' samples at ``subsample = 10``).
        Each member runs its own law and plant, so the residuals are the same bits as in one
        run; a part never holds a member alone (a run of one member can differ from the same
        member in a batch in the last bit). ``None`` (the default): all in one. The counters
        count each batch of members as one simulation.
    """

    controller: NeuralController
    vehicle: Vehicle
    reference: Reference
    duration: float = 40.0
    subsample: int = 10
    heading_weight: float = 1.0
    speed_weight: float = 1.0
    position_weight: float = 0.0
    voltage_limit: float | None = None
    fd_step: float = 1e-6
    dt: float = 0.01
    members_per_run: int | None = None
    n_sims: int = field(default=0, init=False)
    n_members: int = field(default=0, init=False)
    n_diverged: int = field(default=0, init=False)
    sim_seconds: float = field(default=0.0, init=False)

    def __post_init__(self) -> None:
        # an infinite weight turns every residual non-finite, which the divergence guard below
        # would replace by a constant: LM would then see a zero Jacobian and report convergence
        for name in ("heading_weight", "speed_weight", "position_weight"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and np.isfinite(value) and value >= 0):
                raise ConfigError(f"closed_loop.{name}", value, "a finite number >= 0")
        if self.heading_weight == self.speed_weight == self.position_weight == 0:
            raise ConfigError("closed_loop.heading_weight", 0.0, "at least one residual weight > 0")
        for name in ("duration", "fd_step", "dt"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
                raise ConfigError(f"closed_loop.{name}", value, "a finite number > 0")
        if isinstance(self.subsample, bool) or not isinstance(self.subsample, int | np.integer):
            raise ConfigError("closed_loop.subsample", self.subsample, "an integer >= 1")
        if self.subsample < 1:
            raise ConfigError("closed_loop.subsample", self.subsample, "an integer >= 1")
        per_run = self.members_per_run
        if per_run is not None and (
            isinstance(per_run, bool) or not isinstance(per_run, int | np.integer) or per_run < 2
        ):
            raise ConfigError("closed_loop.members_per_run", per_run, "an integer >= 2 or None")

    def counters(self) -> dict[str, Any]:
        """The work done so far: ``n_sims``, ``n_members``, ``n_diverged``, ``sim_seconds``."""
        names = ("n_sims", "n_members", "n_diverged", "sim_seconds")
        return {name: getattr(self, name) for name in names}

    def run(self, theta: np.ndarray) -> SimResult:
        """Simulate ``theta`` of shape ``(B, n_params)`` (one member per row) in one run."""
        theta = np.atleast_2d(theta)
        result = self._simulate(theta)
        self.n_sims += 1
        self.n_members += theta.shape[0]
        return result

    def _simulate(self, theta: np.ndarray) -> SimResult:
        self.controller.set_member_params(theta)
        start = _time.perf_counter()
        try:
            result = simulate(
                self.vehicle,
                self.controller,
                self.reference,
                duration=self.duration,
                dt=self.dt,
                batch_size=theta.shape[0],
                voltage_limit=self.voltage_limit,
                on_divergence="flag",
            )
        finally:
            self.controller.set_member_params(None)
        self.sim_seconds += _time.perf_counter() - start
        return result

    def member_residuals(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Weighted residuals ``(B, m)`` of ``theta`` ``(B, n_params)`` and which members
        diverged ``(B,)``, simulated in parts of about ``members_per_run`` members (counted as
        one simulation)."""
        theta = np.atleast_2d(theta)
        batch = theta.shape[0]
        n_parts = 1
        if self.members_per_run is not None:
            n_parts = max(1, min(-(-batch // self.members_per_run), batch // 2))
        residuals, diverged = [], []
        for part in np.array_split(theta, n_parts):
            result = self._simulate(part)
            residuals.append(self.residuals_of(result))
            diverged.append(result.diverged)
            del result  # its time series, before the next part's
        self.n_sims += 1
        self.n_members += theta.shape[0]
        return np.concatenate(residuals), np.concatenate(diverged)

    def residuals_of(self, result: SimResult) -> np.ndarray:
        """Weighted residuals ``(B, m)`` of a result; diverged members get a large constant."""
        k = slice(None, None, self.subsample)
        parts = [self.heading_weight * result.heading_error[:, k]]
        parts.append(self.speed_weight * result.speed_error[:, k])
        if self.position_weight > 0:
            parts.append(self.position_weight * result.position_error[:, k])
        r = np.concatenate(parts, axis=1) / np.sqrt(parts[0].shape[1])
        bad = result.diverged | ~np.all(np.isfinite(r), axis=1)
        r[bad] = DIVERGED_RESIDUAL
        return r

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        """Residual vector ``(m,)`` of one weight vector."""
        result = self.run(np.asarray(theta, dtype=float)[None, :])
        r = self.residuals_of(result)[0]
        if result.diverged[0]:
            self.n_diverged += 1
        return r

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        """Forward-difference Jacobian ``(m, n_params)`` from ONE batched simulation (in parts
        of about ``members_per_run`` members)."""
        theta = np.asarray(theta, dtype=float)
        n = theta.size
        h = self.fd_step * np.maximum(1.0, np.abs(theta))
        members = np.tile(theta, (n + 1, 1))
        members[1 + np.arange(n), np.arange(n)] += h
        h = members[1 + np.arange(n), np.arange(n)] - theta  # the steps actually representable
        r, diverged = self.member_residuals(members)
        jac = (r[1:] - r[0]).T / h
        bad = diverged[1:]
        self.n_diverged += int(bad.sum())
        jac[:, bad] = 0.0
        if diverged[0]:
            jac[:] = 0.0
        return jac


@dataclass
class ClosedLoopOutcome:
    """Result of :func:`optimize_closed_loop`."""

    theta: np.ndarray
    cost: np.ndarray
    nit: int
    nfev: int
    message: str
    n_sims: int
    n_members: int
    n_diverged: int
    sim_seconds: float
    info: dict[str, Any]

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary: cost history, iterations, evaluations and simulation counts."""
        return {
            "cost": self.cost.tolist(),
            "iterations": self.nit,
            "nfev": self.nfev,
            "message": self.message,
            "simulations": self.n_sims,
            "simulated_members": self.n_members,
            "diverged_members": self.n_diverged,
            "n_params": int(self.theta.size),
        }


def optimize_closed_loop(
    problem: ClosedLoopProblem,
    theta0: np.ndarray,
    *,
    iterations: int = 4,
    max_nfev: int | None = None,
    damping: str = "nielsen",
    callback: Any = None,
) -> ClosedLoopOutcome:
    """Minimise ``½‖r(θ)‖²`` of ``problem`` by LM from ``theta0`` with the batched FD Jacobian.

    Parameters
    ----------
    problem : ClosedLoopProblem
    theta0 : ndarray, shape (n_params,)
    iterations : int
        LM iterations (Jacobians after the first).
    max_nfev : int, optional
        Limit on single-run residual evaluations (trial steps).
    damping : str
        Damping rule of :func:`agvtrack.optim.levenberg_marquardt`.
    callback : callable, optional
        Passed to the solver (called after every iteration).

    Raises
    ------
    ConfigError
        If ``theta0`` is not a finite vector of the controller's size, or its closed loop
        diverges (its residuals would be the constant of a diverged run, whose Jacobian is zero:
        LM would report the gradient test met without having fitted anything).
    """
    theta0 = np.asarray(theta0, dtype=float)
    n_params = problem.controller.n_params
    if theta0.shape != (n_params,) or not np.all(np.isfinite(theta0)):
        raise ConfigError("theta0", f"array of shape {theta0.shape}", f"{n_params} finite weights")
    diverged_before = problem.n_diverged
    problem.residuals(theta0)  # one single-member run: is the starting loop usable?
    if problem.n_diverged > diverged_before:
        raise ConfigError(
            "theta0", "weights whose closed loop diverges", "a starting controller that tracks"
        )
    result = levenberg_marquardt(
        problem.residuals,
        theta0,
        jac=problem.jacobian,
        damping=damping,
        # the iteration this experiment was designed with (one simulation per trial)
        scaling="identity",
        geodesic=False,
        max_iter=iterations,
        max_nfev=max_nfev,
        callback=callback,
    )
    return ClosedLoopOutcome(
        theta=result.x,
        cost=result.history.cost,
        nit=result.nit,
        nfev=result.nfev,
        message=result.message,
        info={"status": int(result.status), "mu": float(result.mu)},
        **problem.counters(),
    )
