"""Population search for controller parameters, each generation one batched simulation.

:func:`particle_swarm` and :func:`differential_evolution` minimise a *batched* cost: a function
taking a population ``(P, d)`` and returning ``(P,)`` costs, which for controller tuning is one
vectorised closed-loop simulation of P vehicles with P parameter sets. :func:`refine` polishes
the best point with a bounded Nelder–Mead search.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from agvtrack.errors import ConfigError

BatchedCost = Callable[[np.ndarray], np.ndarray]
Progress = Callable[[int, float], None]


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
        Best cost after each generation (and after refinement, if any).
    nfev : int
        Number of cost evaluations (population members simulated).
    method : str
    """

    x: np.ndarray
    cost: float
    history: list[float] = field(default_factory=list)
    nfev: int = 0
    method: str = ""


def check_bounds(bounds: np.ndarray | list) -> np.ndarray:
    """Validate bounds as an array of shape (d, 2) with finite lower < upper."""
    array = np.asarray(bounds, dtype=float)
    if array.ndim != 2 or array.shape[1] != 2 or array.shape[0] < 1:
        raise ConfigError("tune.bounds", bounds, "a list of [lower, upper] pairs")
    if not np.all(np.isfinite(array)) or np.any(array[:, 0] >= array[:, 1]):
        raise ConfigError("tune.bounds", bounds, "finite pairs with lower < upper")
    return array


def _evaluate(cost: BatchedCost, population: np.ndarray) -> np.ndarray:
    values = np.asarray(cost(population), dtype=float)
    if values.shape != (population.shape[0],):
        raise ValueError(f"cost returned shape {values.shape}; expected ({population.shape[0]},)")
    return np.where(np.isfinite(values), values, np.inf)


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
        Swarm size and number of generations.
    inertia, cognitive, social : float
        Velocity-update coefficients.
    seed : int, optional
        Seed of the random generator.
    initial : ndarray, shape (d,), optional
        A known good point placed in the initial swarm.
    progress : callable, optional
        Called as ``progress(generation, best_cost)``.
    """
    box = check_bounds(bounds)
    low, high = box[:, 0], box[:, 1]
    rng = np.random.default_rng(seed)
    d = box.shape[0]
    positions = low + (high - low) * rng.random((popsize, d))
    if initial is not None:
        positions[0] = np.clip(initial, low, high)
    velocities = 0.1 * (high - low) * rng.uniform(-1, 1, (popsize, d))
    values = _evaluate(cost, positions)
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
        best_positions[g], float(best_values[g]), history, popsize * (generations + 1), "pso"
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

    Parameters are as for :func:`particle_swarm`; ``mutation`` is the differential weight F
    and ``crossover`` the crossover probability CR.
    """
    box = check_bounds(bounds)
    low, high = box[:, 0], box[:, 1]
    rng = np.random.default_rng(seed)
    d = box.shape[0]
    if popsize < 4:
        raise ConfigError("tune.popsize", popsize, "an integer >= 4 for differential evolution")
    population = low + (high - low) * rng.random((popsize, d))
    if initial is not None:
        population[0] = np.clip(initial, low, high)
    values = _evaluate(cost, population)
    history = [float(values.min())]
    index = np.arange(popsize)
    for generation in range(generations):
        picks = np.array([rng.choice(np.delete(index, i), 3, replace=False) for i in index])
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
        population[best], float(values[best]), history, popsize * (generations + 1), "de"
    )


def refine(
    cost: BatchedCost,
    start: SearchResult,
    bounds: np.ndarray | list,
    *,
    iterations: int = 30,
    initial_step: float = 0.05,
    min_step: float = 1e-4,
) -> SearchResult:
    """Polish ``start.x`` by a batched compass (pattern) search.

    Each iteration evaluates the 2d points ``x ± h_i e_i`` in one batch (``h_i`` a fraction of
    the bound width), moves to the best if it improves, and halves the step otherwise; it stops
    when the step is below ``min_step`` of the widths.
    """
    box = check_bounds(bounds)
    low, high = box[:, 0], box[:, 1]
    width = high - low
    d = box.shape[0]
    x, value = np.array(start.x, dtype=float), start.cost
    history, nfev = [*start.history], start.nfev
    step = initial_step
    directions = np.concatenate((np.eye(d), -np.eye(d)))
    for _ in range(iterations):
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
    method = f"{start.method}+pattern" if value < start.cost else start.method
    return SearchResult(x, value, history, nfev, method)
