"""Composable controller wrappers: sensor noise, recording, delay, compute timing.

Each wrapper is itself a :class:`~agvtrack.control.base.Controller` around an ``inner`` one, so
they stack (``Recorder(SensorNoise(Delay(pid, 2), std, seed=1))``) like Gymnasium's wrappers. They
keep the inner controller's ``sample_time`` and forward ``reset`` and ``config``; wrapped
controllers run on the simulator's NumPy loop (a wrapper has no compiled kernel).

``SensorNoise``
    Adds white Gaussian noise to the state the inner controller sees (the plant never sees it),
    with its own seeded generator; optionally the draw of a whole population of which this batch
    is the slice ``members`` (so that a member sees the same noise whatever the chunking).
``Recorder``
    Records, at every sample, the time, what the inner controller saw (optionally a feature
    vector computed from the observation) and what it returned (optionally a target computed
    from the observation and the voltages).
``Delay``
    Delays the inner controller's voltages by a whole number of samples (a transport delay in
    the drive); the output before the first delayed sample is ``initial`` (zero by default).
``StepTimer``
    Measures the wall time of every ``step`` call of the inner controller (its compute per
    control step), passing its outputs through untouched.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from agvtrack.control.base import Controller, Observation
from agvtrack.errors import ConfigError

__all__ = ["Delay", "Recorder", "SensorNoise", "StepTimer"]


class _Wrapper(Controller):
    def __init__(self, inner: Controller) -> None:
        if not isinstance(inner, Controller):
            raise ConfigError("controller.inner", type(inner).__name__, "a Controller")
        self.inner = inner
        self.sample_time = inner.sample_time
        self.name = inner.name

    def reset(self, batch_size: int) -> None:
        self.inner.reset(batch_size)

    def applied(self, voltages: np.ndarray) -> None:
        self.inner.applied(voltages)

    def config(self) -> dict[str, Any]:
        return self.inner.config()


class SensorNoise(_Wrapper):
    """White Gaussian measurement noise on what the inner controller sees.

    Parameters
    ----------
    inner : Controller
    std : array_like, shape (n,)
        Standard deviation per state component (units of that component), >= 0.
    seed : int or numpy.random.SeedSequence
        Seed of the noise generator (restarted at every :meth:`reset`).
    common : bool
        One ``(n,)`` draw per sample shared by all members (else one ``(B, n)`` draw).
    population : int, optional
        Draw ``(population, n)`` standard normals per sample and use the rows ``members``: a
        batch that is a slice of a larger study then sees exactly the noise those members see
        in the whole study's run.
    members : slice, optional
        The rows of the population this batch holds (``slice(start, stop)``), with
        ``population``.

    Examples
    --------
    >>> from agvtrack.control.pid import PIDController
    >>> noisy = SensorNoise(PIDController.default("paper"), [0, 0, 2e-3, 2e-3, 0], seed=1)
    >>> noisy.sample_time
    0.01
    """

    def __init__(
        self,
        inner: Controller,
        std: ArrayLike,
        seed: int = 0,
        *,
        common: bool = False,
        population: int | None = None,
        members: slice | None = None,
    ) -> None:
        super().__init__(inner)
        self.std = np.asarray(std, dtype=float)
        if self.std.ndim != 1 or np.any(self.std < 0) or not np.all(np.isfinite(self.std)):
            raise ConfigError("sensor_noise.std", std, "a 1-D array of finite stds >= 0")
        if (population is None) != (members is None):
            raise ConfigError(
                "sensor_noise.members", members, "given together with population (or neither)"
            )
        if population is not None and (
            isinstance(population, bool) or int(population) != population or population < 1
        ):
            raise ConfigError("sensor_noise.population", population, "an integer >= 1")
        if common and population is not None:
            raise ConfigError("sensor_noise.common", common, "False when population is given")
        self.seed = seed
        self.common = bool(common)
        self.population = None if population is None else int(population)
        self.members = members
        self._rng = np.random.default_rng(seed)

    def reset(self, batch_size: int) -> None:
        if self.population is not None:
            rows = range(self.population)[self.members]
            if len(rows) != batch_size:
                raise ConfigError(
                    "sensor_noise.members",
                    self.members,
                    f"{batch_size} rows of the population of {self.population}",
                )
        self._rng = np.random.default_rng(self.seed)
        super().reset(batch_size)

    def step(self, obs: Observation) -> np.ndarray:
        n = obs.state.shape[-1]
        if self.std.shape != (n,):
            raise ConfigError("sensor_noise.std", self.std.tolist(), f"{n} standard deviations")
        if self.population is not None:
            draw = self._rng.standard_normal((self.population, n))[self.members]
        elif self.common:
            draw = self._rng.standard_normal(n)
        else:
            draw = self._rng.standard_normal(obs.state.shape)
        measured = obs.state + self.std * draw
        return self.inner.step(Observation(obs.t, measured, obs.reference))


class Recorder(_Wrapper):
    """Record what the inner controller saw and returned at every sample.

    Parameters
    ----------
    inner : Controller
    features : callable ``(Observation) -> array (B, f)``, optional
        Feature vector to record per sample (default: the observed state).
    targets : callable ``(Observation, voltages) -> array (B, g)``, optional
        Target to record per sample (default: the returned voltages ``(B, 2)`` [V]).

    Attributes
    ----------
    t : ndarray, shape (K,)
        Sample times [s] after a run of K samples.
    features, targets : ndarray, shapes (B, K, f) and (B, K, g)
        The recorded rows (built on first access after a run).

    Examples
    --------
    >>> from agvtrack.control.pid import PIDController
    >>> from agvtrack.sim import simulate
    >>> from agvtrack.trajectory import Circle
    >>> from agvtrack.vehicle import Vehicle
    >>> rec = Recorder(PIDController.default("paper"))
    >>> _ = simulate(Vehicle(), rec, Circle(), duration=0.5)
    >>> rec.features.shape, rec.targets.shape
    ((1, 50, 5), (1, 50, 2))
    """

    def __init__(
        self,
        inner: Controller,
        features: Callable[[Observation], np.ndarray] | None = None,
        targets: Callable[[Observation, np.ndarray], np.ndarray] | None = None,
    ) -> None:
        super().__init__(inner)
        self._feature_fn = features
        self._target_fn = targets
        self._times: list[float] = []
        self._features: list[np.ndarray] = []
        self._targets: list[np.ndarray] = []

    def reset(self, batch_size: int) -> None:
        super().reset(batch_size)
        self._times, self._features, self._targets = [], [], []

    def step(self, obs: Observation) -> np.ndarray:
        voltages = np.asarray(self.inner.step(obs), dtype=float)
        feature = obs.state if self._feature_fn is None else self._feature_fn(obs)
        target = voltages if self._target_fn is None else self._target_fn(obs, voltages)
        self._times.append(float(obs.t))
        self._features.append(np.array(feature, dtype=float, ndmin=2))
        self._targets.append(np.array(target, dtype=float, ndmin=2))
        return voltages

    @property
    def t(self) -> np.ndarray:
        return np.asarray(self._times)

    @property
    def features(self) -> np.ndarray:
        return _stack(self._features)

    @property
    def targets(self) -> np.ndarray:
        return _stack(self._targets)


def _stack(rows: list[np.ndarray]) -> np.ndarray:
    if not rows:
        return np.zeros((0, 0, 0))
    return np.stack(rows, axis=1)


class Delay(_Wrapper):
    """Delay the inner controller's voltages by ``samples`` controller samples.

    Parameters
    ----------
    inner : Controller
    samples : int
        Delay in samples (>= 0; 0 passes the voltages through). The delay in seconds is
        ``samples * inner.sample_time``.
    initial : array_like, shape (2,), optional
        Voltages [V] output before the first delayed value arrives (default zero).

    Notes
    -----
    The actuator's saturation notification is not forwarded: the applied voltage belongs to an
    output the inner controller produced ``samples`` samples earlier, and anti-windup on a
    stale value would be wrong. Limit the inner controller's own output instead.
    """

    def __init__(self, inner: Controller, samples: int, initial: ArrayLike = (0.0, 0.0)) -> None:
        super().__init__(inner)
        if isinstance(samples, bool) or int(samples) != samples or samples < 0:
            raise ConfigError("delay.samples", samples, "an integer >= 0")
        self.samples = int(samples)
        self.initial = np.asarray(initial, dtype=float)
        if self.initial.shape != (2,) or not np.all(np.isfinite(self.initial)):
            raise ConfigError("delay.initial", initial, "two finite voltages [V]")
        self._queue: list[np.ndarray] = []

    def reset(self, batch_size: int) -> None:
        super().reset(batch_size)
        start = np.broadcast_to(self.initial, (batch_size, 2)).copy()
        self._queue = [start.copy() for _ in range(self.samples)]

    def step(self, obs: Observation) -> np.ndarray:
        voltages = np.asarray(self.inner.step(obs), dtype=float)
        if self.samples == 0:
            return voltages
        self._queue.append(voltages.copy())
        return self._queue.pop(0)

    def applied(self, voltages: np.ndarray) -> None:
        """Forwarded only without delay (see the class notes)."""
        if self.samples == 0:
            self.inner.applied(voltages)

    def config(self) -> dict[str, Any]:
        return {**self.inner.config(), "delay_samples": self.samples}


class StepTimer(_Wrapper):
    """Measure the inner controller's compute per control step.

    The inner controller's voltages are returned as they are (the same array object), so a timed
    run is bit-identical to an untimed one; the wall time of each of its ``step`` calls is
    recorded (restarted at every :meth:`reset`).

    Parameters
    ----------
    inner : Controller
    clock : callable ``() -> float``, optional
        Monotonic clock [s] (default :func:`time.perf_counter`).

    Attributes
    ----------
    step_seconds : ndarray, shape (K,)
        Wall time of each of the K ``step`` calls of the last run [s] (all members together).
    seconds : float
        Their sum [s].
    calls : int
        K, the number of ``step`` calls.

    Examples
    --------
    >>> from agvtrack.config import scenario_from_config
    >>> scenario = scenario_from_config({"controller": {"name": "pid"}, "sim": {"duration": 0.5}})
    >>> scenario.controller = StepTimer(scenario.controller)
    >>> _ = scenario.run()
    >>> scenario.controller.calls, scenario.controller.step_seconds.shape
    (50, (50,))
    """

    def __init__(self, inner: Controller, clock: Callable[[], float] = time.perf_counter) -> None:
        super().__init__(inner)
        self._clock = clock
        self._durations: list[float] = []
        self.seconds = 0.0

    def reset(self, batch_size: int) -> None:
        self._durations, self.seconds = [], 0.0
        super().reset(batch_size)

    def step(self, obs: Observation) -> np.ndarray:
        start = self._clock()
        out = self.inner.step(obs)
        elapsed = self._clock() - start
        self._durations.append(elapsed)
        self.seconds += elapsed
        return out

    @property
    def calls(self) -> int:
        return len(self._durations)

    @property
    def step_seconds(self) -> np.ndarray:
        return np.asarray(self._durations, dtype=float)
