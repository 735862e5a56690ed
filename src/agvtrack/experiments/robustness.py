"""Monte-Carlo robustness study: controllers against a population of perturbed plants.

Each sample is one plant drawn around the nominal :class:`~agvtrack.vehicle.VehicleParams`
(every varied field uniformly within ``±variation`` of its nominal value), one initial pose
offset and one realisation of the sensor noise. Every controller meets the **same** samples, so
the comparison is paired: sample ``i`` is the same vehicle, start and noise for all of them.

The study is batch-first: one controller's sample set is one :func:`agvtrack.sim.simulate` call
with array-valued vehicle parameters of shape ``(B,)`` (optionally split into chunks of
``chunk_size`` members). Chunks are independent tasks described by plain data
(:class:`ChunkTask`: a :func:`~agvtrack.control.make_controller` table, the nominal parameters
and the chunk's parameter arrays), so they run in-process or on a dask cluster with the same
function and give the same bits.

Model-based controllers (Kanayama's computed torque) are always built with the **nominal**
model: the perturbed plant is what they do not know. That model mismatch is what a robustness
study measures.

Random streams are keyed by purpose (one per varied field, one for the pose offsets, one for
the noise), so the values of sample ``i`` do not depend on the chunking, on the number of
samples drawn after it or on which other fields are varied.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from agvtrack import _validate as check
from agvtrack._validate import check_memory, simulation_bytes
from agvtrack.config import load_study_config
from agvtrack.control import make_controller
from agvtrack.control.base import Controller
from agvtrack.control.wrappers import SensorNoise
from agvtrack.defaults import SENSOR_NOISE, VOLTAGE_LIMIT
from agvtrack.errors import ConfigError, DistributedError
from agvtrack.metrics import SUMMARY_KEYS
from agvtrack.sim import SimResult, simulate
from agvtrack.trajectory import Circle, Reference, make_reference
from agvtrack.vehicle import Vehicle, VehicleParams

__all__ = [
    "DEFAULT_VARIATIONS",
    "DEFAULT_POSE_OFFSET_STD",
    "DEFAULT_MEASUREMENT_NOISE",
    "VARIABLE_FIELDS",
    "STATISTICS",
    "ChunkCache",
    "ChunkTask",
    "RobustnessResult",
    "StudySettings",
    "check_study",
    "draw_samples",
    "load_study_config",
    "rank_correlation",
    "run_chunk",
    "run_study",
    "robustness_study",
    "summarize",
]

#: Relative half-widths of the default study: each value is drawn uniformly in
#: ``[1 - w, 1 + w] × nominal``. ``torque_constant`` also sets ``backemf_constant``
#: (k_m = k_b keeps the motor's energy balance).
DEFAULT_VARIATIONS: dict[str, float] = {
    "mass": 0.2,
    "inertia": 0.2,
    "friction_linear": 0.2,
    "friction_angular": 0.2,
    "armature_resistance": 0.2,
    "torque_constant": 0.2,
}
#: Standard deviations of the initial pose offset ``[dx, dy, dθ]`` [m, m, rad].
DEFAULT_POSE_OFFSET_STD: tuple[float, float, float] = (0.05, 0.05, 0.05)
#: Sensor noise per state component (the project's default sensor: σ_θ = 2 mrad, σ_v = 2 mm/s).
DEFAULT_MEASUREMENT_NOISE: tuple[float, ...] = SENSOR_NOISE

#: Fields that may be varied (``backemf_constant`` follows ``torque_constant``).
VARIABLE_FIELDS: tuple[str, ...] = tuple(
    f.name for f in fields(VehicleParams) if f.name not in ("track_reading", "backemf_constant")
)
#: Statistics of :func:`summarize`, per metric.
STATISTICS: tuple[str, ...] = ("median", "p05", "p95", "worst")

# random stream keys (SeedSequence spawn keys): one per varied field, then these two
_POSE_STREAM = 1000
_NOISE_STREAM = 1001
_STAT_QUANTILES = {"median": 0.5, "p05": 0.05, "p95": 0.95}


def _stream(seed: int, key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(key,)))


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------
def _check_variations(variations: Mapping[str, Any] | None) -> dict[str, float]:
    if variations is None:
        return {}
    if not isinstance(variations, Mapping):
        raise ConfigError("variations", variations, "a mapping of field name -> relative width")
    out: dict[str, float] = {}
    for key, value in variations.items():
        name = f"variations.{key}"
        if key == "backemf_constant":
            raise ConfigError(
                name,
                value,
                "no separate entry: backemf_constant follows torque_constant (k_m = k_b)",
            )
        if key not in VARIABLE_FIELDS:
            raise ConfigError(name, value, f"a VehicleParams field among {list(VARIABLE_FIELDS)}")
        allowed = "a relative half-width in [0, 1) (0.2: uniform in [0.8, 1.2] × nominal)"
        if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
            raise ConfigError(name, value, allowed)
        if not (math.isfinite(value) and 0.0 <= value < 1.0):
            raise ConfigError(name, value, allowed)
        out[key] = float(value)
    return out


def _check_stds(name: str, value: Any, size: int) -> np.ndarray | None:
    """``size`` standard deviations >= 0, or None."""
    return None if value is None else check.array(name, value, (size,), "nonneg")


def _check_nominal(nominal: VehicleParams | None) -> VehicleParams:
    if nominal is None:
        return VehicleParams()
    if not isinstance(nominal, VehicleParams):
        raise ConfigError("nominal", type(nominal).__name__, "a VehicleParams")
    if nominal.is_batched:
        raise ConfigError("nominal", "array-valued VehicleParams", "scalar VehicleParams fields")
    return nominal


_LIMITED = ("pid", "fopid", "kanayama", "nn")


def _check_controllers(
    controllers: Mapping[str, Any], nominal: VehicleParams, voltage_limit: float | None
) -> dict[str, dict[str, Any]]:
    if not isinstance(controllers, Mapping) or not controllers:
        raise ConfigError(
            "controllers", controllers, "a non-empty mapping label -> controller name or table"
        )
    out: dict[str, dict[str, Any]] = {}
    for label, spec in controllers.items():
        if not isinstance(label, str) or not label:
            raise ConfigError("controllers", label, "labels that are non-empty strings")
        if isinstance(spec, str):
            table: dict[str, Any] = {"name": spec}
        elif isinstance(spec, Mapping):
            table = dict(spec)
            table.setdefault("name", label)
        else:
            raise ConfigError(f"controllers.{label}", spec, "a controller name or table")
        if voltage_limit is not None and table["name"] in _LIMITED:
            # the controller's own limit drives its anti-windup; match the amplifier's
            table.setdefault("voltage_limit", voltage_limit)
        try:
            make_controller(table, nominal)
        except ConfigError as exc:
            sub = exc.field.removeprefix("controller.")
            raise ConfigError(f"controllers.{label}.{sub}", exc.value, exc.allowed) from None
        out[label] = table
    return out


# --------------------------------------------------------------------------------------------
# samples
# --------------------------------------------------------------------------------------------
def draw_samples(
    nominal: VehicleParams,
    variations: Mapping[str, float],
    samples: int,
    seed: int,
    pose_offset_std: np.ndarray | None,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], np.ndarray]:
    """Draw the perturbed plants and initial pose offsets of a study.

    Parameters
    ----------
    nominal : VehicleParams
        Nominal (scalar) parameters.
    variations : mapping of str to float
        Field -> relative half-width ``w``: the value is ``nominal × U(1 − w, 1 + w)``.
    samples : int
        Number of samples S.
    seed : int
        Study seed (>= 0).
    pose_offset_std : ndarray of shape (3,), optional
        Standard deviations of ``[dx, dy, dθ]`` [m, m, rad]; zero offsets if ``None``.

    Returns
    -------
    factors : dict of str to ndarray, shape (S,)
        Relative factor ``value / nominal`` of each varied field (``backemf_constant`` shares
        the factor of ``torque_constant``).
    params : dict of str to ndarray, shape (S,)
        The drawn values in the field's unit.
    pose_offset : ndarray, shape (S, 3)
        Initial pose offsets [m, m, rad].
    """
    factors: dict[str, np.ndarray] = {}
    params: dict[str, np.ndarray] = {}
    for name, width in variations.items():
        rng = _stream(seed, VARIABLE_FIELDS.index(name))
        factor = 1.0 + width * rng.uniform(-1.0, 1.0, samples)
        factors[name] = factor
        params[name] = float(getattr(nominal, name)) * factor
        if name == "torque_constant":
            factors["backemf_constant"] = factor
            params["backemf_constant"] = float(nominal.backemf_constant) * factor
    if pose_offset_std is None:
        pose_offset = np.zeros((samples, 3))
    else:
        pose_offset = pose_offset_std * _stream(seed, _POSE_STREAM).standard_normal((samples, 3))
    return factors, params, pose_offset


# --------------------------------------------------------------------------------------------
# one chunk: a picklable description and the function that runs it (locally or on a worker)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ChunkTask:
    """Everything one chunk needs, as plain data (sent to dask workers as it is).

    Attributes
    ----------
    label : str
        Controller label.
    controller : dict
        :func:`~agvtrack.control.make_controller` table.
    nominal : dict
        Nominal :class:`VehicleParams` (``to_dict``), the model of model-based controllers.
    params : dict of str to ndarray, shape (b,)
        The chunk's drawn parameter values.
    pose_offset : ndarray, shape (b, 3)
        Initial pose offsets [m, m, rad].
    start, stop, samples : int
        The chunk is samples ``start:stop`` of ``samples``.
    reference : dict
        ``Reference.to_dict()``.
    duration, dt : float
        Simulated time and RK4 step [s].
    voltage_limit : float or None
        Amplifier limit [V].
    noise_std : tuple of float or None
        Sensor noise per state component.
    seed : int
        Study seed (the noise stream is derived from it).
    """

    label: str
    controller: dict[str, Any]
    nominal: dict[str, Any]
    params: dict[str, np.ndarray]
    pose_offset: np.ndarray
    start: int
    stop: int
    samples: int
    reference: dict[str, Any]
    duration: float
    dt: float
    voltage_limit: float | None
    noise_std: tuple[float, ...] | None
    seed: int


def _build(task: ChunkTask) -> tuple[Vehicle, Controller, Reference]:
    nominal = VehicleParams.from_dict(task.nominal)
    plant = nominal.replace(**task.params) if task.params else nominal
    controller = make_controller(task.controller, nominal)  # the NOMINAL model
    if task.noise_std is not None:
        # Sample i sees the same noise whatever the chunking: every controller sample draws
        # the noise of all S samples from the study's noise stream and keeps this chunk's rows.
        controller = SensorNoise(
            controller,
            np.asarray(task.noise_std, dtype=float),
            np.random.SeedSequence(task.seed, spawn_key=(_NOISE_STREAM,)),
            population=task.samples,
            members=slice(task.start, task.stop),
        )
    reference_options = dict(task.reference)
    reference = make_reference(reference_options.pop("name"), **reference_options)
    return Vehicle(plant), controller, reference


def simulate_chunk(task: ChunkTask) -> SimResult:
    """Simulate one chunk: one batched run of ``stop − start`` members (time series kept)."""
    vehicle, controller, reference = _build(task)
    return simulate(
        vehicle,
        controller,
        reference,
        duration=task.duration,
        dt=task.dt,
        batch_size=task.stop - task.start,
        pose_offset=task.pose_offset,
        voltage_limit=task.voltage_limit,
        on_divergence="flag",
    )


def run_chunk(task: ChunkTask) -> dict[str, np.ndarray]:
    """Run one chunk and return its metrics (the unit of work of a local or dask run).

    Returns
    -------
    dict of str to ndarray, shape (b,)
        Every key of :data:`agvtrack.metrics.SUMMARY_KEYS` and ``"diverged"`` (bool).
    """
    result = simulate_chunk(task)
    out = result.metrics()
    out["diverged"] = result.diverged.copy()
    return out


# --------------------------------------------------------------------------------------------
# statistics
# --------------------------------------------------------------------------------------------
def _quantile(sorted_values: np.ndarray, q: float) -> float:
    """Linear-interpolation quantile of sorted finite-or-+inf values (inf stays inf, no NaN)."""
    position = q * (sorted_values.size - 1)
    lo = math.floor(position)
    hi = min(lo + 1, sorted_values.size - 1)
    frac = position - lo
    a, b = float(sorted_values[lo]), float(sorted_values[hi])
    if frac == 0.0 or a == b:
        return a
    if math.isinf(b):
        return math.inf
    return a + (b - a) * frac


def summarize(
    metrics: Mapping[str, np.ndarray], diverged: np.ndarray
) -> dict[str, dict[str, float | None] | float | int]:
    """Median, 5th/95th percentiles and worst value of every metric over the samples.

    Parameters
    ----------
    metrics : mapping of str to ndarray, shape (S,)
        Per-sample metrics of one controller.
    diverged : ndarray of bool, shape (S,)
        Diverged samples; they are left out of the statistics and counted in
        ``share_diverged``.

    Returns
    -------
    dict
        ``metric -> {"median", "p05", "p95", "worst"}`` (worst = largest; every metric is
        "lower is better"; ``None`` when every sample diverged), ``"share_diverged"`` in [0, 1]
        and ``"n_valid"``.
    """
    diverged = np.asarray(diverged, dtype=bool)
    keep = ~diverged
    out: dict[str, Any] = {}
    for key, values in metrics.items():
        valid = np.sort(np.asarray(values, dtype=float)[keep])
        if valid.size == 0:
            out[key] = dict.fromkeys(STATISTICS)
            continue
        stats: dict[str, float | None] = {
            name: _quantile(valid, q) for name, q in _STAT_QUANTILES.items()
        }
        stats["worst"] = float(valid[-1])
        out[key] = {name: stats[name] for name in STATISTICS}
    out["share_diverged"] = float(diverged.mean()) if diverged.size else 0.0
    out["n_valid"] = int(keep.sum())
    return out


def rank_correlation(x: np.ndarray, y: np.ndarray) -> float | None:
    """Spearman rank correlation of two samples (``None`` if either is constant or n < 3).

    Ranks by ``argsort`` (ties get distinct ranks, which is harmless for continuous draws).
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.size < 3 or np.ptp(x) == 0 or np.ptp(y) == 0 or not np.all(np.isfinite(y)):
        return None
    rx = np.argsort(np.argsort(x)).astype(float)
    ry = np.argsort(np.argsort(y)).astype(float)
    return float(np.corrcoef(rx, ry)[0, 1])


