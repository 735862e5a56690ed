"""Population search and closed-loop tuning of the two-loop PID and FOPID controllers.

Search
------
:func:`particle_swarm` and :func:`differential_evolution` minimise a *batched* cost: a function
taking a population ``(P, d)`` and returning ``(P,)`` costs, which for controller tuning is one
vectorised closed-loop simulation of P vehicles with P parameter sets. :func:`refine` polishes
the best point with a bounded, batched compass (pattern) search.

Tuning
------
:class:`TuningProblem` turns parameter vectors into batched controllers, simulates them on a
reference and scores each member; :func:`tune_controller` runs a search on it (how it
searches: a :class:`SearchOptions`) and returns a :class:`TuneResult` (gains per loop, cost,
history, comparison with the shipped defaults). The command ``agvtrack tune`` is a thin layer
over :func:`tune_controller` (see ``docs/tuning.md``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agvtrack import defaults, metrics
from agvtrack._validate import nonnegative, positive
from agvtrack.control.base import TwoLoopController, check_topology
from agvtrack.control.fopid import REALIZATIONS, FOPIDController, FOPIDGains
from agvtrack.control.pid import DEFAULT_GAINS, PIDController, PIDGains
from agvtrack.errors import ConfigError
from agvtrack.sim import SimResult, simulate
from agvtrack.trajectory import Circle, Reference
from agvtrack.vehicle import Vehicle, VehicleParams

BatchedCost = Callable[[np.ndarray], np.ndarray]
Progress = Callable[[int, float], None]
TuneProgress = Callable[[int, int, float], None]

__all__ = [
    "COSTS",
    "DERIVATIVE_FILTER",
    "GAIN_BOUND",
    "KINDS",
    "METHODS",
    "ORDER_BOUNDS",
    "PENALTY",
    "SENSOR_NOISE",
    "SearchOptions",
    "SearchResult",
    "TuneResult",
    "TuningProblem",
    "check_bounds",
    "default_bounds",
    "differential_evolution",
    "parameter_names",
    "particle_swarm",
    "refine",
    "tune_controller",
]


# =============================================================================== search
@dataclass
class SearchResult:
    """Outcome of a population search.

    Attributes
    ----------
    x : ndarray, shape (d,)
        Best parameters found.
    cost : float
        Cost at ``x``.
    history : list of float
        Best cost after each generation (and after each refinement iteration, if any); the first
        entry is the best of the initial population.
    nfev : int
        Number of cost evaluations (population members simulated).
    method : str
        ``"pso"``, ``"de"``, with ``"+pattern"`` appended if :func:`refine` improved the point.
    """

    x: np.ndarray
    cost: float
    history: list[float] = field(default_factory=list)
    nfev: int = 0
    method: str = ""


def check_bounds(bounds: np.ndarray | list) -> np.ndarray:
    """Validate bounds as an array of shape (d, 2) with finite lower < upper."""
    try:
        array = np.asarray(bounds, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError("tune.bounds", bounds, "a list of [lower, upper] pairs") from None
    if array.ndim != 2 or array.shape[1] != 2 or array.shape[0] < 1:
        raise ConfigError("tune.bounds", bounds, "a list of [lower, upper] pairs")
    if not np.all(np.isfinite(array)) or np.any(array[:, 0] >= array[:, 1]):
        raise ConfigError("tune.bounds", bounds, "finite pairs with lower < upper")
    return array


def _count(name: str, value: int, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ConfigError(name, value, f"an integer >= {minimum}")
    return int(value)


def _initial_rows(initial: np.ndarray | None, d: int, popsize: int) -> np.ndarray | None:
    if initial is None:
        return None
    rows = np.atleast_2d(np.asarray(initial, dtype=float))
    if rows.ndim != 2 or rows.shape[1] != d or rows.shape[0] > popsize:
        raise ConfigError(
            "tune.initial",
            f"array of shape {np.shape(initial)}",
            f"shape ({d},) or (k <= {popsize}, {d})",
        )
    if not np.all(np.isfinite(rows)):
        raise ConfigError("tune.initial", "non-finite values", "finite numbers")
    return rows


def _evaluate(cost: BatchedCost, population: np.ndarray) -> np.ndarray:
    values = np.asarray(cost(population), dtype=float)
    if values.shape != (population.shape[0],):
        raise ValueError(f"cost returned shape {values.shape}; expected ({population.shape[0]},)")
    return np.where(np.isfinite(values), values, np.inf)


def _first_generation(
    cost: BatchedCost,
    bounds: np.ndarray | list,
    popsize: int,
    min_popsize: int,
    generations: int,
    seed: int | None,
    initial: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, int, np.random.Generator, np.ndarray, np.ndarray]:
    """Validate a population search's settings; draw and evaluate its first generation.

    Returns the lower and upper bounds, the validated number of generations, the random
    generator (after the first draw), the population (uniform in the box, ``initial`` rows
    clipped into its first places) and its costs.
    """
    box = check_bounds(bounds)
    popsize = _count("tune.popsize", popsize, min_popsize)
    generations = _count("tune.generations", generations, 0)
    low, high = box[:, 0], box[:, 1]
    rng = np.random.default_rng(seed)
    d = box.shape[0]
    population = low + (high - low) * rng.random((popsize, d))
    rows = _initial_rows(initial, d, popsize)
    if rows is not None:
        population[: len(rows)] = np.clip(rows, low, high)
    return low, high, generations, rng, population, _evaluate(cost, population)


def particle_swarm(
    cost: BatchedCost,
    bounds: np.ndarray | list,
    *,
    popsize: int = 32,
    generations: int = 40,
    inertia: float = 0.72,
    cognitive: float = 1.49,
    social: float = 1.49,
    seed: int | None = 0,
    initial: np.ndarray | None = None,
    progress: Progress | None = None,
) -> SearchResult:
    """Minimise ``cost`` by a global-best particle swarm (Clerc–Kennedy constriction constants).

    Parameters
    ----------
    cost : callable
        Batched cost, ``(P, d) -> (P,)``; non-finite values count as +inf.
    bounds : array_like, shape (d, 2)
        Box constraints; particles are clipped to it.
    popsize, generations : int
        Swarm size (>= 2) and number of generations (>= 0).
    inertia, cognitive, social : float
        Velocity-update coefficients.
    seed : int, optional
        Seed of the random generator.
    initial : ndarray, shape (d,) or (k, d), optional
        Known good points placed (clipped to the bounds) in the initial swarm.
    progress : callable, optional
        Called as ``progress(generation, best_cost)`` after each generation.

    Returns
    -------
    SearchResult
        The best point ever visited (personal bests never get worse, so neither does the result).
    """
    low, high, generations, rng, positions, values = _first_generation(
        cost, bounds, popsize, 2, generations, seed, initial
    )
    popsize, d = positions.shape
    velocities = 0.1 * (high - low) * rng.uniform(-1, 1, (popsize, d))
    best_positions, best_values = positions.copy(), values.copy()
    g = int(np.argmin(best_values))
    history = [float(best_values[g])]
    for generation in range(generations):
        r1, r2 = rng.random((2, popsize, d))
        velocities = (
            inertia * velocities
            + cognitive * r1 * (best_positions - positions)
            + social * r2 * (best_positions[g] - positions)
        )
        velocities = np.clip(velocities, -(high - low), high - low)
        positions = np.clip(positions + velocities, low, high)
        values = _evaluate(cost, positions)
        improved = values < best_values
        best_positions[improved] = positions[improved]
        best_values[improved] = values[improved]
        g = int(np.argmin(best_values))
        history.append(float(best_values[g]))
        if progress is not None:
            progress(generation + 1, history[-1])
    return SearchResult(
        best_positions[g].copy(),
        float(best_values[g]),
        history,
        popsize * (generations + 1),
        "pso",
    )


def differential_evolution(
    cost: BatchedCost,
    bounds: np.ndarray | list,
    *,
    popsize: int = 32,
    generations: int = 40,
    mutation: float = 0.7,
    crossover: float = 0.9,
    seed: int | None = 0,
    initial: np.ndarray | None = None,
    progress: Progress | None = None,
) -> SearchResult:
    """Minimise ``cost`` by differential evolution (DE/rand/1/bin), one batch per generation.

    Parameters are as for :func:`particle_swarm` (``popsize`` >= 4); ``mutation`` is the
    differential weight F and ``crossover`` the crossover probability CR. Selection is elitist
    (a trial replaces its parent only if it is no worse), so the best cost never increases and
    a point given in ``initial`` is a guaranteed upper bound on the result.
    """
    low, high, generations, rng, population, values = _first_generation(
        cost, bounds, popsize, 4, generations, seed, initial
    )
    popsize, d = population.shape
    history = [float(values.min())]
    index = np.arange(popsize)
    for generation in range(generations):
        # three distinct partners per member, none the member itself: the three smallest of
        # random keys with the member's own key set to +inf
        keys = rng.random((popsize, popsize))
        keys[index, index] = np.inf
        picks = np.argpartition(keys, 3, axis=1)[:, :3]
        a, b, c = (population[picks[:, j]] for j in range(3))
        mutant = np.clip(a + mutation * (b - c), low, high)
        cross = rng.random((popsize, d)) < crossover
        cross[index, rng.integers(0, d, popsize)] = True
        trial = np.where(cross, mutant, population)
        trial_values = _evaluate(cost, trial)
        better = trial_values <= values
        population[better] = trial[better]
        values[better] = trial_values[better]
        history.append(float(values.min()))
        if progress is not None:
            progress(generation + 1, history[-1])
    best = int(np.argmin(values))
    return SearchResult(
        population[best].copy(), float(values[best]), history, popsize * (generations + 1), "de"
    )


def refine(
    cost: BatchedCost,
    start: SearchResult,
    bounds: np.ndarray | list,
    *,
    iterations: int = 30,
    initial_step: float = 0.05,
    min_step: float = 1e-4,
    progress: Progress | None = None,
) -> SearchResult:
    """Polish ``start.x`` by a batched compass (pattern) search.

    Each iteration evaluates the 2d points ``x ± h w_i e_i`` in one batch (``w_i`` the bound
    width, ``h`` starting at ``initial_step``), moves to the best if it improves, and halves
    ``h`` otherwise; it stops after ``iterations`` batches or when ``h < min_step``. The result
    is never worse than ``start``.

    Parameters
    ----------
    cost : callable
        Batched cost, ``(P, d) -> (P,)``.
    start : SearchResult
        Point to polish (its history and nfev are continued).
    bounds : array_like, shape (d, 2)
        Box constraints (candidates are clipped to it).
    iterations : int
        Maximum number of batches.
    initial_step, min_step : float
        First and smallest step, as fractions of the bound widths.
    progress : callable, optional
        Called as ``progress(iteration, best_cost)`` after each batch.
    """
    box = check_bounds(bounds)
    iterations = _count("tune.refine_iterations", iterations, 0)
    low, high = box[:, 0], box[:, 1]
    width = high - low
    d = box.shape[0]
    x, value = np.clip(np.array(start.x, dtype=float), low, high), float(start.cost)
    history, nfev = [*start.history], start.nfev
    if not np.array_equal(x, start.x):  # a start outside the box: its cost is not x's
        value = float(_evaluate(cost, x[None, :])[0])
        nfev += 1
    step = initial_step
    directions = np.concatenate((np.eye(d), -np.eye(d)))
    for iteration in range(iterations):
        if step < min_step:
            break
        candidates = np.clip(x + step * width * directions, low, high)
        values = _evaluate(cost, candidates)
        nfev += candidates.shape[0]
        best = int(np.argmin(values))
        if values[best] < value:
            x, value = candidates[best], float(values[best])
        else:
            step *= 0.5
        history.append(value)
        if progress is not None:
            progress(iteration + 1, value)
    method = f"{start.method}+pattern" if value < start.cost else start.method
    return SearchResult(x, value, history, nfev, method)


_compass = refine  # `refine` is also a flag of tune_controller


# =============================================================================== tuning
KINDS: tuple[str, ...] = ("fopid", "pid")
METHODS: tuple[str, ...] = ("de", "pso")
COSTS: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
    "itae": metrics.itae,
    "ise": metrics.ise,
    "iae": metrics.iae,
    "itse": metrics.itse,
}
DERIVATIVE_FILTER = 0.02
"""Derivative filter time constant τ_f [s] of every tuned loop (two samples, as the PID)."""
GAIN_BOUND = defaults.GAIN_BOUND
"""Upper bound of kp, ki, kd (FOMCON's ``fpid_optimize`` magnitude; lower bound 0)."""
ORDER_BOUNDS = (0.01, 1.99)
"""Bounds of the orders λ, μ (FOMCON's 0.01..2, kept strictly inside (0, 2))."""
PENALTY = 10.0
"""Cost added per volt of peak ``|E|`` above ``voltage_cap``."""
SENSOR_NOISE: tuple[float, ...] = defaults.SENSOR_NOISE
"""Default sensor model of the tuning runs: σ of ``(x, y, θ, v, ω)`` [m, m, rad, m/s, rad/s].

2 mrad on the heading and 2 mm/s on the speed, the noise of the experiment's teacher runs; a
choice of this project, not a measured sensor."""

_PID_NAMES = ("kp", "ki", "kd")
_FOPID_NAMES = ("kp", "ki", "kd", "lam", "mu")
_LOOPS = ("heading", "speed")


def _kind(kind: str) -> str:
    if kind not in KINDS:
        raise ConfigError("tune.kind", kind, f"one of {list(KINDS)}")
    return kind


def parameter_names(kind: str) -> list[str]:
    """Names of the searched parameters, in vector order (``"heading.kp"``, ...)."""
    names = _FOPID_NAMES if _kind(kind) == "fopid" else _PID_NAMES
    return [f"{loop}.{name}" for loop in _LOOPS for name in names]


def default_bounds(kind: str) -> np.ndarray:
    """Default search box, shape (d, 2): gains in [0, GAIN_BOUND], orders in ORDER_BOUNDS.

    The magnitude is FOMCON's (``fpid_optimize``: ±1000 on gains, 0.01–2 on orders); the sign
    is fixed because it is known: a positive heading error asks for more ``E_R`` (paper pairing)
    or more ``E_R − E_L`` (mixer), a positive speed error for more ``E_L`` or ``E_R + E_L``, so a
    negative kp, ki or kd only destabilises. Orders stay inside (0, 2), which
    :class:`~agvtrack.control.fopid.FOPIDChannel` requires.
    """
    rows = []
    for name in parameter_names(kind):
        rows.append(ORDER_BOUNDS if name.endswith(("lam", "mu")) else (0.0, GAIN_BOUND))
    return np.array(rows, dtype=float)


def _noise(value: Any) -> tuple[float, ...] | None:
    """Validated noise σ as a tuple of 5 (or 7) floats, or None when noise-free."""
    if value is None:
        return None
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        array = None
    allowed = "5 (x, y, θ, v, ω) or 7 finite standard deviations >= 0, or None"
    if (
        array is None
        or array.ndim != 1
        or array.shape[0] not in (5, 7)
        or not np.all(np.isfinite(array))
        or np.any(array < 0)
    ):
        raise ConfigError("tune.measurement_noise", value, allowed)
    return None if not np.any(array) else tuple(float(v) for v in array)


@dataclass(frozen=True)
class TuningProblem:
    """The closed-loop cost of two-loop PID or FOPID parameter vectors, batched.

    A population ``x`` of shape ``(P, d)`` becomes ONE controller whose gains (and orders) are
    arrays of shape ``(P,)``, simulated as a batch of P vehicles. Member ``p`` scores::

        J = C(e_θ) + C(e_v) + position_weight · C(‖e_p‖)
            + effort_weight · ∫(E_R² + E_L²) dt + PENALTY · max(0, peak|E| − voltage_cap)

    with ``C`` the criterion ``cost`` (ITAE ``∫ t|e| dt``, ISE ``∫ e² dt``, IAE ``∫|e| dt`` or
    ITSE ``∫ t e² dt``, trapezoid rule), ``e_θ`` the heading error [rad], ``e_v`` the speed error
    [m/s] and ``e_p`` the position error [m]. Diverged members cost +inf.

    Parameters
    ----------
    kind : {"fopid", "pid"}
        Controller family. Vector: ``(kp, ki, kd, λ, μ)`` of the heading loop then the speed
        loop for ``"fopid"`` (10 values), ``(kp, ki, kd)`` twice for ``"pid"`` (6 values).
    topology : {"paper", "mixer"}
        Loop pairing.
    reference : Reference, optional
        Trajectory (default: the paper's circle, :class:`~agvtrack.trajectory.Circle`).
    cost : {"itae", "ise", "iae", "itse"}
        Integral criterion of the errors.
    effort_weight : float
        Weight [1/(V²·s) in cost units] on ``∫(E_R² + E_L²) dt``.
    position_weight : float
        Weight on the criterion of the position error (as a third error signal).
    voltage_cap : float or None
        Peak voltage [V] above which the penalty applies (``None``: no penalty).
    duration : float, optional
        Simulated time [s]; the reference's duration by default.
    realization : {"oustaloup", "refined", "gl"}
        Realisation of the fractional operators (``"fopid"`` only).
    derivative_filter : float
        Derivative filter time constant τ_f [s] of both loops (fixed, not searched).
    sample_time, dt : float
        Controller sampling period and RK4 step [s].
    vehicle_params : VehicleParams, optional
        Plant (default parameters if omitted).
    measurement_noise : sequence of float or None
        Standard deviations of the white Gaussian noise on the state the controller sees, in the
        order ``(x, y, θ, v, ω)`` [m, m, rad, m/s, rad/s] (zeros are appended for the currents
        of a plant with armature inductance). The default :data:`SENSOR_NOISE`,
        ``(0, 0, 0.002, 0.002, 0)``, is this project's default sensor model (2 mrad on the
        heading, 2 mm/s on the speed, the noise of the experiment's teacher runs), a choice, not
        a measured sensor. All members see the same realisation (``simulate(...,
        common_noise=True)``), so the comparison between candidates is fair and the cost is a
        deterministic function of the parameters. ``None`` or all zeros: noise-free.
    noise_seed : int
        Seed of the noise realisation.
    """

    kind: str = "fopid"
    topology: str = "paper"
    reference: Reference | None = None
    cost: str = "itae"
    effort_weight: float = 0.0
    position_weight: float = 0.0
    voltage_cap: float | None = defaults.VOLTAGE_LIMIT
    duration: float | None = None
    realization: str = "oustaloup"
    derivative_filter: float = DERIVATIVE_FILTER
    sample_time: float = 0.01
    dt: float = 0.01
    vehicle_params: VehicleParams | None = None
    measurement_noise: tuple[float, ...] | None = SENSOR_NOISE
    noise_seed: int = 0

    def __post_init__(self) -> None:
        _kind(self.kind)
        try:
            check_topology(self.topology)
        except ConfigError as exc:
            raise ConfigError("tune.topology", exc.value, exc.allowed) from None
        if self.reference is None:
            object.__setattr__(self, "reference", Circle())
        elif not isinstance(self.reference, Reference):
            raise ConfigError("tune.reference", self.reference, "a Reference (e.g. Circle())")
        if self.cost not in COSTS:
            raise ConfigError("tune.cost", self.cost, f"one of {list(COSTS)}")
        nonnegative("tune.effort_weight", self.effort_weight)
        nonnegative("tune.position_weight", self.position_weight)
        if self.voltage_cap is not None:
            positive("tune.voltage_cap", self.voltage_cap, "V")
        if self.duration is not None and not (nonnegative("tune.duration", self.duration) > 0):
            raise ConfigError("tune.duration", self.duration, "a number > 0 [s] or None")
        if self.realization not in REALIZATIONS:
            raise ConfigError("tune.realization", self.realization, f"one of {list(REALIZATIONS)}")
        nonnegative("tune.derivative_filter", self.derivative_filter)
        object.__setattr__(self, "measurement_noise", _noise(self.measurement_noise))
        seed = self.noise_seed
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ConfigError("tune.noise_seed", seed, "an integer >= 0")

    # ------------------------------------------------------------------ vectors and gains
    @property
    def names(self) -> list[str]:
        """Names of the vector's components."""
        return parameter_names(self.kind)

    def vector(
        self,
        heading: PIDGains | FOPIDGains,
        speed: PIDGains | FOPIDGains,
    ) -> np.ndarray:
        """Parameter vector of a pair of loop gains (a PID pair maps to λ = μ = 1 for FOPID)."""
        out = []
        for gains in (heading, speed):
            out += [gains.kp, gains.ki, gains.kd]
            if self.kind == "fopid":
                out += [getattr(gains, "lam", 1.0), getattr(gains, "mu", 1.0)]
        return np.array(out, dtype=float)

    def _split(self, x: np.ndarray) -> tuple[np.ndarray, int]:
        x = np.atleast_2d(np.asarray(x, dtype=float))
        d = len(self.names)
        if x.ndim != 2 or x.shape[1] != d:
            raise ValueError(f"x: expected shape (P, {d}) for {self.kind}, got {x.shape}")
        return x, d // 2

    def gains(self, x: np.ndarray) -> dict[str, PIDGains | FOPIDGains]:
        """Loop gains of one parameter vector ``x`` (shape (d,)), as ``{"heading", "speed"}``."""
        x, half = self._split(x)
        if x.shape[0] != 1:
            raise ValueError("gains: expected one parameter vector")
        cls = FOPIDGains if self.kind == "fopid" else PIDGains
        fields_ = _FOPID_NAMES if self.kind == "fopid" else _PID_NAMES
        return {
            loop: cls(
                **{
                    n: float(v)
                    for n, v in zip(fields_, x[0, i * half : (i + 1) * half], strict=True)
                },
                derivative_filter=self.derivative_filter,
            )
            for i, loop in enumerate(_LOOPS)
        }

    def controller(self, x: np.ndarray) -> TwoLoopController:
        """One batched controller for the population ``x`` (shape (P, d)): gains of shape (P,)."""
        x, half = self._split(x)
        columns = x.T  # (d, P)
        cls = FOPIDGains if self.kind == "fopid" else PIDGains
        fields_ = _FOPID_NAMES if self.kind == "fopid" else _PID_NAMES
        loops = {
            loop: cls(
                **dict(zip(fields_, columns[i * half : (i + 1) * half], strict=True)),
                derivative_filter=self.derivative_filter,
            )
            for i, loop in enumerate(_LOOPS)
        }
        if self.kind == "fopid":
            return FOPIDController(
                loops["heading"],
                loops["speed"],
                topology=self.topology,
                sample_time=self.sample_time,
                realization=self.realization,
            )
        return PIDController(
            loops["heading"], loops["speed"], topology=self.topology, sample_time=self.sample_time
        )

    # ------------------------------------------------------------------ cost
    def simulate(self, x: np.ndarray) -> SimResult:
        """Simulate every member of ``x`` (shape (P, d)) in one batch; diverged members flagged.

        Every member sees the same measurement-noise realisation (seed ``noise_seed``).
        """
        x, _ = self._split(x)
        vehicle = Vehicle(self.vehicle_params)
        noise = None
        if self.measurement_noise is not None:
            noise = np.zeros(vehicle.n_states)
            noise[: len(self.measurement_noise)] = self.measurement_noise
        return simulate(
            vehicle,
            self.controller(x),
            self.reference,
            duration=self.duration,
            dt=self.dt,
            batch_size=x.shape[0],
            measurement_noise=noise,
            common_noise=True,
            seed=self.noise_seed,
            on_divergence="flag",
        )

    def score(self, result: SimResult) -> np.ndarray:
        """Cost ``J`` of every member of a simulated batch, shape (B,); +inf where diverged."""
        t = result.t
        criterion = COSTS[self.cost]

        def clean(signal: np.ndarray) -> np.ndarray:
            return np.nan_to_num(signal, nan=0.0, posinf=0.0, neginf=0.0)

        voltages = clean(result.voltages)
        total = criterion(clean(result.heading_error), t) + criterion(clean(result.speed_error), t)
        if self.position_weight:
            total = total + self.position_weight * criterion(clean(result.position_error), t)
        if self.effort_weight:
            total = total + self.effort_weight * metrics.control_energy(voltages, t)
        if self.voltage_cap is not None:
            peak = metrics.peak_voltage(voltages, t)
            total = total + PENALTY * np.maximum(0.0, peak - self.voltage_cap)
        bad = result.diverged | ~np.all(np.isfinite(result.voltages), axis=(1, 2))
        return np.where(bad, np.inf, total)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Batched cost: ``(P, d) -> (P,)``."""
        return self.score(self.simulate(x))

    def settings(self) -> dict[str, Any]:
        """JSON-able description of the problem."""
        return {
            "kind": self.kind,
            "topology": self.topology,
            "reference": self.reference.name,
            "duration": self.duration if self.duration is not None else self.reference.duration,
            "cost": self.cost,
            "effort_weight": self.effort_weight,
            "position_weight": self.position_weight,
            "voltage_cap": self.voltage_cap,
            "penalty_per_volt": PENALTY,
            "realization": self.realization if self.kind == "fopid" else None,
            "derivative_filter": self.derivative_filter,
            "sample_time": self.sample_time,
            "dt": self.dt,
            "measurement_noise": (
                None if self.measurement_noise is None else list(self.measurement_noise)
            ),
            "noise_seed": self.noise_seed,
        }


def _default_point(problem: TuningProblem) -> np.ndarray:
    """The current default gains of the problem's kind and topology, as a vector."""
    if problem.kind == "fopid":
        from agvtrack.control.fopid import DEFAULT_FOPID_GAINS

        gains = DEFAULT_FOPID_GAINS[problem.topology]
    else:
        gains = DEFAULT_GAINS[problem.topology]
    return problem.vector(gains["heading"], gains["speed"])


def _pid_point(problem: TuningProblem) -> np.ndarray:
    """The default PID of the topology as a vector of the problem (λ = μ = 1 for FOPID)."""
    gains = DEFAULT_GAINS[problem.topology]
    return problem.vector(gains["heading"], gains["speed"])


def _member(result: SimResult, i: int) -> SimResult:
    return SimResult(
        result.t,
        result.state[i : i + 1],
        result.reference,
        result.voltages[i : i + 1],
        result.currents[i : i + 1],
        result.diverged[i : i + 1],
        dict(result.info),
    )


@dataclass
class TuneResult:
    """Outcome of :func:`tune_controller`.

    Attributes
    ----------
    kind, topology : str
        Controller family and loop pairing.
    gains : dict
        ``{"heading": ..., "speed": ...}`` as :class:`PIDGains` or :class:`FOPIDGains`.
    x : ndarray, shape (d,)
        The tuned parameter vector (order of :attr:`parameter_names`).
    parameter_names : list of str
    cost : float
        Cost of the tuned gains.
    history : list of float
        Best cost after the initial population, each generation and each refinement batch.
    start_cost : float or None
        Cost of the start point (first row of ``initial``), if one was given.
    nfev : int
        Closed-loop simulations of one vehicle (population members) evaluated.
    wall_time : float
        Wall-clock time of the search [s] (without the final comparison).
    method : str
        Search method (``"de"``, ``"pso"``, ``"+pattern"`` if refinement improved the point).
    settings : dict
        Problem and search settings (for the record).
    comparison : dict of str to float
        Cost, under the same criterion, of ``"tuned"``, ``"default"`` (the current default of
        the same kind and topology) and, for FOPID, ``"pid"`` (the default PID of the topology).
    runs : dict of str to SimResult
        The comparison runs, one single-member :class:`SimResult` per entry of ``comparison``.
    """

    kind: str
    topology: str
    gains: dict[str, PIDGains | FOPIDGains]
    x: np.ndarray
    parameter_names: list[str]
    cost: float
    history: list[float]
    start_cost: float | None
    nfev: int
    wall_time: float
    method: str
    settings: dict[str, Any]
    comparison: dict[str, float] = field(default_factory=dict)
    runs: dict[str, SimResult] = field(default_factory=dict, repr=False)

    def controller_table(self) -> dict[str, Any]:
        """A ``[controller]`` table that :func:`agvtrack.control.make_controller` accepts."""
        table: dict[str, Any] = {"name": self.kind, "topology": self.topology}
        if self.kind == "fopid" and self.settings.get("realization"):
            table["realization"] = self.settings["realization"]
        for loop in _LOOPS:
            table[loop] = self.gains[loop].to_dict()
        return table

    def controller(self) -> TwoLoopController:
        """The tuned controller (scalar gains)."""
        cls = FOPIDController if self.kind == "fopid" else PIDController
        options = {"realization": self.settings["realization"]} if self.kind == "fopid" else {}
        return cls(
            self.gains["heading"],
            self.gains["speed"],
            topology=self.topology,
            sample_time=self.settings["sample_time"],
            **options,
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-able record (without the comparison runs); the family is ``controller_kind``."""
        return {
            "controller_kind": self.kind,
            "topology": self.topology,
            "gains": {loop: g.to_dict() for loop, g in self.gains.items()},
            "x": self.x.tolist(),
            "parameter_names": list(self.parameter_names),
            "cost": self.cost,
            "start_cost": self.start_cost,
            "history": list(self.history),
            "nfev": self.nfev,
            "wall_time": self.wall_time,
            "method": self.method,
            "settings": self.settings,
            "comparison": self.comparison,
            "controller": self.controller_table(),
        }


@dataclass(frozen=True)
class SearchOptions:
    """How :func:`tune_controller` searches (the problem itself is a :class:`TuningProblem`).

    Parameters
    ----------
    method : {"de", "pso"}
        Differential evolution (DE/rand/1/bin, F = 0.7, CR = 0.9) or particle swarm.
    popsize, generations : int
        Population size (>= 4 for DE, >= 2 for PSO) and number of generations (>= 1).
    bounds : array_like, shape (d, 2), optional
        Search box; :func:`default_bounds` if omitted (gains in [0, 1000], orders in
        [0.01, 1.99]). Orders must stay inside (0, 2).
    seed : int, optional
        Seed of the search.
    refine : bool
        Polish the best point with :func:`refine` (at most ``refine_iterations`` batches of 2d).
    refine_iterations : int
        Maximum number of compass-search batches.
    initial : "auto", "pid", "default", None or array_like (d,) or (k, d)
        Start points placed in the initial population. ``"pid"``: the default PID gains of the
        topology (:data:`~agvtrack.control.pid.DEFAULT_GAINS`), with λ = μ = 1 for FOPID, where
        that point *is* the PID exactly, so the FOPID result is never worse than the default
        PID. ``"default"``: the current default of the problem's kind. ``None``: random
        population only. ``"auto"`` (default): ``"pid"`` for FOPID and ``None`` for PID, so
        that re-running the documented commands reproduces the shipped defaults exactly (a PID
        search seeded with its own previous result would not).

    Raises
    ------
    ConfigError
        Naming the field (``tune.method``, ``tune.popsize``, ...); the bounds and an initial
        array are checked against the problem by :func:`tune_controller`.
    """

    method: str = "de"
    popsize: int = 40
    generations: int = 60
    bounds: np.ndarray | list | None = None
    seed: int | None = 0
    refine: bool = True
    refine_iterations: int = 40
    initial: np.ndarray | str | None = "auto"

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError("tune.method", self.method, f"one of {list(METHODS)}")
        minimum = 4 if self.method == "de" else 2
        object.__setattr__(self, "popsize", _count("tune.popsize", self.popsize, minimum))
        object.__setattr__(self, "generations", _count("tune.generations", self.generations, 1))
        iterations = _count("tune.refine_iterations", self.refine_iterations, 0)
        object.__setattr__(self, "refine_iterations", iterations)
        seed = self.seed
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)):
            raise ConfigError("tune.seed", seed, "an integer or None")
        if isinstance(self.initial, str) and self.initial not in ("auto", "pid", "default"):
            raise ConfigError(
                "tune.initial", self.initial, "'auto', 'pid', 'default', None or an array"
            )

    @property
    def total_steps(self) -> int:
        """Generations plus refinement batches: the ``total`` of the progress calls."""
        return self.generations + (self.refine_iterations if self.refine else 0)

    def settings(self, box: np.ndarray) -> dict[str, Any]:
        """JSON-able description of the search in ``box`` (for the record)."""
        initial = self.initial
        return {
            "method": self.method,
            "popsize": self.popsize,
            "generations": self.generations,
            "seed": self.seed,
            "refine": self.refine,
            "refine_iterations": self.refine_iterations if self.refine else 0,
            "bounds": box.tolist(),
            "initial": initial if isinstance(initial, str) or initial is None else "given",
        }


def _search_box(problem: TuningProblem, search: SearchOptions) -> np.ndarray:
    """The search bounds, checked against the problem's parameters."""
    d = len(problem.names)
    bounds = search.bounds
    box = default_bounds(problem.kind) if bounds is None else check_bounds(bounds)
    if box.shape[0] != d:
        raise ConfigError("tune.bounds", bounds, f"{d} [lower, upper] pairs for {problem.kind}")
    for i, name in enumerate(problem.names):
        if name.endswith(("lam", "mu")) and not (box[i, 0] > 0 and box[i, 1] < 2):
            raise ConfigError("tune.bounds", box[i].tolist(), f"{name} bounds inside (0, 2)")
    return box


def _start_rows(
    problem: TuningProblem, search: SearchOptions, box: np.ndarray
) -> np.ndarray | None:
    """The start points of the initial population, clipped to the box (``None``: none)."""
    initial = search.initial
    if not isinstance(initial, str):
        start = initial
    elif initial == "auto":
        start = _pid_point(problem) if problem.kind == "fopid" else None
    else:
        start = _pid_point(problem) if initial == "pid" else _default_point(problem)
    rows = _initial_rows(start, len(problem.names), search.popsize)
    return None if rows is None else np.clip(rows, box[:, 0], box[:, 1])


def _search(
    problem: TuningProblem,
    search: SearchOptions,
    box: np.ndarray,
    rows: np.ndarray | None,
    progress: TuneProgress | None,
) -> tuple[SearchResult, float | None]:
    """The population search, then the refinement; the found point and the start's cost."""
    total = search.total_steps

    def report(offset: int) -> Progress | None:
        if progress is None:
            return None
        return lambda step, best: progress(offset + step, total, best)

    method = differential_evolution if search.method == "de" else particle_swarm
    found = method(
        problem,
        box,
        popsize=search.popsize,
        generations=search.generations,
        seed=search.seed,
        initial=rows,
        progress=report(0),
    )
    start_cost = None
    if rows is not None:
        # the initial population's first members are the start points; its cost is recomputed
        # here only for the record (one cheap simulation)
        start_cost = float(problem(rows[:1])[0])
    if search.refine:
        found = _compass(
            problem,
            found,
            box,
            iterations=search.refine_iterations,
            progress=report(search.generations),
        )
    if progress is not None:
        progress(total, total, found.cost)
    return found, start_cost


def _compare(problem: TuningProblem, x: np.ndarray) -> tuple[dict[str, float], dict]:
    """Costs and runs of the tuned point, the current default and (FOPID) the default PID."""
    labels = ["tuned", "default"] + (["pid"] if problem.kind == "fopid" else [])
    points = [x, _default_point(problem)]
    if problem.kind == "fopid":
        points.append(_pid_point(problem))
    batch = problem.simulate(np.stack(points))
    costs = problem.score(batch)
    comparison = {label: float(c) for label, c in zip(labels, costs, strict=True)}
    return comparison, {label: _member(batch, i) for i, label in enumerate(labels)}


def tune_controller(
    problem: TuningProblem | None = None,
    search: SearchOptions | None = None,
    *,
    progress: TuneProgress | None = None,
    compare: bool = True,
) -> TuneResult:
    """Tune a two-loop PID or FOPID on a reference by a batched population search.

    Every generation is ONE simulation of the whole population (gains and orders of shape
    ``(P,)``); then, with ``search.refine``, a batched compass search polishes the best point.
    The cost is described in :class:`TuningProblem`::

        problem = TuningProblem(kind="fopid", topology="paper", duration=5.0)
        result = tune_controller(problem, SearchOptions(popsize=8, generations=3))

    Parameters
    ----------
    problem : TuningProblem, optional
        Controller family, topology, reference, cost, plant and sensor noise
        (``TuningProblem()``, the command's defaults, if omitted). With the default 24 V
        ``voltage_cap`` the tuned loops never saturate a 24 V drive on the tuning run.
    search : SearchOptions, optional
        Method, population, generations, bounds, seed, refinement and start points
        (``SearchOptions()`` if omitted).
    progress : callable, optional
        Called as ``progress(step, total, best_cost)`` after each generation and refinement
        batch (``total = generations + refine_iterations``; the last call has step = total).
    compare : bool
        Simulate the tuned gains against the defaults (fills ``comparison`` and ``runs``).

    Returns
    -------
    TuneResult

    Raises
    ------
    ConfigError
        For any invalid option; the message names the field (``tune.cost``, ...).
    """
    problem = TuningProblem() if problem is None else problem
    search = SearchOptions() if search is None else search
    box = _search_box(problem, search)
    rows = _start_rows(problem, search, box)
    wall = time.perf_counter()
    found, start_cost = _search(problem, search, box, rows, progress)
    wall = time.perf_counter() - wall
    result = TuneResult(
        kind=problem.kind,
        topology=problem.topology,
        gains=problem.gains(found.x),
        x=np.array(found.x, dtype=float),
        parameter_names=problem.names,
        cost=float(found.cost),
        history=list(found.history),
        start_cost=start_cost,
        nfev=found.nfev,
        wall_time=wall,
        method=found.method,
        settings=problem.settings() | search.settings(box),
    )
    if compare:
        result.comparison, result.runs = _compare(problem, found.x)
    return result
