"""Nonlinear MPC on the full dynamic model (kinematics, dynamics, DC motors), CasADi + IPOPT.

At every sample ``t`` the controller solves, for each batch member, the multiple-shooting NLP
(horizon ``N`` intervals of the sample time ``h``)::

    min  Σ_{k=1..N} w_k [ q_p ‖p_k − p_r(t + k h)‖² + q_θ ‖(cos θ_k, sin θ_k) − (cos θ_r, sin θ_r)‖²
                          + q_v (v_k − v_r)² ]  +  Σ_{k=0..N−1} r_Δ ‖E_k − E_{k−1}‖²
    s.t. X_0 = measured state,   X_{k+1} = RK4(X_k, E_k),   −E_max ≤ E_k ≤ E_max

with ``w_k = 1`` and ``w_N = terminal_weight``, ``E_{−1}`` the voltages applied at the previous
sample, and ``RK4`` ``rk4_steps`` classical Runge–Kutta steps of the vehicle model over ``h``
with the voltages held (zero-order hold, as the simulator applies them). The heading term
``‖(cos, sin) − (cos, sin)‖² = 2 − 2 cos(θ − θ_r)`` needs no angle wrapping. The first voltage
pair ``E_0`` is applied.

The model (:func:`model_derivative`) is the one of :class:`agvtrack.vehicle.Vehicle`, written
with the same coefficients from :class:`~agvtrack.vehicle.VehicleParams` so that it works on
CasADi symbols and on floats alike; the tests check it against ``Vehicle.derivative``.

IPOPT (``casadi.nlpsol``, print level 0) is warm-started from the previous solution shifted by
one interval (primal variables and multipliers). The batch is solved member by member, each with
its own warm start, so the cost per step grows linearly with ``B``. Wall time and iterations of
every solve are recorded in :attr:`NMPCController.solve_times` and
:attr:`NMPCController.iterations`.
Controllers of one NLP structure (model, horizon, sample time, RK4 steps, warm-start setting,
iteration limit) share one solver: the weights and bounds are inputs of a solve.

CasADi is an optional dependency (``pip install 'agvtrack[nmpc]'``), imported when the
controller is built.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from agvtrack.control._model_based import (
    ModelBasedController,
    reference_fields,
)
from agvtrack.control.base import Observation
from agvtrack.control.lqr import feedforward_voltages
from agvtrack.control.pure_pursuit import arc_window, as_reference
from agvtrack.errors import ConfigError
from agvtrack.trajectory import Reference
from agvtrack.vehicle import Vehicle, VehicleParams

__all__ = ["NMPCController", "model_coefficients", "model_derivative", "import_casadi"]


def import_casadi() -> Any:
    """Import CasADi or raise a :class:`ConfigError` that names the ``[nmpc]`` extra."""
    try:
        import casadi
    except ImportError:
        raise ConfigError(
            "controller.name",
            "nmpc",
            "the optional dependency CasADi: pip install 'agvtrack[nmpc]'",
        ) from None
    return casadi


def model_coefficients(vehicle: Vehicle) -> dict[str, float]:
    """Coefficients of the vehicle's state equations, from its (scalar) parameters.

    ``v̇ = c_v ω² − d_v v + g_v (u_R + u_L)``, ``ω̇ = −c_ω ω v − d_ω ω + g_ω (u_R − u_L)`` with
    ``u`` the voltages (``L_a = 0``, ``g`` per volt) or the currents (``L_a > 0``, ``g`` per
    ampere, and ``i̇ = E/L_a − (R_a/L_a) i − k_v v ∓ k_ω ω``); see :mod:`agvtrack.vehicle`.
    """
    p = vehicle.params
    r = float(p.wheel_radius)
    half = float(p.effective_half_track)
    n = float(p.gear_ratio)
    m, a = float(p.mass), float(p.com_offset)
    m11 = m + 2.0 * n * n * p.rotor_inertia / (r * r)
    m22 = p.inertia + m * a * a + 2.0 * n * n * p.rotor_inertia * half * half / (r * r)
    nkm, nkb, n2bm = n * p.torque_constant, n * p.backemf_constant, n * n * p.motor_friction
    out = {"cv": m * a / m11, "cw": m * a / m22}
    if vehicle.has_inductance:
        damp = n2bm
        la = float(p.armature_inductance)
        out |= {
            "gv": nkm / (r * m11),
            "gw": nkm * half / (r * m22),
            "inv_la": 1.0 / la,
            "ra_la": p.armature_resistance / la,
            "kv_la": nkb / (r * la),
            "kw_la": nkb * half / (r * la),
        }
    else:
        damp = nkm * nkb / p.armature_resistance + n2bm
        out |= {
            "gv": nkm / (p.armature_resistance * r * m11),
            "gw": nkm * half / (p.armature_resistance * r * m22),
        }
    out["dv"] = (p.friction_linear + 2.0 * damp / (r * r)) / m11
    out["dw"] = (p.friction_angular + 2.0 * damp * half * half / (r * r)) / m22
    return {k: float(v) for k, v in out.items()}


def model_derivative(
    state: Any,
    voltages: Any,
    coefficients: dict[str, float],
    cos: Callable[[Any], Any] = np.cos,
    sin: Callable[[Any], Any] = np.sin,
) -> list[Any]:
    """The vehicle's state derivative as a list of expressions (floats or CasADi symbols).

    Parameters
    ----------
    state : sequence
        ``[x, y, θ, v, ω(, i_R, i_L)]`` (indexable).
    voltages : sequence
        ``[E_R, E_L]`` [V].
    coefficients : dict
        From :func:`model_coefficients`.
    cos, sin : callable
        ``numpy.cos``/``numpy.sin`` for numbers, ``casadi.cos``/``casadi.sin`` for symbols.

    Returns
    -------
    list
        ``[ẋ, ẏ, θ̇, v̇, ω̇(, i̇_R, i̇_L)]``.
    """
    c = coefficients
    th, v, w = state[2], state[3], state[4]
    inductance = "inv_la" in c
    u_r, u_l = (state[5], state[6]) if inductance else (voltages[0], voltages[1])
    out = [
        v * cos(th),
        v * sin(th),
        w,
        c["cv"] * w * w - c["dv"] * v + c["gv"] * (u_r + u_l),
        -c["cw"] * w * v - c["dw"] * w + c["gw"] * (u_r - u_l),
    ]
    if inductance:
        ev, ew = c["kv_la"] * v, c["kw_la"] * w
        out.append(c["inv_la"] * voltages[0] - c["ra_la"] * state[5] - ev - ew)
        out.append(c["inv_la"] * voltages[1] - c["ra_la"] * state[6] - ev + ew)
    return out


#: Built IPOPT solvers by NLP structure (:meth:`NMPCController._structure`), most recently
#: used last. The weights, the bounds, the warm start and the measured state are inputs of
#: a solve, so controllers of the same structure share one solver (a candidate of a tuning
#: batch is not rebuilt, about 0.1 s of CPU each); a solve keeps no state between calls.
_SOLVERS: dict[tuple[Any, ...], tuple[Any, Any, int, int]] = {}
_SOLVER_CACHE_SIZE = 8


class NMPCController(ModelBasedController):
    """Nonlinear model-predictive tracking control with voltage bounds (CasADi + IPOPT).

    Parameters
    ----------
    vehicle_params : VehicleParams or Vehicle, optional
        The prediction model (scalar parameters; Tables 1 and 2 by default).
    reference : Reference or dict, optional
        Reference over the horizon (a table ``{"name": "circle", ...}`` is built by
        :func:`~agvtrack.trajectory.make_reference`); without it the observation's sample
        is extrapolated with constant ``v_r, ω_r`` (exact on circles and lines).
    horizon : int
        Number of intervals ``N`` (>= 1).
    q_position : float
        Weight on the squared position error [1/m²].
    q_heading : float
        Weight on ``2 − 2 cos(θ − θ_r)`` [-].
    q_speed : float
        Weight on the squared speed error [s²/m²].
    r_increment : float
        Weight on squared voltage increments between samples [1/V²].
    terminal_weight : float
        Factor on the last stage's tracking cost (>= 1 typical).
    sample_time : float
        Sampling period [s], also the shooting interval ``h``.
    voltage_limit : float, optional
        Voltage bound ``E_max`` [V] of the NLP (``None``: unbounded). Default 24 V.
    rk4_steps : int
        RK4 steps per shooting interval (>= 1; with armature inductance the steps must stay
        below ``2.5 L_a/R_a``, as in the simulator).
    warm_start : bool
        Start each solve from the previous solution shifted by one interval; ``False`` starts
        every solve from the reference and its feed-forward voltages (for comparison).
    max_iter : int
        IPOPT iteration limit per solve.
    name : str
        Label in results.

    Attributes
    ----------
    solve_times : list of float
        Wall time of every IPOPT call [s] (one per member and sample).
    iterations : list of int
        IPOPT iterations of every call.
    discrete_model : casadi.Function
        ``(x, E) -> x⁺``: the ``rk4_steps`` RK4 steps over one interval used in the NLP.
    plans : ndarray, shape (B, N, 2)
        The voltages ``E_0 … E_{N−1}`` of the last solve [V] (before the output clip).
    predicted_states : ndarray, shape (B, N + 1, n)
        The states ``X_0 … X_N`` of the last solve.
    failures : int
        Solves IPOPT did not report as successful (their solution is still used if finite,
        else the previous plan's next voltages).

    Notes
    -----
    The weights may be arrays of shape ``(B,)`` (they are NLP parameters, one value per
    member); ``horizon``, ``sample_time`` and ``rk4_steps`` shape the NLP and are scalars.
    Defaults (:data:`DEFAULTS`): Bryson's rule with 1 cm position, 0.05 rad heading, 0.05 m/s
    speed and 2 V voltage-step scales, a terminal factor of 10, ``N = 20`` intervals of 0.05 s
    (a one-second horizon, about the speed time constant 1.5 s of the plant). :data:`TUNABLE`
    gives the search bounds; the benchmark races the weights tuned on the training suite
    (``agvtrack/data/baseline_gains.json``, :mod:`agvtrack.experiments.tune_baselines`).
    """

    DEFAULTS: ClassVar[dict[str, float]] = {
        "q_position": 1e4,  # 1 / (0.01 m)²
        "q_heading": 400.0,  # 1 / (0.05 rad)²
        "q_speed": 400.0,  # 1 / (0.05 m/s)²
        "r_increment": 0.25,  # 1 / (2 V)²
        "terminal_weight": 10.0,
    }
    #: Tunable parameters: name -> (lower bound, upper bound, unit); weights on a log scale.
    TUNABLE: ClassVar[dict[str, tuple[float, float, str]]] = {
        "q_position": (1.0, 1e7, "1/m^2"),
        "q_heading": (1e-2, 1e6, "-"),
        "q_speed": (1e-2, 1e6, "s^2/m^2"),
        "r_increment": (1e-4, 1e2, "1/V^2"),
        "terminal_weight": (1.0, 100.0, "-"),
    }
    PER_MEMBER = ("q_position", "q_heading", "q_speed", "r_increment", "terminal_weight")

    def __init__(
        self,
        vehicle_params: VehicleParams | Vehicle | None = None,
        reference: Reference | dict | None = None,
        horizon: int = 20,
        q_position: ArrayLike = DEFAULTS["q_position"],
        q_heading: ArrayLike = DEFAULTS["q_heading"],
        q_speed: ArrayLike = DEFAULTS["q_speed"],
        r_increment: ArrayLike = DEFAULTS["r_increment"],
        terminal_weight: ArrayLike = DEFAULTS["terminal_weight"],
        sample_time: float = 0.05,
        voltage_limit: float | None = 24.0,
        rk4_steps: int = 1,
        warm_start: bool = True,
        max_iter: int = 200,
        name: str = "nmpc",
    ) -> None:
        self._ca = import_casadi()
        self._configure(
            vehicle_params,
            locals(),
            sample_time=sample_time,
            voltage_limit=voltage_limit,
            name=name,
        )
        self.reference: Reference | None = as_reference(reference)
        for key, value in (("horizon", horizon), ("rk4_steps", rk4_steps), ("max_iter", max_iter)):
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ConfigError(f"controller.{key}", value, "an integer >= 1")
        self.horizon = int(horizon)
        self.rk4_steps = int(rk4_steps)
        self.max_iter = int(max_iter)
        if not isinstance(warm_start, bool | np.bool_):
            raise ConfigError("controller.warm_start", warm_start, "true or false")
        self.warm_start = bool(warm_start)
        self.n_states = self.vehicle.n_states
        if self.vehicle.has_inductance:
            # the simulator's rule: RK4 is unstable for steps beyond 2.785 L_a/R_a
            p = self.vehicle.params
            tau_e = float(p.armature_inductance / p.armature_resistance)
            if self.sample_time / self.rk4_steps > 2.5 * tau_e:
                needed = int(np.ceil(self.sample_time / (2.5 * tau_e)))
                raise ConfigError(
                    "controller.rk4_steps",
                    self.rk4_steps,
                    f"at least {needed}: the armature time constant L_a/R_a = {tau_e:.3g} s "
                    f"needs RK4 steps below {2.5 * tau_e:.3g} s",
                )
        self._tau = self.sample_time * np.arange(1, self.horizon + 1)
        self._build()
        self.solve_times: list[float] = []
        self.iterations: list[int] = []
        self.failures = 0

    # ------------------------------------------------------------------ NLP
    def model_function(self) -> Any:
        """CasADi function ``f(x, E) -> ẋ`` of the prediction model."""
        ca = self._ca
        x = ca.SX.sym("x", self.n_states)
        u = ca.SX.sym("E", 2)
        rhs = model_derivative(x, u, model_coefficients(self.vehicle), ca.cos, ca.sin)
        return ca.Function("agv", [x, u], [ca.vertcat(*rhs)])

    def _structure(self) -> tuple[Any, ...]:
        """Everything the NLP and its solver depend on (the weights and bounds are inputs)."""
        coefficients = tuple(sorted(model_coefficients(self.vehicle).items()))
        return (
            coefficients,
            self.n_states,
            self.horizon,
            self.sample_time,
            self.rk4_steps,
            self.warm_start,
            self.max_iter,
        )

    def _build(self) -> None:
        key = self._structure()
        cached = _SOLVERS.pop(key, None)
        if cached is None:
            cached = self._build_solver()
            while len(_SOLVERS) >= _SOLVER_CACHE_SIZE:
                _SOLVERS.pop(next(iter(_SOLVERS)))
        _SOLVERS[key] = cached  # most recently used last
        self._solver, self.discrete_model, self._n_w, self._n_g = cached
        nx, n = self.n_states, self.horizon
        block = nx + 2
        self._u_index = np.array([[k * block + nx, k * block + nx + 1] for k in range(n)])
        self._x_index = np.array([np.arange(nx) + k * block for k in range(n + 1)])
        limit = np.inf if self.voltage_limit is None else self.voltage_limit
        self._lbw = np.full(self._n_w, -np.inf)
        self._ubw = np.full(self._n_w, np.inf)
        self._lbw[self._u_index.ravel()] = -limit
        self._ubw[self._u_index.ravel()] = limit
        # converted once: numpy -> casadi.DM costs about 25 µs per vector and call
        self._lbw_dm, self._ubw_dm = self._ca.DM(self._lbw), self._ca.DM(self._ubw)

    def _build_solver(self) -> tuple[Any, Any, int, int]:
        """The IPOPT solver of the NLP, the discrete model and the NLP's sizes (x and g)."""
        ca = self._ca
        nx, n = self.n_states, self.horizon
        f = self.model_function()
        x = ca.SX.sym("x", nx)
        u = ca.SX.sym("E", 2)
        dt = self.sample_time / self.rk4_steps
        xk = x
        for _ in range(self.rk4_steps):
            k1 = f(xk, u)
            k2 = f(xk + 0.5 * dt * k1, u)
            k3 = f(xk + 0.5 * dt * k2, u)
            k4 = f(xk + dt * k3, u)
            xk = xk + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        step = ca.Function("rk4", [x, u], [xk])

        states = [ca.SX.sym(f"X{k}", nx) for k in range(n + 1)]
        inputs = [ca.SX.sym(f"U{k}", 2) for k in range(n)]
        # parameters: x0 (nx), E_prev (2), weights (5), reference (n × 5: x, y, cos θ, sin θ, v)
        x0 = ca.SX.sym("x0", nx)
        e_prev = ca.SX.sym("E_prev", 2)
        weights = ca.SX.sym("w", 5)
        ref = ca.SX.sym("ref", 5, n)
        q_p, q_h, q_v, r_d, w_n = (weights[i] for i in range(5))
        cost = 0
        constraints = [states[0] - x0]
        previous = e_prev
        for k in range(n):
            constraints.append(states[k + 1] - step(states[k], inputs[k]))
            du = inputs[k] - previous
            cost += r_d * ca.dot(du, du)
            previous = inputs[k]
            s = states[k + 1]
            r = ref[:, k]
            stage = (
                q_p * ((s[0] - r[0]) ** 2 + (s[1] - r[1]) ** 2)
                + q_h * ((ca.cos(s[2]) - r[2]) ** 2 + (ca.sin(s[2]) - r[3]) ** 2)
                + q_v * (s[3] - r[4]) ** 2
            )
            cost += (w_n if k == n - 1 else 1.0) * stage
        # decision vector ordered X0, U0, X1, U1, ..., U_{N-1}, X_N
        parts = []
        for k in range(n):
            parts += [states[k], inputs[k]]
        parts.append(states[n])
        w = ca.vertcat(*parts)
        p = ca.vertcat(x0, e_prev, weights, ca.reshape(ref, -1, 1))
        nlp = {"x": w, "f": cost, "g": ca.vertcat(*constraints), "p": p}
        options = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "ipopt.max_iter": self.max_iter,
        }
        if self.warm_start:
            options |= {
                "ipopt.warm_start_init_point": "yes",
                "ipopt.warm_start_bound_push": 1e-6,
                "ipopt.warm_start_mult_bound_push": 1e-6,
                "ipopt.mu_init": 1e-4,
            }
        solver = ca.nlpsol("nmpc", "ipopt", nlp, options)
        n_g = int(sum(c.shape[0] for c in constraints))
        return solver, step, int(w.shape[0]), n_g

    # ------------------------------------------------------------------ control
    def reset(self, batch_size: int) -> None:
        """Forget the warm starts and the applied voltages; clear the solve records."""
        b = self._start_batch(batch_size)
        self._guess = np.zeros((b, self._n_w))
        self._lam_x = np.zeros((b, self._n_w))
        self._lam_g = np.zeros((b, self._n_g))
        self._have_guess = np.zeros(b, dtype=bool)
        self._previous = np.zeros((b, 2))
        self._weights = np.stack(
            [np.broadcast_to(np.asarray(getattr(self, k), float), (b,)) for k in self.PER_MEMBER], 1
        )
        self.solve_times = []
        self.iterations = []
        self.failures = 0
        self.plans: np.ndarray | None = None
        self.predicted_states: np.ndarray | None = None

    def horizon_reference(self, obs: Observation) -> dict[str, np.ndarray]:
        """Reference at ``t + k h``, ``k = 1..N``: ``x, y, theta, v, omega, dv, domega``, (B, N)."""
        b = obs.state.shape[0]
        shape = (b, self.horizon)
        names = ("x", "y", "theta", "v", "omega", "dv", "domega")
        if self.reference is not None:
            s = self.reference.sample(obs.t + self._tau)
            return {k: np.broadcast_to(getattr(s, k), shape) for k in names}
        x, y, th, v, w, _, _ = reference_fields(obs.reference, b)
        px, py, pth = arc_window(x, y, th, v, w, self._tau)
        zero = np.zeros(shape)
        return {
            "x": px,
            "y": py,
            "theta": pth,
            "v": np.broadcast_to(v[:, None], shape),
            "omega": np.broadcast_to(w[:, None], shape),
            "dv": zero,
            "domega": zero,
        }

    def _cold_guess(self, state: np.ndarray, ref: dict[str, np.ndarray], b: int) -> np.ndarray:
        guess = np.zeros(self._n_w)
        e_ff = feedforward_voltages(
            self.vehicle, ref["v"][b], ref["omega"][b], ref["dv"][b], ref["domega"][b]
        )
        if self.voltage_limit is not None:
            e_ff = np.clip(e_ff, -self.voltage_limit, self.voltage_limit)
        guess[self._x_index[0]] = state
        for k in range(self.horizon):
            xk = np.zeros(self.n_states)
            xk[:5] = [ref[f][b, k] for f in ("x", "y", "theta", "v", "omega")]
            guess[self._x_index[k + 1]] = xk
            guess[self._u_index[k]] = e_ff[k]
        return guess

    def _shifted(self, solution: np.ndarray) -> np.ndarray:
        block = self.n_states + 2
        out = np.empty_like(solution)
        out[:-block] = solution[block:]
        out[-block:] = solution[-block:]  # repeat the last interval's input and state
        return out

    def step(self, obs: Observation) -> np.ndarray:
        """Solve the NLP of every member and return the first voltages, shape ``(B, 2)``."""
        self._check_observation(obs)
        s = obs.state
        ref = self.horizon_reference(obs)
        ref_rows = np.stack(
            (ref["x"], ref["y"], np.cos(ref["theta"]), np.sin(ref["theta"]), ref["v"]), axis=1
        )  # (B, 5, N)
        out = np.empty((self._batch, 2))
        plans = np.empty((self._batch, self.horizon, 2))
        predicted = np.empty((self._batch, self.horizon + 1, self.n_states))
        for b in range(self._batch):
            if self.warm_start and self._have_guess[b]:
                guess = self._shifted(self._guess[b])
                guess[self._x_index[0]] = s[b]
                lam_x, lam_g = self._shifted(self._lam_x[b]), self._lam_g[b]
            else:
                guess = self._cold_guess(s[b], ref, b)
                lam_x, lam_g = np.zeros(self._n_w), np.zeros(self._n_g)
            p = np.concatenate((s[b], self._previous[b], self._weights[b], ref_rows[b].T.ravel()))
            start = time.perf_counter()
            sol = self._solver(
                x0=guess,
                p=p,
                lbx=self._lbw_dm,
                ubx=self._ubw_dm,
                lbg=0.0,
                ubg=0.0,
                lam_x0=lam_x,
                lam_g0=lam_g,
            )
            self.solve_times.append(time.perf_counter() - start)
            stats = self._solver.stats()
            self.iterations.append(int(stats.get("iter_count", -1)))
            w = np.asarray(sol["x"]).ravel()
            if not stats.get("success", False):
                self.failures += 1
            if np.all(np.isfinite(w)):
                self._guess[b] = w
                self._lam_x[b] = np.asarray(sol["lam_x"]).ravel()
                self._lam_g[b] = np.asarray(sol["lam_g"]).ravel()
                self._have_guess[b] = True
            elif self._have_guess[b]:
                self._guess[b] = self._shifted(self._guess[b])
            else:
                self._guess[b] = self._cold_guess(s[b], ref, b)
            plans[b] = self._guess[b][self._u_index]
            predicted[b] = self._guess[b][self._x_index]
            out[b] = plans[b, 0]
        self.plans = plans
        self.predicted_states = predicted
        if self.voltage_limit is not None:
            out = np.clip(out, -self.voltage_limit, self.voltage_limit)
        self._previous = out.copy()
        return out

    def applied(self, voltages: np.ndarray) -> None:
        """Remember the voltages the actuator applied: ``E_{−1}`` of the next increment cost."""
        self._previous = np.array(voltages, dtype=float)

    def config(self) -> dict[str, Any]:
        times = np.asarray(self.solve_times)
        return super().config() | {
            "reference": None if self.reference is None else self.reference.to_dict(),
            "horizon": self.horizon,
            "sample_time": self.sample_time,
            "voltage_limit": self.voltage_limit,
            "rk4_steps": self.rk4_steps,
            "warm_start": self.warm_start,
            "max_iter": self.max_iter,
            "solves": int(times.size),
            "mean_solve_time": float(times.mean()) if times.size else None,
            "max_solve_time": float(times.max()) if times.size else None,
            "mean_iterations": float(np.mean(self.iterations)) if self.iterations else None,
            "failures": self.failures,
        }