# --------------------------------------------------------------------------------------------
# the study
# --------------------------------------------------------------------------------------------
@dataclass
class RobustnessResult:
    """Outcome of :func:`robustness_study`.

    Attributes
    ----------
    controllers : dict of str to dict
        Label -> resolved ``make_controller`` table.
    metrics : dict of str to dict of str to ndarray, shape (S,)
        Label -> metric (every key of :data:`agvtrack.metrics.SUMMARY_KEYS`) -> per sample.
    diverged : dict of str to ndarray of bool, shape (S,)
        Label -> diverged samples.
    summary : dict
        Label -> :func:`summarize` of that controller.
    worst_sample : dict of str to int
        Label -> index of its worst sample (the first diverged one, else the largest position
        RMSE).
    factors, params : dict of str to ndarray, shape (S,)
        Relative factors and drawn values of the varied fields (see :func:`draw_samples`).
    pose_offset : ndarray, shape (S, 3)
        Initial pose offsets [m, m, rad].
    nominal : VehicleParams
        The nominal plant (and the model of model-based controllers).
    reference : Reference
        The tracked reference.
    settings : dict
        Samples, seed, variations, noise, chunking and simulation settings (JSON-ready).
    """

    controllers: dict[str, dict[str, Any]]
    metrics: dict[str, dict[str, np.ndarray]]
    diverged: dict[str, np.ndarray]
    summary: dict[str, dict[str, Any]]
    worst_sample: dict[str, int]
    factors: dict[str, np.ndarray]
    params: dict[str, np.ndarray]
    pose_offset: np.ndarray
    nominal: VehicleParams
    reference: Reference
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def samples(self) -> int:
        """Number of samples S."""
        return int(self.pose_offset.shape[0])

    def task(self, label: str, start: int = 0, stop: int | None = None) -> ChunkTask:
        """The :class:`ChunkTask` of samples ``start:stop`` of controller ``label``."""
        if label not in self.controllers:
            raise ConfigError("label", label, f"one of {list(self.controllers)}")
        stop = self.samples if stop is None else stop
        if not 0 <= start < stop <= self.samples:
            raise ConfigError("samples", (start, stop), f"0 <= start < stop <= {self.samples}")
        s = self.settings
        noise = s["measurement_noise"]
        return ChunkTask(
            label=label,
            controller=self.controllers[label],
            nominal=self.nominal.to_dict(),
            params={k: v[start:stop] for k, v in self.params.items()},
            pose_offset=self.pose_offset[start:stop],
            start=start,
            stop=stop,
            samples=self.samples,
            reference=self.reference.to_dict(),
            duration=s["duration"],
            dt=s["dt"],
            voltage_limit=s["voltage_limit"],
            noise_std=None if noise is None else tuple(noise),
            seed=s["seed"],
        )

    def simulate_sample(self, label: str, index: int) -> SimResult:
        """Re-run one sample of one controller as a one-member simulation (time series kept).

        Used for the worst-case paths; the sample sees the same plant, offset and noise.
        """
        return simulate_chunk(self.task(label, index, index + 1))

    def sensitivity(self, metric: str = "position_rmse") -> dict[str, dict[str, float | None]]:
        """Spearman rank correlation of a metric with every drawn quantity, per controller.

        Over the samples that did not diverge; keys are the varied fields
        (``backemf_constant`` left out: it equals ``torque_constant``'s factor) and
        ``pose_offset_x``, ``pose_offset_y``, ``pose_offset_theta``.

        Returns
        -------
        dict
            Label -> quantity -> correlation in [-1, 1] (``None`` if undefined).
        """
        drawn = {k: v for k, v in self.factors.items() if k != "backemf_constant"}
        drawn |= {f"pose_offset_{a}": self.pose_offset[:, j] for j, a in enumerate("xy")}
        drawn["pose_offset_theta"] = self.pose_offset[:, 2]
        out: dict[str, dict[str, float | None]] = {}
        for label in self.controllers:
            ok = ~self.diverged[label]
            values = self.metrics[label][metric][ok]
            out[label] = {k: rank_correlation(v[ok], values) for k, v in drawn.items()}
        return out

    def to_json(self) -> dict[str, Any]:
        """The study as JSON-ready data: settings, summary and per-sample metrics."""
        return {
            "settings": self.settings,
            "nominal": self.nominal.to_dict(),
            "reference": self.reference.to_dict(),
            "controllers": self.controllers,
            "summary": self.summary,
            "worst_sample": self.worst_sample,
            "rank_correlation": {
                key: self.sensitivity(key)
                for key in ("position_rmse", "heading_rmse", "speed_rmse")
            },
            "per_sample": {
                label: {
                    **{k: v.tolist() for k, v in self.metrics[label].items()},
                    "diverged": self.diverged[label].tolist(),
                }
                for label in self.controllers
            },
        }

    def sample_arrays(self) -> dict[str, np.ndarray]:
        """The drawn samples as arrays for an NPZ file (``factor_*``, ``param_*``, offsets)."""
        arrays: dict[str, np.ndarray] = {"pose_offset": self.pose_offset}
        arrays |= {f"factor_{k}": v for k, v in self.factors.items()}
        arrays |= {f"param_{k}": v for k, v in self.params.items()}
        return arrays


