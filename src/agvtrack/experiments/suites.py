"""Training and evaluation scenarios for the neural tracker and the benchmark, kept apart.

A :class:`Scenario` is plain data: a reference table for
:func:`agvtrack.trajectory.make_reference`, a duration, how many seeds, and the spread of what
each seed draws (plant perturbation, start offset, sensor noise). A *run* is one scenario and one
seed index; everything random about it comes from its own stream, keyed by the suite, the
scenario's name and the seed index (:func:`draw_run`), so a run's values never depend on how
runs are grouped into batches, chunks or dask tasks.

:data:`TRAINING_SUITE` is what the tracker learns from (and what baselines may be tuned on);
:data:`EVALUATION_SUITE` is what the benchmark scores: other references, speeds and directions,
splines through random waypoints, larger plant perturbations and other noise streams. No
evaluation scenario shares a reference, or a random stream, with a training scenario (tested).
:data:`HOLDOUT_SUITE` is for choices made while training (when to stop, which teacher).

:data:`COVERAGE_TRAINING_SUITE` and :data:`COVERAGE_HOLDOUT_SUITE` are the same pair for a
tracker that must hold the whole speed range forwards and reversing, tight corners, timed speed
changes and motor and wheel mismatch. No two suites share a scenario name, a reference, a
random stream or a draw (tested); every scenario's reference needs less than 24 V in steady
state on its plant (:func:`required_voltage`, tested).
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from agvtrack import defaults
from agvtrack.control.base import Controller
from agvtrack.errors import ConfigError
from agvtrack.trajectory import Reference, make_reference
from agvtrack.vehicle import VehicleParams

__all__ = [
    "COVERAGE_HOLDOUT_SUITE",
    "COVERAGE_TRAINING_SUITE",
    "EVALUATION_SUITE",
    "HOLDOUT_SUITE",
    "NEAR_LIMIT",
    "PERTURBED_FIELDS",
    "PLANT_FIELDS",
    "SENSOR_NOISE",
    "TRAINING_SUITE",
    "RunDraw",
    "Scenario",
    "draw_run",
    "draw_runs",
    "noise_array",
    "quick_suite",
    "required_voltage",
    "run_params",
    "simulate_runs",
]

#: The project's default sensor (:data:`agvtrack.defaults.SENSOR_NOISE`): σ_θ = 2 mrad,
#: σ_v = 2 mm/s (x, y, ω noise-free).
SENSOR_NOISE: tuple[float, ...] = defaults.SENSOR_NOISE
#: Plant fields each seed scales by its own factor in ``[1 − w, 1 + w]`` (by default).
PERTURBED_FIELDS: tuple[str, ...] = ("mass", "inertia", "friction_linear", "friction_angular")
#: The :class:`~agvtrack.vehicle.VehicleParams` fields a scenario may scale.
PLANT_FIELDS: tuple[str, ...] = tuple(
    f.name for f in dataclasses.fields(VehicleParams) if isinstance(f.default, float)
)
#: Suite keys of the random streams (the first entry of every run's spawn key).
TRAINING_STREAM = 11
EVALUATION_STREAM = 23
HOLDOUT_STREAM = 37
COVERAGE_TRAINING_STREAM = 41
COVERAGE_HOLDOUT_STREAM = 53


@dataclass(frozen=True)
class Scenario:
    """One reference and the spread of its seeds.

    Attributes
    ----------
    name : str
        Unique label (also part of every run's random stream key).
    reference : dict
        ``{"name": ..., options}`` for :func:`~agvtrack.trajectory.make_reference`.
    duration : float
        Run length [s].
    seeds : int
        Runs per scenario (1 for a deterministic scenario).
    perturbation : float
        Relative half-width ``w`` of the plant factors (0: nominal plant).
    pose_offset_std : tuple of 3 float
        Standard deviations of the start offset ``[dx, dy, dθ]`` [m, m, rad].
    noise : bool
        Sensor noise :data:`SENSOR_NOISE` on (a stream of its own per run).
    stream : int
        Suite key of the random streams (training and evaluation differ).
    tags : tuple of str
        Free labels.
    plant_factors : dict of str to float
        Fixed factors on :class:`~agvtrack.vehicle.VehicleParams` fields, applied to every seed
        on top of its random spread (``{"armature_resistance": 1.3}``: a hotter motor).
    spread_fields : tuple of str
        The fields each seed scales by its own factor in ``[1 − w, 1 + w]``; the ``k``-th field
        takes the ``k``-th draw of the run's plant stream, so fields appended after
        :data:`PERTURBED_FIELDS` leave the draws of those unchanged.
    plant_change : (float, dict of str to float), optional
        A plant change during the run: from ``time`` [s] > 0 the run's plant has these fields
        scaled (``(20.0, {"mass": 1.5, "inertia": 1.5})``: a payload picked up at 20 s); a run
        cut shorter than ``time`` has no change.
    """

    name: str
    reference: dict[str, Any]
    duration: float
    seeds: int = 10
    perturbation: float = 0.0
    pose_offset_std: tuple[float, float, float] = (0.0, 0.0, 0.0)
    noise: bool = False
    stream: int = EVALUATION_STREAM
    tags: tuple[str, ...] = field(default=())
    plant_factors: Mapping[str, float] = field(default_factory=dict)
    spread_fields: tuple[str, ...] = PERTURBED_FIELDS
    plant_change: tuple[float, Mapping[str, float]] | None = None

    def __post_init__(self) -> None:
        where = f"scenario {self.name!r}"
        object.__setattr__(
            self, "plant_factors", _check_factors(f"{where} plant_factors", self.plant_factors)
        )
        spread = self.spread_fields
        if (
            isinstance(spread, str)
            or not isinstance(spread, Sequence)
            or len(set(spread)) != len(spread)
            or not set(spread) <= set(PLANT_FIELDS)
        ):
            raise ConfigError(
                f"{where} spread_fields", spread, f"distinct fields among {', '.join(PLANT_FIELDS)}"
            )
        object.__setattr__(self, "spread_fields", tuple(spread))
        if self.plant_change is not None:
            change = self.plant_change
            allowed = "a (time [s] > 0, {field: factor}) pair"
            if isinstance(change, str) or not isinstance(change, Sequence) or len(change) != 2:
                raise ConfigError(f"{where} plant_change", change, allowed)
            time, factors = change
            if isinstance(time, bool) or not isinstance(time, int | float) or not time > 0:
                raise ConfigError(f"{where} plant_change", change, allowed)
            if not math.isfinite(time):
                raise ConfigError(f"{where} plant_change", change, allowed)
            checked = _check_factors(f"{where} plant_change factors", factors)
            if not checked:
                raise ConfigError(f"{where} plant_change factors", factors, "at least one field")
            object.__setattr__(self, "plant_change", (float(time), checked))

    @property
    def stochastic(self) -> bool:
        """Whether the seeds differ from one another."""
        return self.perturbation > 0 or self.noise or any(s > 0 for s in self.pose_offset_std)

    def build_reference(self) -> Reference:
        """The reference object (its duration set to the scenario's)."""
        options = dict(self.reference)
        name = options.pop("name")
        if name != "line" or "duration" not in options:
            options["duration"] = self.duration
        return make_reference(name, **options)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (the plant fields only where they differ from the default)."""
        out: dict[str, Any] = {
            "name": self.name,
            "reference": self.reference,
            "duration": self.duration,
            "seeds": self.seeds,
            "perturbation": self.perturbation,
            "pose_offset_std": list(self.pose_offset_std),
            "noise": self.noise,
            "stream": self.stream,
        }
        if self.plant_factors:
            out["plant_factors"] = dict(self.plant_factors)
        if self.spread_fields != PERTURBED_FIELDS:
            out["spread_fields"] = list(self.spread_fields)
        if self.plant_change is not None:
            out["plant_change"] = [self.plant_change[0], dict(self.plant_change[1])]
        return out

    def plant(self, nominal: VehicleParams | None = None) -> VehicleParams:
        """The scenario's plant without the random spread: ``nominal`` scaled by
        :attr:`plant_factors` (the default plant when ``nominal`` is None)."""
        nominal = VehicleParams() if nominal is None else nominal
        return _scaled(nominal, self.plant_factors)

    def changed_plant(self, nominal: VehicleParams | None = None) -> VehicleParams | None:
        """:meth:`plant` after :attr:`plant_change` (None without a change)."""
        if self.plant_change is None:
            return None
        return _scaled(self.plant(nominal), self.plant_change[1])


def _check_factors(where: str, factors: Any) -> dict[str, float]:
    """``{field: factor}``, fields of :data:`PLANT_FIELDS`, finite factors > 0."""
    allowed = f"a mapping of fields among {', '.join(PLANT_FIELDS)} to finite factors > 0"
    if not isinstance(factors, Mapping):
        raise ConfigError(where, factors, allowed)
    out: dict[str, float] = {}
    for name, value in factors.items():
        if name not in PLANT_FIELDS:
            raise ConfigError(f"{where}.{name}", value, allowed)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}.{name}", value, "a finite factor > 0")
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"{where}.{name}", value, "a finite factor > 0")
        out[name] = float(value)
    return out


def _scaled(params: VehicleParams, factors: Mapping[str, float]) -> VehicleParams:
    if not factors:
        return params
    return params.replace(**{f: getattr(params, f) * k for f, k in factors.items()})


@dataclass(frozen=True)
class RunDraw:
    """What one run drew: plant factors, start offset and the seed of its sensor noise.

    ``factors`` are the run's factors on the plant fields: its drawn spread (one per
    :attr:`Scenario.spread_fields`) times the scenario's fixed :attr:`Scenario.plant_factors`.
    """

    factors: dict[str, float]
    pose_offset: np.ndarray
    noise_seed: np.random.SeedSequence | None


def _key(name: str) -> int:
    return zlib.crc32(name.encode("utf-8"))


def draw_run(scenario: Scenario, index: int) -> RunDraw:
    """Draw run ``index`` of ``scenario`` from its own stream (independent of any batching)."""
    if not 0 <= index < scenario.seeds:
        raise ConfigError("run index", index, f"an integer in [0, {scenario.seeds})")
    root = np.random.SeedSequence(scenario.stream, spawn_key=(_key(scenario.name), int(index)))
    plant, pose, noise = root.spawn(3)
    rng = np.random.default_rng(plant)
    w = scenario.perturbation
    factors = {f: float(1.0 + w * rng.uniform(-1.0, 1.0)) for f in scenario.spread_fields}
    for name, fixed in scenario.plant_factors.items():
        factors[name] = factors[name] * fixed if name in factors else fixed
    offset = np.random.default_rng(pose).standard_normal(3) * np.asarray(scenario.pose_offset_std)
    return RunDraw(factors, offset, noise if scenario.noise else None)


def draw_runs(
    scenarios: Sequence[Scenario], runs: int, extra_draws: bool
) -> list[tuple[Scenario, list[RunDraw]]]:
    """The first ``runs`` runs of every scenario (:func:`draw_run`), beside their scenario.

    With ``extra_draws`` a scenario of fewer ``seeds`` than ``runs`` gives ``runs`` runs all the
    same, drawn further along its own stream (the scenario returned has ``seeds`` raised to
    ``runs``); without, it gives its ``seeds`` runs.
    """
    groups = []
    for sc in scenarios:
        count = runs if extra_draws else min(runs, sc.seeds)
        sc = replace(sc, seeds=max(sc.seeds, count))
        groups.append((sc, [draw_run(sc, i) for i in range(count)]))
    return groups


def run_params(nominal: VehicleParams, draws: Sequence[RunDraw]) -> VehicleParams:
    """Vehicle parameters with one value per run (arrays of shape ``(len(draws),)``) for every
    field a run scales (a run that does not scale a field another one does keeps it)."""
    names = list(dict.fromkeys(f for d in draws for f in d.factors))
    changes = {
        f: np.array(
            [
                getattr(nominal, f) * d.factors[f] if f in d.factors else getattr(nominal, f)
                for d in draws
            ]
        )
        for f in names
    }
    return nominal.replace(**changes)


def noise_array(draws: Sequence[RunDraw], samples: int, n_states: int) -> np.ndarray | None:
    """Sensor noise of every run, ``(B, samples, n_states)`` [state units]; None if all quiet."""
    if all(d.noise_seed is None for d in draws):
        return None
    std = np.zeros(n_states)
    std[: len(SENSOR_NOISE)] = SENSOR_NOISE[:n_states]
    out = np.zeros((len(draws), samples, n_states))
    for b, d in enumerate(draws):
        if d.noise_seed is not None:
            out[b] = std * np.random.default_rng(d.noise_seed).standard_normal((samples, n_states))
    return out


def required_voltage(
    scenario: Scenario,
    nominal: VehicleParams | None = None,
    *,
    accelerations: bool = False,
    dt: float = 0.01,
) -> float:
    """Largest motor voltage [V] the scenario's reference needs on its plant without spread.

    At every ``dt`` [s] over the run, the voltages that hold the reference's ``(v, omega)``
    in steady state (:meth:`~agvtrack.vehicle.Vehicle.steady_voltages`), or with
    ``accelerations`` the inverse dynamics that also give its ``dv, domega``
    (``Bbar tau = Mbar nu' + Cbar nu + D nu``; the impulses of a yaw rate that jumps, at the
    corners of a rounded square, are left out). The plant is :meth:`Scenario.plant`, and
    after a :attr:`~Scenario.plant_change` the changed plant.
    """
    from agvtrack.vehicle import Vehicle

    t = np.arange(round(scenario.duration / dt) + 1) * dt
    s = scenario.build_reference().sample(t)
    nu = np.stack([s.v, s.omega], axis=-1)
    peak = 0.0
    switch = math.inf if scenario.plant_change is None else scenario.plant_change[0]
    plants = [(scenario.plant(nominal), t < switch)]
    if scenario.plant_change is not None:
        plants.append((scenario.changed_plant(nominal), t >= switch))
    for params, during in plants:
        vehicle = Vehicle(params)
        if not accelerations:
            volts = vehicle.steady_voltages(s.v, s.omega)
        else:
            state = np.zeros(t.shape + (vehicle.n_states,))
            state[:, 2], state[:, 3], state[:, 4] = s.theta, s.v, s.omega
            force = (
                np.stack([s.dv, s.domega], axis=-1) @ vehicle.mass_matrix().T
                + np.einsum("...ij,...j->...i", vehicle.coriolis_matrix(state), nu)
                + nu @ vehicle.friction_matrix().T
            )
            torques = np.linalg.solve(vehicle.input_matrix(), force[..., None])[..., 0]
            volts = vehicle.voltages_for_torques(state, torques)
        peak = max(peak, float(np.max(np.abs(volts[during]), initial=0.0)))
    return peak


# --------------------------------------------------------------------------------------------
# the suites
# --------------------------------------------------------------------------------------------
_TRAIN_SPREAD = {
    "perturbation": 0.2,
    "pose_offset_std": (0.05, 0.05, 0.05),
    "noise": True,
    "stream": TRAINING_STREAM,
}

#: Scenarios the tracker is trained on (tracker.md: paper circle, lemniscate, sinusoid, line,
#: rounded square both ways; σ_θ = 2 mrad, σ_v = 2 mm/s noise; ±20 % mass/inertia/friction;
#: start offsets).
TRAINING_SUITE: tuple[Scenario, ...] = (
    Scenario("train_circle", {"name": "circle"}, 20.0, 6, **_TRAIN_SPREAD),
    Scenario(
        "train_lemniscate",
        {"name": "lemniscate", "kind": "gerono", "size": 2.0, "period": 60.0},
        20.0,
        6,
        **_TRAIN_SPREAD,
    ),
    Scenario("train_sinusoid", {"name": "sinusoid"}, 20.0, 6, **_TRAIN_SPREAD),
    Scenario("train_line", {"name": "line"}, 20.0, 6, **_TRAIN_SPREAD),
    Scenario("train_rounded_square", {"name": "rounded_square"}, 20.0, 6, **_TRAIN_SPREAD),
    Scenario(
        "train_rounded_square_cw",
        {"name": "rounded_square", "clockwise": True, "speed": 0.35},
        20.0,
        6,
        **_TRAIN_SPREAD,
    ),
)

#: A validation batch for the closed-loop training's stop: training references, other seeds.
VALIDATION_SUITE: tuple[Scenario, ...] = tuple(
    replace(s, name=s.name.replace("train_", "validate_"), seeds=2) for s in TRAINING_SUITE
)

_EVAL_SPREAD = {
    "perturbation": 0.3,
    "pose_offset_std": (0.05, 0.05, 0.05),
    "noise": True,
    "stream": EVALUATION_STREAM,
}


def _staircase(steps: int, step: float, corner: float, speed: float) -> dict[str, Any]:
    """Waypoints of a staircase: ``steps`` legs of ``step`` m, alternately along +x and +y,
    held straight by points at their thirds, the 90° corners rounded by points ``corner`` m
    before and after each one."""
    directions = (np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    point, points = np.zeros(2), [np.zeros(2)]
    for k in range(steps):
        into, out = directions[k % 2], directions[(k + 1) % 2]
        start, point = point, point + step * into
        points += [start + step / 3 * into, start + 2 * step / 3 * into]
        points += [point - corner * into, point + corner * out]
    points.append(point + 0.5 * step * directions[steps % 2])
    return {"name": "waypoints", "points": np.round(np.array(points), 3).tolist(), "speed": speed}


def _spline(name: str, count: int, seed: int, stream: int = EVALUATION_STREAM) -> dict[str, Any]:
    """Waypoints on a random walk: ``count`` points, steps of 1–2 m, turns of at most 75°."""
    rng = np.random.default_rng(np.random.SeedSequence(stream, spawn_key=(seed,)))
    heading, point, points = 0.0, np.zeros(2), [np.zeros(2)]
    for _ in range(count - 1):
        heading += rng.uniform(-1.3, 1.3)
        point = point + rng.uniform(1.0, 2.0) * np.array([np.cos(heading), np.sin(heading)])
        points.append(point)
    return {"name": "waypoints", "points": np.round(np.array(points), 3).tolist(), "speed": 0.3}


#: Tag of the scenarios that run close to the voltage limit by design.
NEAR_LIMIT = "near_limit"

#: Scenarios the benchmark scores; none of them is in :data:`TRAINING_SUITE`. The first eight
#: are the original suite; after them, what an engineer tries before a robot (10 seeds, the
#: evaluation spread, 40 s; peak steady voltages on the scenario's plant without spread, from
#: :func:`required_voltage`):
#:
#: * ``circle_reverse``: the paper circle driven reversing (6.8 V);
#: * ``spline_reverse``: a spline through new random waypoints, reversing (14.7 V);
#: * ``circle_near_limit``: 1.2 m/s on a 7.64 m circle, 22.9 V steady: about 1.1 V of margin
#:   below 24 V on the nominal plant; the spread takes 4 of the 10 seeds' plants over the
#:   limit (24.5–26.4 V in steady state), where no law can stay on time, only degrade;
#: * ``square_tight_corners``: a 0.8 m square with 0.1 m corner radii at 0.08 m/s (20.0 V);
#: * ``staircase``: 90° steps of 1.5 m, corners rounded within 0.3 m, 0.2 m/s (15.9 V steady,
#:   22.5 V with the accelerations);
#: * ``speed_changes``: a gentle S at 0.05 → 0.5 → 1.2 → 0.3 → 0.9 → 0.05 m/s, 4 s ramps
#:   (19.9 V steady, 22.3 V with the accelerations);
#: * ``motor_resistance_up``: a lemniscate with the armature resistance × 1.3 (16.0 V);
#: * ``wheel_radius_down``: a circle with the wheel radius × 0.9 (8.8 V);
#: * ``payload_step``: a circle, mass and inertia × 1.5 from 20 s (8.3 V after the change).
EVALUATION_SUITE: tuple[Scenario, ...] = (
    Scenario(
        "circle_reversed",
        {"name": "circle", "clockwise": False},
        40.0,
        10,
        **_EVAL_SPREAD,
    ),
    Scenario(
        "circle_fast_large",
        {"name": "circle", "speed": 0.5, "period": 60.0},
        40.0,
        10,
        **_EVAL_SPREAD,
    ),
    Scenario(
        "lemniscate_bernoulli",
        {"name": "lemniscate", "kind": "bernoulli", "size": 2.5, "period": 40.0},
        40.0,
        10,
        **_EVAL_SPREAD,
    ),
    Scenario("spline_a", _spline("spline_a", 8, 1), 40.0, 10, **_EVAL_SPREAD),
    Scenario("spline_b", _spline("spline_b", 8, 2), 40.0, 10, **_EVAL_SPREAD),
    Scenario(
        "sinusoid_tight",
        {"name": "sinusoid", "speed": 0.2, "amplitude": 0.8, "wavelength": 3.0},
        40.0,
        10,
        **_EVAL_SPREAD,
    ),
    Scenario(
        "square_clockwise",
        {
            "name": "rounded_square",
            "side": 3.0,
            "corner_radius": 0.5,
            "speed": 0.3,
            "clockwise": True,
        },
        40.0,
        10,
        **_EVAL_SPREAD,
    ),
    Scenario(
        "circle_nominal_plant",
        {"name": "circle", "speed": 0.3, "period": 45.0},
        40.0,
        1,
        stream=EVALUATION_STREAM,
    ),
    Scenario(
        "circle_reverse",
        {"name": "circle", "reverse": True},
        40.0,
        10,
        **_EVAL_SPREAD,
        tags=("reverse",),
    ),
    Scenario(
        "spline_reverse",
        {**_spline("spline_reverse", 8, 5), "reverse": True},
        40.0,
        10,
        **_EVAL_SPREAD,
        tags=("reverse",),
    ),
    Scenario(
        "circle_near_limit",
        {"name": "circle", "speed": 1.2, "period": 40.0, "clockwise": False},
        40.0,
        10,
        **_EVAL_SPREAD,
        tags=(NEAR_LIMIT,),
    ),
    Scenario(
        "square_tight_corners",
        {"name": "rounded_square", "side": 0.8, "corner_radius": 0.1, "speed": 0.08},
        40.0,
        10,
        **_EVAL_SPREAD,
        tags=("corners",),
    ),
    Scenario(
        "staircase", _staircase(8, 1.5, 0.3, 0.2), 40.0, 10, **_EVAL_SPREAD, tags=("corners",)
    ),
    Scenario(
        "speed_changes",
        {
            "name": "waypoints",
            "points": [[0, 0], [6, 0.6], [12, 0], [18, -0.6], [24, 0], [30, 0.6], [36, 0]],
            "speed": 0.05,
            "speed_changes": [[3.0, 0.5], [9.0, 1.2], [19.0, 0.3], [26.0, 0.9], [33.0, 0.05]],
            "speed_ramp": 4.0,
        },
        40.0,
        10,
        **_EVAL_SPREAD,
        tags=("speed_changes",),
    ),
    Scenario(
        "motor_resistance_up",
        {"name": "lemniscate", "kind": "gerono", "size": 2.5, "period": 45.0},
        40.0,
        10,
        **_EVAL_SPREAD,
        tags=("plant_mismatch",),
        plant_factors={"armature_resistance": 1.3},
    ),
    Scenario(
        "wheel_radius_down",
        {"name": "circle", "speed": 0.35, "period": 35.0, "clockwise": False},
        40.0,
        10,
        **_EVAL_SPREAD,
        tags=("plant_mismatch",),
        plant_factors={"wheel_radius": 0.9},
    ),
    Scenario(
        "payload_step",
        {"name": "circle", "speed": 0.3, "period": 40.0},
        40.0,
        10,
        **_EVAL_SPREAD,
        tags=("plant_change",),
        plant_change=(20.0, {"mass": 1.5, "inertia": 1.5}),
    ),
)


_HOLDOUT_SPREAD = {**_EVAL_SPREAD, "stream": HOLDOUT_STREAM}

#: Held-out validation scenarios: references, speeds and random streams that are neither in
#: :data:`TRAINING_SUITE` (nor its :data:`VALIDATION_SUITE`) nor in :data:`EVALUATION_SUITE`
#: (tested), with the evaluation suite's spread (±30 % plant, start offsets, noise) and run
#: length. Training may choose (a teacher, when to stop) on these runs; it cannot see the
#: evaluation suite through them.
HOLDOUT_SUITE: tuple[Scenario, ...] = (
    Scenario(
        "holdout_circle_slow",
        {"name": "circle", "speed": 0.2, "period": 50.0},
        40.0,
        4,
        **_HOLDOUT_SPREAD,
    ),
    Scenario(
        "holdout_circle_ccw_fast",
        {"name": "circle", "speed": 0.4, "period": 50.0, "clockwise": False},
        40.0,
        4,
        **_HOLDOUT_SPREAD,
    ),
    Scenario(
        "holdout_lemniscate",
        {"name": "lemniscate", "kind": "gerono", "size": 3.0, "period": 50.0},
        40.0,
        4,
        **_HOLDOUT_SPREAD,
    ),
    Scenario(
        "holdout_sinusoid",
        {"name": "sinusoid", "speed": 0.3, "amplitude": 0.6, "wavelength": 5.0},
        40.0,
        4,
        **_HOLDOUT_SPREAD,
    ),
    Scenario(
        "holdout_spline_c",
        _spline("holdout_spline_c", 8, 3, HOLDOUT_STREAM),
        40.0,
        4,
        **_HOLDOUT_SPREAD,
    ),
    Scenario(
        "holdout_spline_d",
        _spline("holdout_spline_d", 8, 4, HOLDOUT_STREAM),
        40.0,
        4,
        **_HOLDOUT_SPREAD,
    ),
    Scenario(
        "holdout_square",
        {"name": "rounded_square", "side": 2.5, "corner_radius": 0.6, "speed": 0.25},
        40.0,
        4,
        **_HOLDOUT_SPREAD,
    ),
)


#: Plant fields the coverage suites spread: the default ones, the motor's armature resistance
#: and the wheel radius.
COVERAGE_SPREAD_FIELDS: tuple[str, ...] = (*PERTURBED_FIELDS, "armature_resistance", "wheel_radius")

_COVERAGE_SPREAD = {
    "perturbation": 0.15,
    "spread_fields": COVERAGE_SPREAD_FIELDS,
    "pose_offset_std": (0.05, 0.05, 0.05),
    "noise": True,
    "stream": COVERAGE_TRAINING_STREAM,
}


def _cover(name: str, reference: dict[str, Any], *tags: str) -> Scenario:
    return Scenario(name, reference, 20.0, 4, **_COVERAGE_SPREAD, tags=tags)


def _cover_spline(seed: int, speed: float, stream: int, **options: Any) -> dict[str, Any]:
    return {**_spline("", 8, seed, stream), "speed": speed, **options}


#: What a tracker with preview and integral action is trained on (tracker.md, second design):
#: 0.05–1.2 m/s forward and reversing, curvature up to 0.12 m corners, timed speed changes, a
#: run near the voltage limit, a ±15 % spread of mass, inertia, friction, armature resistance
#: and wheel radius, sensor noise and start offsets. 16 scenarios × 4 seeds × 20 s; their
#: references, speeds and random streams are in no other suite (tested).
COVERAGE_TRAINING_SUITE: tuple[Scenario, ...] = (
    _cover("cover_line_crawl", {"name": "line", "speed": 0.055, "heading": 0.3}),
    _cover(
        "cover_line_fast_reverse",
        {"name": "line", "speed": 1.18, "heading": -0.7, "reverse": True},
        "reverse",
    ),
    _cover("cover_circle", {"name": "circle", "speed": 0.45, "period": 30.0, "clockwise": False}),
    _cover(
        "cover_circle_small_reverse",
        {"name": "circle", "speed": 0.15, "period": 25.0, "reverse": True},
        "reverse",
    ),
    _cover("cover_circle_fast_wide", {"name": "circle", "speed": 1.0, "period": 100.0}),
    _cover(
        "cover_circle_near_limit",
        {"name": "circle", "speed": 1.15, "period": 36.0},
        NEAR_LIMIT,
    ),
    _cover(
        "cover_square_tight",
        {"name": "rounded_square", "side": 0.6, "corner_radius": 0.12, "speed": 0.09},
        "corners",
    ),
    _cover(
        "cover_square_reverse",
        {
            "name": "rounded_square",
            "side": 1.6,
            "corner_radius": 0.25,
            "speed": 0.15,
            "clockwise": True,
            "reverse": True,
        },
        "corners",
        "reverse",
    ),
    _cover(
        "cover_lemniscate_fast",
        {"name": "lemniscate", "kind": "bernoulli", "size": 3.5, "period": 40.0},
    ),
    _cover(
        "cover_lemniscate_reverse",
        {"name": "lemniscate", "kind": "gerono", "size": 1.5, "period": 40.0, "reverse": True},
        "reverse",
    ),
    _cover(
        "cover_sinusoid",
        {"name": "sinusoid", "speed": 0.55, "amplitude": 0.3, "wavelength": 6.0},
    ),
    _cover("cover_spline", _cover_spline(7, 0.45, COVERAGE_TRAINING_STREAM)),
    _cover(
        "cover_spline_reverse",
        _cover_spline(2, 0.18, COVERAGE_TRAINING_STREAM, reverse=True),
        "reverse",
    ),
    _cover(
        "cover_speed_changes",
        {
            "name": "waypoints",
            "points": [[0, 0], [5, 0.6], [10, 0], [15, -0.6], [20, 0], [25, 0.6]],
            "speed": 0.1,
            "speed_changes": [[2.0, 0.8], [7.0, 0.32], [12.0, 1.1], [16.0, 0.6]],
            "speed_ramp": 3.5,
        },
        "speed_changes",
    ),
    _cover(
        "cover_speed_changes_reverse",
        {
            "name": "line",
            "speed": 0.06,
            "heading": 2.0,
            "speed_changes": [[2.0, 0.62], [8.0, 0.16], [13.0, 0.85]],
            "speed_ramp": 3.0,
            "reverse": True,
        },
        "speed_changes",
        "reverse",
    ),
    _cover("cover_staircase", _staircase(6, 1.0, 0.25, 0.12), "corners"),
)


def _cover_holdout(name: str, reference: dict[str, Any], *tags: str) -> Scenario:
    spread = {**_COVERAGE_SPREAD, "stream": COVERAGE_HOLDOUT_STREAM}
    return Scenario(name, reference, 30.0, 3, **spread, tags=tags)


#: Held out from :data:`COVERAGE_TRAINING_SUITE` for choices made while training on it (when
#: to stop, which teacher, which weights): the same kinds of runs on other references, speeds
#: and streams, 10 scenarios × 3 seeds × 30 s.
COVERAGE_HOLDOUT_SUITE: tuple[Scenario, ...] = (
    _cover_holdout(
        "cover_holdout_circle_reverse",
        {"name": "circle", "speed": 0.7, "period": 40.0, "clockwise": False, "reverse": True},
        "reverse",
    ),
    _cover_holdout(
        "cover_holdout_line_crawl_reverse",
        {
            "name": "line",
            "speed": 0.058,
            "heading": 1.2,
            "speed_changes": [[4.0, 0.52], [14.0, 0.085]],
            "speed_ramp": 3.0,
            "reverse": True,
        },
        "speed_changes",
        "reverse",
    ),
    _cover_holdout("cover_holdout_circle_wide", {"name": "circle", "speed": 1.12, "period": 70.0}),
    _cover_holdout(
        "cover_holdout_circle_near_limit",
        {"name": "circle", "speed": 1.08, "period": 30.0, "clockwise": False},
        NEAR_LIMIT,
    ),
    _cover_holdout(
        "cover_holdout_square_tight",
        {
            "name": "rounded_square",
            "side": 0.9,
            "corner_radius": 0.15,
            "speed": 0.118,
            "clockwise": True,
        },
        "corners",
    ),
    _cover_holdout(
        "cover_holdout_lemniscate",
        {"name": "lemniscate", "kind": "gerono", "size": 3.0, "period": 35.0},
    ),
    _cover_holdout("cover_holdout_spline", _cover_spline(15, 0.47, COVERAGE_HOLDOUT_STREAM)),
    _cover_holdout(
        "cover_holdout_spline_reverse",
        _cover_spline(4, 0.22, COVERAGE_HOLDOUT_STREAM, reverse=True),
        "reverse",
    ),
    _cover_holdout(
        "cover_holdout_speed_changes",
        {
            "name": "sinusoid",
            "speed": 0.11,
            "amplitude": 0.2,
            "wavelength": 8.0,
            "speed_changes": [[3.0, 0.75], [10.0, 0.21], [16.0, 1.05], [24.0, 0.42]],
            "speed_ramp": 3.0,
        },
        "speed_changes",
    ),
    _cover_holdout(
        "cover_holdout_staircase_reverse",
        {**_staircase(6, 1.2, 0.3, 0.135), "reverse": True},
        "corners",
        "reverse",
    ),
)


def quick_suite(
    suite: Sequence[Scenario], *, duration: float = 15.0, seeds: int = 10, count: int = 4
) -> tuple[Scenario, ...]:
    """A smaller suite: the first ``count`` scenarios, shorter, at most ``seeds`` seeds each."""
    return tuple(
        replace(s, duration=min(s.duration, duration), seeds=min(s.seeds, seeds))
        for s in list(suite)[:count]
    )


def simulate_runs(
    controller: Controller,
    scenario: Scenario,
    draws: Sequence[RunDraw],
    *,
    nominal: VehicleParams | None = None,
    voltage_limit: float | None = defaults.VOLTAGE_LIMIT,
    dt: float = 0.01,
    repeat: int = 1,
) -> Any:
    """One batched simulation of ``draws`` (runs of ``scenario``), each repeated ``repeat`` times.

    Member ``k·len(draws) + i`` is run ``i`` (its plant, start offset and noise) for the ``k``-th
    copy: with per-member controller weights this evaluates ``repeat`` weight vectors on the same
    runs in one call. Divergent members are flagged, not raised. A scenario's
    :attr:`~Scenario.plant_change` before its end is passed to
    :func:`~agvtrack.sim.simulate` as ``plant_changes`` (each run's own plant, scaled).

    Returns
    -------
    SimResult
    """
    from agvtrack.sim import simulate
    from agvtrack.vehicle import Vehicle

    nominal = VehicleParams() if nominal is None else nominal
    tiled = list(draws) * int(repeat)
    params = run_params(nominal, tiled)
    vehicle = Vehicle(params)
    changes = None
    if scenario.plant_change is not None and scenario.plant_change[0] < scenario.duration:
        time, factors = scenario.plant_change
        changes = [(time, Vehicle(_scaled(params, factors)))]
    reference = scenario.build_reference()
    samples = round(scenario.duration / controller.sample_time) + 1
    noise = noise_array(tiled, samples, vehicle.n_states)
    offsets = np.array([d.pose_offset for d in tiled])
    return simulate(
        vehicle,
        controller,
        reference,
        duration=scenario.duration,
        dt=dt,
        batch_size=len(tiled),
        pose_offset=offsets,
        voltage_limit=voltage_limit,
        measurement_noise_series=noise,
        on_divergence="flag",
        plant_changes=changes,
    )