def robustness_study(
    controllers: Mapping[str, str | Mapping[str, Any]],
    reference: Reference | None = None,
    *,
    samples: int = 200,
    seed: int = 0,
    variations: Mapping[str, float] | None = DEFAULT_VARIATIONS,
    pose_offset_std: Sequence[float] | None = DEFAULT_POSE_OFFSET_STD,
    measurement_noise: Sequence[float] | None = DEFAULT_MEASUREMENT_NOISE,
    voltage_limit: float | None = VOLTAGE_LIMIT,
    nominal: VehicleParams | None = None,
    duration: float | None = None,
    dt: float = 0.01,
    chunk_size: int | None = None,
    client: Any = None,
    progress: Callable[[int, int], None] | None = None,
    cache_dir: str | Path | None = None,
    worker_timeout: float = 60.0,
    retries: int = 2,
) -> RobustnessResult:
    """Run every controller on the same Monte-Carlo population of perturbed plants.

    Parameters
    ----------
    controllers : mapping of str to str or dict
        Label -> controller name or :func:`~agvtrack.control.make_controller` table
        (``{"name": "fopid", "topology": "mixer"}``; ``name`` defaults to the label). Without
        an own ``voltage_limit`` pid/fopid/kanayama/nn get ``voltage_limit`` (their
        anti-windup then knows the amplifier's limit).
    reference : Reference, optional
        Trajectory to track; the paper's circle by default.
    samples : int
        Number of samples S (>= 1).
    seed : int
        Seed (>= 0) of the plants, pose offsets and noise.
    variations : mapping of str to float, optional
        Field -> relative half-width ``w`` in [0, 1): the field is drawn uniformly in
        ``[1 − w, 1 + w] × nominal``. Default :data:`DEFAULT_VARIATIONS` (±20 % on mass,
        inertia, both frictions, armature resistance and the motor constant
        ``torque_constant``, which ``backemf_constant`` follows). ``{}`` or ``None``: the
        nominal plant for every sample.
    pose_offset_std : sequence of 3 floats, optional
        Standard deviations of the Gaussian initial offset ``[dx, dy, dθ]`` [m, m, rad].
    measurement_noise : sequence of floats, optional
        Sensor noise standard deviation per state component (state units); default σ_θ =
        2 mrad, σ_v = 2 mm/s. ``None``: no noise.
    voltage_limit : float, optional
        Amplifier limit [V] (``None``: unlimited).
    nominal : VehicleParams, optional
        Nominal plant (scalar fields); Tables 1–2 by default.
    duration : float, optional
        Simulated time [s]; the reference's duration by default.
    dt : float
        RK4 step [s].
    chunk_size : int, optional
        Members per simulation; one simulation per controller if ``None``.
    client : dask.distributed.Client, optional
        Run the chunks as tasks on this client (``client.map``); in-process if ``None``.
        Results are bit-identical either way.
    progress : callable ``(done, total) -> None``, optional
        Called after every finished chunk.
    cache_dir : path-like, optional
        Keep every finished chunk in this folder (:class:`ChunkCache`) and reuse the chunks
        found there: a study interrupted (a lost cluster, Ctrl-C) resumes where it stopped.
    worker_timeout : float
        With ``client``: seconds without any connected worker, or without the scheduler,
        after which the study stops with :class:`~agvtrack.errors.DistributedError` [s].
    retries : int
        With ``client``: times a chunk is resubmitted after its worker failed.

    Returns
    -------
    RobustnessResult

    Raises
    ------
    ConfigError
        For a bad option, naming it (``variations.mass``, ``controllers.nn.orientation`` ...),
        and for a study whose planned memory exceeds :func:`agvtrack._validate.memory_limit`.
    DistributedError
        When the cluster is lost (see ``worker_timeout``); finished chunks are in ``cache_dir``.
    """
    settings = check_study(
        controllers,
        reference,
        samples=samples,
        seed=seed,
        variations=variations,
        pose_offset_std=pose_offset_std,
        measurement_noise=measurement_noise,
        voltage_limit=voltage_limit,
        nominal=nominal,
        duration=duration,
        dt=dt,
        chunk_size=chunk_size,
        worker_timeout=worker_timeout,
        retries=retries,
    )
    return run_study(settings, client=client, progress=progress, cache_dir=cache_dir)


@dataclass(frozen=True, eq=False)  # arrays inside: compared by identity
class StudySettings:
    """The checked settings of a robustness study (made by :func:`check_study`).

    Every attribute is in its canonical type: ``controllers`` holds the
    :func:`~agvtrack.control.make_controller` tables (with the study's ``voltage_limit``
    where the controller takes one), ``variations`` the relative half-widths, the standard
    deviations are float arrays (``measurement_noise`` is ``None`` when all are zero),
    ``duration`` and ``dt`` are in seconds, ``worker_timeout`` in seconds.
    """

    controllers: dict[str, dict[str, Any]]
    reference: Reference
    nominal: VehicleParams
    samples: int
    seed: int
    variations: dict[str, float]
    pose_offset_std: np.ndarray | None
    measurement_noise: np.ndarray | None
    voltage_limit: float | None
    duration: float
    dt: float
    chunk_size: int | None
    worker_timeout: float
    retries: int


def check_study(
    controllers: Mapping[str, str | Mapping[str, Any]],
    reference: Reference | None = None,
    *,
    samples: int = 200,
    seed: int = 0,
    variations: Mapping[str, float] | None = DEFAULT_VARIATIONS,
    pose_offset_std: Sequence[float] | None = DEFAULT_POSE_OFFSET_STD,
    measurement_noise: Sequence[float] | None = DEFAULT_MEASUREMENT_NOISE,
    voltage_limit: float | None = VOLTAGE_LIMIT,
    nominal: VehicleParams | None = None,
    duration: float | None = None,
    dt: float = 0.01,
    chunk_size: int | None = None,
    worker_timeout: float = 60.0,
    retries: int = 2,
) -> StudySettings:
    """Check every setting of a study (as :func:`robustness_study` takes them) without running it.

    ``agvtrack robustness`` calls it before its output folder exists, so a bad option or
    configuration value never leaves a folder behind. The parameters are
    :func:`robustness_study`'s (without ``client``, ``progress`` and ``cache_dir``).

    Returns
    -------
    StudySettings
        For :func:`run_study`.

    Raises
    ------
    ConfigError
        For a bad setting, naming it (``variations.mass``, ``controllers.nn.orientation`` ...),
        and for a study whose planned memory exceeds :func:`agvtrack._validate.memory_limit`.
    """
    samples = check.integer("samples", samples, minimum=1)
    seed = check.integer("seed", seed, minimum=0)
    if chunk_size is not None:
        chunk_size = check.integer("chunk_size", chunk_size, minimum=1)
    if voltage_limit is not None:
        voltage_limit = check.positive("voltage_limit", voltage_limit, "V")
    worker_timeout = check.positive("worker_timeout", worker_timeout, "s")
    retries = check.integer("retries", retries, minimum=0)
    nominal = _check_nominal(nominal)
    reference = Circle() if reference is None else reference
    if not isinstance(reference, Reference):
        raise ConfigError("reference", type(reference).__name__, "an agvtrack Reference")
    duration = check.positive("duration", reference.duration if duration is None else duration, "s")
    dt = check.positive("dt", dt, "s")
    if dt > duration:
        raise ConfigError("dt", dt, f"a number in (0, duration = {duration}] [s]")
    widths = _check_variations(variations)
    n_controllers = len(controllers) if isinstance(controllers, Mapping) else 1
    _check_planned_memory(samples, chunk_size, duration / dt, nominal, widths, n_controllers)
    offset_std = _check_stds("pose_offset_std", pose_offset_std, 3)
    noise = _check_stds("measurement_noise", measurement_noise, Vehicle(nominal).n_states)
    if noise is not None and not np.any(noise > 0):
        noise = None
    tables = _check_controllers(controllers, nominal, voltage_limit)

    return StudySettings(
        controllers=tables,
        reference=reference,
        nominal=nominal,
        samples=samples,
        seed=seed,
        variations=widths,
        pose_offset_std=offset_std,
        measurement_noise=noise,
        voltage_limit=voltage_limit,
        duration=duration,
        dt=dt,
        chunk_size=chunk_size,
        worker_timeout=worker_timeout,
        retries=retries,
    )


def run_study(
    settings: StudySettings,
    *,
    client: Any = None,
    progress: Callable[[int, int], None] | None = None,
    cache_dir: str | Path | None = None,
) -> RobustnessResult:
    """Run a study whose settings :func:`check_study` checked (see :func:`robustness_study`).

    Raises
    ------
    ConfigError
        For ``settings`` that are not a :class:`StudySettings` or a ``client`` that is not a
        dask client.
    DistributedError
        When the cluster is lost; finished chunks are in ``cache_dir``.
    """
    if not isinstance(settings, StudySettings):
        raise ConfigError("settings", type(settings).__name__, "a StudySettings (check_study)")
    if client is not None and not (hasattr(client, "map") and hasattr(client, "gather")):
        raise ConfigError("client", type(client).__name__, "a dask.distributed Client or None")
    samples, seed, chunk_size = settings.samples, settings.seed, settings.chunk_size
    offset_std, noise = settings.pose_offset_std, settings.measurement_noise
    voltage_limit, tables = settings.voltage_limit, settings.controllers
    factors, params, pose_offset = draw_samples(
        settings.nominal, settings.variations, samples, seed, offset_std
    )
    record = {
        "samples": samples,
        "seed": seed,
        "variations": dict(settings.variations),
        "pose_offset_std": None if offset_std is None else offset_std.tolist(),
        "measurement_noise": None if noise is None else noise.tolist(),
        "voltage_limit": None if voltage_limit is None else float(voltage_limit),
        "duration": settings.duration,
        "dt": float(settings.dt),
        "chunk_size": chunk_size,
    }
    result = RobustnessResult(
        controllers={label: dict(table) for label, table in tables.items()},
        metrics={},
        diverged={},
        summary={},
        worst_sample={},
        factors=factors,
        params=params,
        pose_offset=pose_offset,
        nominal=settings.nominal,
        reference=settings.reference,
        settings=record,
    )
    size = samples if chunk_size is None else chunk_size
    bounds = [(start, min(start + size, samples)) for start in range(0, samples, size)]
    tasks = [result.task(label, start, stop) for label in tables for start, stop in bounds]
    cache = None if cache_dir is None else ChunkCache(cache_dir)
    outputs = _run_tasks(tasks, client, progress, cache, settings.worker_timeout, settings.retries)
    _merge_chunks(result, outputs, chunks_per_label=len(bounds))
    return result


def _check_planned_memory(
    samples: int,
    chunk_size: int | None,
    steps: float,
    nominal: VehicleParams,
    widths: Mapping[str, float],
    n_controllers: int,
) -> None:
    """Refuse a study whose drawn samples, metrics and one chunk's run exceed the memory limit."""
    members = samples if chunk_size is None else min(chunk_size, samples)
    n_states = Vehicle(nominal).n_states
    per_sample = 8.0 * (2 * len(widths) + 5 + n_controllers * (len(SUMMARY_KEYS) + 1))
    planned = samples * per_sample + simulation_bytes(steps, members, n_states)
    check_memory(
        "samples",
        samples,
        planned,
        f"{samples} samples in chunks of {members} member(s) x {steps:.3g} steps",
    )


def _merge_chunks(
    result: RobustnessResult, outputs: Sequence[Mapping[str, np.ndarray]], chunks_per_label: int
) -> None:
    """Fill ``result``'s metrics, divergence flags, summaries and worst samples from the chunks.

    ``outputs`` holds the chunks of every controller in turn, in sample order.
    """
    for k, label in enumerate(result.controllers):
        parts = outputs[k * chunks_per_label : (k + 1) * chunks_per_label]
        merged = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
        diverged = merged.pop("diverged").astype(bool)
        result.metrics[label] = {key: merged[key] for key in SUMMARY_KEYS}
        result.diverged[label] = diverged
        result.summary[label] = summarize(result.metrics[label], diverged)
        if diverged.any():
            result.worst_sample[label] = int(np.flatnonzero(diverged)[0])
        else:
            result.worst_sample[label] = int(np.argmax(result.metrics[label]["position_rmse"]))


def _task_key(task: ChunkTask) -> str:
    """A digest of everything a chunk's result depends on (the name of its cache file)."""
    import hashlib
    import json

    def plain(value: Any) -> Any:
        if isinstance(value, np.ndarray):
            return {"dtype": str(value.dtype), "shape": value.shape, "hex": value.tobytes().hex()}
        if isinstance(value, Mapping):
            return {str(k): plain(v) for k, v in sorted(value.items())}
        if isinstance(value, list | tuple):
            return [plain(v) for v in value]
        if isinstance(value, float):
            return value.hex()
        return value

    document = {f.name: plain(getattr(task, f.name)) for f in fields(task)}
    text = json.dumps(document, sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:32]


class ChunkCache:
    """Finished chunks of a study, one NPZ file per chunk, so that a rerun resumes.

    The folder is marked as agvtrack's (:func:`agvtrack.io.mark_run_folder`); a file is named by
    the digest of its :class:`ChunkTask`, so a changed study never reuses another's chunks.

    Parameters
    ----------
    folder : path-like
        Where the chunk files live (created on the first :meth:`save`).
    """

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)

    def _path(self, task: ChunkTask) -> Path:
        return self.folder / f"chunk-{_task_key(task)}.npz"

    def load(self, task: ChunkTask) -> dict[str, np.ndarray] | None:
        """The cached output of ``task`` (None if absent or unreadable)."""
        from agvtrack.errors import ModelFileError
        from agvtrack.io import read_npz

        path = self._path(task)
        if not path.is_file():
            return None
        try:
            return read_npz(path, kind="robustness_chunk")
        except ModelFileError:
            return None

    def save(self, task: ChunkTask, output: dict[str, np.ndarray]) -> None:
        """Keep the output of ``task`` (atomically)."""
        from agvtrack.io import is_run_folder, mark_run_folder, write_npz

        if not is_run_folder(self.folder):
            self.folder.mkdir(parents=True, exist_ok=True)
            mark_run_folder(self.folder, "robustness chunks")
        write_npz(self._path(task), output, kind="robustness_chunk")

    def count(self) -> int:
        """Number of chunk files kept."""
        return len(list(self.folder.glob("chunk-*.npz"))) if self.folder.is_dir() else 0

    def clear(self) -> None:
        """Delete the folder (only if it is agvtrack's)."""
        import shutil

        from agvtrack.io import is_run_folder

        if is_run_folder(self.folder):
            shutil.rmtree(self.folder, ignore_errors=True)


def _run_tasks(
    tasks: list[ChunkTask],
    client: Any,
    progress: Callable[[int, int], None] | None,
    cache: ChunkCache | None = None,
    worker_timeout: float = 60.0,
    retries: int = 2,
) -> list[dict[str, np.ndarray]]:
    total = len(tasks)
    results: list[dict[str, np.ndarray] | None] = [None] * total
    if cache is not None:
        for k, task in enumerate(tasks):
            results[k] = cache.load(task)
    done = sum(r is not None for r in results)
    if progress is not None and done:
        progress(done, total)

    def finish(k: int, output: dict[str, np.ndarray]) -> None:
        nonlocal done
        results[k] = output
        if cache is not None:
            cache.save(tasks[k], output)
        done += 1
        if progress is not None:
            progress(done, total)

    pending = [k for k in range(total) if results[k] is None]
    if client is None:
        for k in pending:
            finish(k, run_chunk(tasks[k]))
    elif pending:
        _run_distributed(tasks, pending, client, finish, worker_timeout, retries, cache)
    return [r for r in results if r is not None]


def _lost(what: str, cache: ChunkCache | None, done: int, total: int) -> DistributedError:
    kept = (
        f"; {cache.count()} finished chunk(s) kept in {cache.folder}: run the same command "
        "again to resume"
        if cache is not None
        else ""
    )
    return DistributedError(f"{what} ({done} of {total} chunks finished){kept}")


def _connection_lost(exc: BaseException) -> bool:
    """True for the errors dask raises when the scheduler is gone (cancelled, closed comm)."""
    import asyncio

    name = type(exc).__name__
    return (
        isinstance(exc, OSError | asyncio.CancelledError)
        or "Cancelled" in name
        or "CommClosed" in name
    )


def _run_distributed(
    tasks: list[ChunkTask],
    pending: list[int],
    client: Any,
    finish: Callable[[int, dict[str, np.ndarray]], None],
    worker_timeout: float,
    retries: int,
    cache: ChunkCache | None,
) -> None:
    """Run the pending chunks on ``client``; fetch each result as soon as it is finished.

    Raises :class:`DistributedError` when no worker has been connected for ``worker_timeout``
    seconds, when the scheduler has been unreachable as long, or when a chunk killed workers
    more often than the scheduler allows; the finished chunks are in ``cache`` by then.
    """
    import time

    from dask.distributed import wait

    total = len(tasks)
    futures = {
        client.submit(
            run_chunk, tasks[k], pure=False, retries=retries, key=f"chunk-{k}-{_task_key(tasks[k])}"
        ): k
        for k in pending
    }
    remaining = set(futures)
    trouble_since: float | None = None
    poll = min(1.0, worker_timeout / 4)
    while remaining:
        try:
            finished, _ = wait(list(remaining), timeout=poll, return_when="FIRST_COMPLETED")
        except TimeoutError:
            finished = set()
        except Exception as exc:
            if _connection_lost(exc):
                raise _lost(
                    "lost the dask scheduler", cache, total - len(remaining), total
                ) from None
            raise
        progressed = False
        for future in finished:
            try:
                # Bounded: a chunk can finish and then lose its result with the worker that
                # held it; the scheduler recomputes it, and without workers that never ends.
                output = future.result(timeout=worker_timeout)
            except TimeoutError:
                continue  # not fetched: judged below like any lack of progress
            except Exception as exc:
                done = total - len(remaining)
                if type(exc).__name__ == "KilledWorker":
                    raise _lost(
                        "a chunk's workers died repeatedly (out of memory?)", cache, done, total
                    ) from None
                if _connection_lost(exc):
                    raise _lost("lost the dask scheduler", cache, done, total) from None
                raise
            remaining.discard(future)
            finish(futures[future], output)
            progressed = True
        if progressed:
            trouble_since = None
            continue
        if client.status != "running":
            problem = "lost the dask scheduler"
        else:
            try:
                workers = len(client.scheduler_info()["workers"])
            except (OSError, TimeoutError):
                workers, problem = 0, "lost the dask scheduler"
            else:
                problem = "all dask workers lost" if workers == 0 else ""
        if not problem:
            trouble_since = None
            continue
        now = time.monotonic()
        trouble_since = now if trouble_since is None else trouble_since
        if now - trouble_since >= worker_timeout:
            for future in remaining:
                future.release()
            raise _lost(
                f"{problem}: no progress for {worker_timeout:g} s",
                cache,
                total - len(remaining),
                total,
            )
