"""Training the neural tracker: stage 1 imitation by ``trainlm``, stage 2 LM on the closed loop.

**Stage 1** (the paper's method, generalised): the teacher (``settings.teacher``; by default
Kanayama's law through computed torque, :class:`~agvtrack.control.kanayama.KanayamaController`,
or LQR, either with the gains tuned on the training batch; nominal model, 24 V limit),
drives every run of the training suite (:data:`~agvtrack.experiments.suites.TRAINING_SUITE`:
five references × perturbed plants × start offsets × sensor noise). At every ``stride``-th sample
of those runs the tracker's inputs φ and the teacher's voltages minus the tracker's
feed-forward (the correction the network must supply) form one training pair; the network is
trained on them by :func:`agvtrack.nn.train` (``"lm"``, MATLAB ``trainlm`` semantics, random
70/15/15 division, validation stop).

**Stage 2**: Levenberg–Marquardt (:func:`agvtrack.optim.lm.levenberg_marquardt`) on one residual
vector over a batch of training runs at the full control rate::

    r = [e1/0.02 m, e2/0.02 m, e3/0.05 rad, (v_d − v)/0.05 m/s, ΔE/10 V,
         max(0, |E| − 0.85 E_max)/2 V]

per run and sample, divided by √(runs · samples), plus ``anchor_weight · (θ − θ₁)``, which
keeps the weights near the imitator's θ₁ unless the closed loop pays for moving them. Its
Jacobian is by forward differences: one batched simulation per reference holds the base weights
and every perturbed weight vector as members (per-member weights of
:class:`~agvtrack.control.nn_tracker.NNTrackerController`), each on the same runs. A validation
batch (other seeds, :data:`~agvtrack.experiments.suites.VALIDATION_SUITE`) is scored after
every iteration; training stops after ``max_fail`` iterations without a new best validation
cost, and the weights of the best validation cost are returned (the stage-1 weights if stage 2
never improves on them).

Settings of stage 2 beyond the defaults: other residual scales (``residual_scales``), runs that
are longer than stage 1's or more per reference than it has seeds (further draws of the same
stream), every run weighted by the inverse of its starting position RMSE (``equal_runs``), a
start from a weights file instead of stage 1 (``start_weights``) and a stop on the validation
batch's median or mean position RMSE instead of its cost (``validation_metric``).
"""

from __future__ import annotations

import time as _time
import types as _types
import typing as _typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from agvtrack.control.base import Observation, unmix
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.nn_tracker import (
    OUTPUT_SCALE,
    WEIGHTS_KIND,
    NNTrackerController,
    feedback_features,
    feedforward_voltages,
    make_network,
    write_network_file,
)
from agvtrack.errors import ConfigError
from agvtrack.experiments.suites import (
    HOLDOUT_SUITE,
    TRAINING_SUITE,
    VALIDATION_SUITE,
    Scenario,
    draw_run,
    draw_runs,
    simulate_runs,
)
from agvtrack.io import utc_timestamp
from agvtrack.metrics import robot_frame_errors, wrap_angle
from agvtrack.nn.network import MLP
from agvtrack.trajectory import ReferenceSample
from agvtrack.vehicle import Vehicle, VehicleParams

if TYPE_CHECKING:
    from agvtrack.nn.record import TrainingRecord

__all__ = [
    "TrackerTrainingSettings",
    "TrackerTrainingResult",
    "closed_loop_lm",
    "TrackerRunsProblem",
    "closed_loop_residuals",
    "closed_loop_terms",
    "forward_difference_jacobian",
    "holdout_scores",
    "imitation_data",
    "imitation_fit",
    "imitation_network",
    "save_weights",
    "scale_teacher_gains",
    "train_tracker",
]

#: Residual scales of stage 2: along/cross-track [m], heading [rad], speed [m/s], voltage
#: increment [V], voltage beyond 85 % of the limit [V].
RESIDUAL_SCALES = {
    "along": 0.02,
    "cross": 0.02,
    "heading": 0.05,
    "speed": 0.05,
    "increment": 10.0,
    "limit": 2.0,
}
LIMIT_SHARE = 0.85
#: What stage 2 stops on: the validation batch's stage-2 cost, or the median or the mean over its
#: runs of the position RMSE (with a diverged run counted as infinite).
VALIDATION_METRICS = ("cost", "median_position_rmse", "mean_position_rmse")


@dataclass(frozen=True)
class TrackerTrainingSettings:
    """Budget of :func:`train_tracker` (see ``quick()``; a ``[tracker]`` table: :meth:`updated`).

    The shipped weights are these defaults with ``teacher`` the LQR of the tuned baseline gains
    with ``q_along`` and ``q_cross`` times 30, ``wide_offset_std = 0.2`` and the stage 2 of
    ``examples/nn_tracker_stage2.toml`` (144 runs of 10 s, position-dominant residuals, stopped
    on the held-out suite's median position RMSE), 22 iterations (``agvtrack train-tracker
    --teacher lqr --tuned-teacher --teacher-gain q_along=30 --teacher-gain q_cross=30
    --wide-offset-std 0.2 --seed 0 --closed-loop-iterations 22 --holdout-validation --config
    examples/nn_tracker_stage2.toml``). The teacher, the wide offsets and the stage-2 setting
    were each chosen on the held-out suite (docs/tracker.md).

    Stage 2 is off by default (``closed_loop_iterations = 0``): with these defaults' residuals
    (heading and speed weighed as in tuning) and 8 iterations it lowered the validation cost
    2.40 → 1.81 on the training references, yet the result ran away on an evaluation lemniscate
    after 28 s on 10 of 10 seeds (docs/tracker.md).
    """

    seed: int = 0
    hidden: int = 8
    voltage_limit: float = 24.0
    stride: int = 5
    imitation_epochs: int = 200
    closed_loop_iterations: int = 0
    closed_loop_seeds: int = 3
    closed_loop_duration: float = 15.0
    validation_seeds: int = 2
    #: Length [s] of the validation runs (``None``: ``closed_loop_duration``, as training's).
    validation_duration: float | None = None
    max_fail: int = 3
    fd_step: float = 1e-5
    damping_tau: float = 1.0
    anchor_weight: float = 0.05
    #: Stage-2 residual scales by name (missing names: :data:`RESIDUAL_SCALES`); a larger
    #: scale weighs a term less.
    residual_scales: dict[str, float] = field(default_factory=dict)
    #: What stage 2 stops on and keeps the best of, one of :data:`VALIDATION_METRICS`.
    validation_metric: str = "cost"
    #: Weigh every stage-2 run by the median over runs of the starting weights' position RMSE
    #: divided by its own (a relative error change counts alike in every run).
    equal_runs: bool = False
    #: Weights file (``nn_tracker_weights`` JSON) stage 2 starts from instead of stage 1's
    #: network (``None``: stage 1 runs).
    start_weights: str | None = None
    #: Stage 1's teacher, a memoryless controller table (``kanayama`` or ``lqr``, with gains).
    teacher: dict[str, Any] = field(default_factory=lambda: {"name": "kanayama"})
    #: σ of the start offsets (x [m], y [m], θ [rad] alike) of a second copy of every training
    #: reference that stage 1 also records the teacher on (its own random stream, the name with
    #: ``_wide`` appended); 0: none. The suite's 5 cm offsets leave the network untrained where
    #: a start 10–15 cm off the path takes it (docs/tracker.md).
    wide_offset_std: float = 0.0
    training_suite: tuple[Scenario, ...] = TRAINING_SUITE
    validation_suite: tuple[Scenario, ...] = VALIDATION_SUITE

    @classmethod
    def quick(cls, seed: int = 0) -> TrackerTrainingSettings:
        """A small budget (a minute or two on two cores): fewer epochs and LM iterations."""
        return cls(
            seed=seed,
            imitation_epochs=40,
            closed_loop_iterations=0,
            closed_loop_seeds=1,
            closed_loop_duration=8.0,
            validation_seeds=1,
            stride=10,
            training_suite=tuple(replace(s, seeds=3) for s in TRAINING_SUITE),
        )

    @classmethod
    def table_fields(cls) -> tuple[str, ...]:
        """The fields a ``[tracker]`` table may set: all but the suites (they are code)."""
        return tuple(f.name for f in fields(cls) if not f.name.endswith("_suite"))

    def updated(self, table: Mapping[str, Any]) -> TrackerTrainingSettings:
        """These settings with the fields a ``[tracker]`` table names replaced, then checked.

        ``residual_scales`` and ``teacher`` are sub-tables (``[tracker.residual_scales]``,
        ``[tracker.teacher]``) and replace the whole field.

        Raises
        ------
        ConfigError
            Naming ``tracker.KEY`` for an unknown key (with the allowed ones) or a value of the
            wrong type, and as :meth:`check` for a value out of range.
        """
        allowed = self.table_fields()
        hints = _typing.get_type_hints(type(self))
        values = dict(table)
        for name, value in table.items():
            if name not in allowed:
                raise ConfigError(f"tracker.{name}", value, f"a field among {list(allowed)}")
            kinds = _declared_types(hints[name])
            accepted = (*kinds, int) if float in kinds else kinds
            if not isinstance(value, accepted) or (isinstance(value, bool) and bool not in kinds):
                what = " or ".join(_TYPE_NAMES[kind] for kind in kinds if kind in _TYPE_NAMES)
                raise ConfigError(f"tracker.{name}", value, what)
            if float in kinds and isinstance(value, int):
                values[name] = float(value)
        settings = replace(self, **values)
        settings.check()
        scales = {name: float(value) for name, value in settings.residual_scales.items()}
        return replace(settings, residual_scales=scales)

    def imitation_suite(self) -> tuple[Scenario, ...]:
        """The scenarios stage 1 records the teacher on: the training suite, and with
        ``wide_offset_std > 0`` a copy of each with those start offsets and its own stream."""
        if self.wide_offset_std == 0:
            return self.training_suite
        std = float(self.wide_offset_std)
        wide = tuple(
            replace(s, name=f"{s.name}_wide", pose_offset_std=(std, std, std))
            for s in self.training_suite
        )
        return self.training_suite + wide

    def check(self) -> None:
        """Raise :class:`ConfigError` naming the first invalid field."""
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError("tracker.seed", self.seed, "an integer >= 0")
        for name in (
            "hidden",
            "stride",
            "imitation_epochs",
            "closed_loop_seeds",
            "validation_seeds",
            "max_fail",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"tracker.{name}", value, "an integer >= 1")
        if not isinstance(self.closed_loop_iterations, int) or self.closed_loop_iterations < 0:
            raise ConfigError(
                "tracker.closed_loop_iterations", self.closed_loop_iterations, "an integer >= 0"
            )
        for name in ("voltage_limit", "closed_loop_duration", "fd_step", "damping_tau"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"tracker.{name}", value, "a finite number > 0")
        if self.validation_duration is not None and not (
            isinstance(self.validation_duration, int | float)
            and np.isfinite(self.validation_duration)
            and self.validation_duration > 0
        ):
            raise ConfigError(
                "tracker.validation_duration", self.validation_duration, "None or a number > 0"
            )
        if not isinstance(self.teacher, dict) or self.teacher.get("name") not in (
            MEMORYLESS_TEACHERS
        ):
            raise ConfigError(
                "tracker.teacher", self.teacher, f"a table named one of {MEMORYLESS_TEACHERS}"
            )
        if not (
            isinstance(self.wide_offset_std, int | float)
            and not isinstance(self.wide_offset_std, bool)
            and np.isfinite(self.wide_offset_std)
            and 0 <= self.wide_offset_std <= 1.0
        ):
            raise ConfigError(
                "tracker.wide_offset_std", self.wide_offset_std, "a number in [0, 1] [m, rad]"
            )
        if not (np.isfinite(self.anchor_weight) and self.anchor_weight >= 0):
            raise ConfigError("tracker.anchor_weight", self.anchor_weight, "a finite number >= 0")
        if not isinstance(self.residual_scales, dict):
            raise ConfigError("tracker.residual_scales", self.residual_scales, "a dict")
        for name, value in self.residual_scales.items():
            if name not in RESIDUAL_SCALES:
                raise ConfigError(
                    "tracker.residual_scales", name, f"one of {list(RESIDUAL_SCALES)}"
                )
            if isinstance(value, bool) or not (
                isinstance(value, int | float) and np.isfinite(value) and value > 0
            ):
                raise ConfigError(f"tracker.residual_scales.{name}", value, "a number > 0")
        if self.validation_metric not in VALIDATION_METRICS:
            raise ConfigError(
                "tracker.validation_metric", self.validation_metric, f"one of {VALIDATION_METRICS}"
            )
        if not isinstance(self.equal_runs, bool):
            raise ConfigError("tracker.equal_runs", self.equal_runs, "True or False")
        if self.start_weights is not None and not isinstance(self.start_weights, str):
            raise ConfigError("tracker.start_weights", self.start_weights, "None or a path")

    def scales(self) -> dict[str, float]:
        """The stage-2 residual scales: :data:`RESIDUAL_SCALES` updated by ``residual_scales``."""
        return {**RESIDUAL_SCALES, **{k: float(v) for k, v in self.residual_scales.items()}}

    def to_dict(self) -> dict[str, Any]:
        out = {
            k: getattr(self, k)
            for k in self.__dataclass_fields__
            if k not in ("training_suite", "validation_suite")
        }
        out["training_suite"] = [s.to_dict() for s in self.training_suite]
        out["validation_suite"] = [s.to_dict() for s in self.validation_suite]
        return out


#: What a ``[tracker]`` value of each Python type is called in an error.
_TYPE_NAMES = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}
_TYPE_NAMES[dict] = "a table"


def _declared_types(hint: Any) -> tuple[type, ...]:
    """The classes of a field annotated ``hint``: ``(float, NoneType)`` for ``float | None``,
    ``(dict,)`` for ``dict[str, float]``."""
    members = _typing.get_args(hint) if isinstance(hint, _types.UnionType) else (hint,)
    return tuple(_typing.get_origin(member) or member for member in members)


@dataclass
class TrackerTrainingResult:
    """The trained network and what each stage did."""

    net: MLP
    settings: TrackerTrainingSettings
    imitation: dict[str, Any]
    closed_loop: dict[str, Any]
    timings: dict[str, float] = field(default_factory=dict)
    #: stage 1's network, training record, inputs and targets (for its training figures);
    #: ``None`` when stage 1 started from a weights file
    imitation_fit: tuple[MLP, Any, np.ndarray, np.ndarray] | None = None

    def provenance(self, command: str) -> dict[str, Any]:
        """Command, seed, date and stage statistics, for the weights file."""
        return {
            "command": command,
            "seed": self.settings.seed,
            "date": utc_timestamp(),
            "settings": self.settings.to_dict(),
            "imitation": self.imitation,
            "closed_loop": self.closed_loop,
            "timings": self.timings,
        }


# --------------------------------------------------------------------------------------------
# stage 1
# --------------------------------------------------------------------------------------------
#: Teachers whose voltages depend on the current state and reference sample only (stage 1
#: evaluates them on a flat batch of visited states).
MEMORYLESS_TEACHERS = ("kanayama", "lqr")


def _teacher(voltage_limit: float, table: dict[str, Any] | None = None) -> Any:
    if table is None:
        return KanayamaController(VehicleParams(), voltage_limit=voltage_limit)
    from agvtrack.control import make_controller

    return make_controller({**table, "voltage_limit": voltage_limit}, VehicleParams())


def scale_teacher_gains(table: dict[str, Any], factors: dict[str, float]) -> dict[str, Any]:
    """The teacher table with some gains multiplied: ``{name: factor · gain}``.

    A gain missing from ``table`` is the controller's default. The shipped tracker's teacher is
    the tuned LQR with ``q_along`` and ``q_cross`` times 30 (docs/tracker.md).

    Parameters
    ----------
    table : dict
        A :data:`MEMORYLESS_TEACHERS` controller table.
    factors : dict of str to float
        Factor (> 0) per gain; every name one of the controller's ``PER_MEMBER`` gains.
    """
    teacher = _teacher(24.0, table)
    current = teacher.config()
    out = dict(table)
    for name, factor in factors.items():
        if name not in getattr(teacher, "PER_MEMBER", ()):
            raise ConfigError(
                "tracker.teacher_gain", name, f"a gain of {table.get('name')}: {teacher.PER_MEMBER}"
            )
        value = float(factor)
        if not (np.isfinite(value) and value > 0):
            raise ConfigError(f"tracker.teacher_gain.{name}", factor, "a finite factor > 0")
        out[name] = float(current[name]) * value
    return out


def imitation_data(
    suite: Sequence[Scenario],
    voltage_limit: float = 24.0,
    stride: int = 5,
    teacher: dict[str, Any] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Tracker inputs φ and the correction targets the teacher implies, over ``suite``'s runs.

    Returns
    -------
    X : ndarray, shape (P, N_FEATURES)
        Scaled inputs at the true (noise-free) states the teacher visited.
    Y : ndarray, shape (P, 2)
        ``[Δu_s, Δu_d] / OUTPUT_SCALE``: the teacher's (saturated) voltages minus the nominal
        feed-forward, in mixer coordinates.
    """
    vehicle = Vehicle()
    xs, ys = [], []
    for scenario in suite:
        draws = [draw_run(scenario, i) for i in range(scenario.seeds)]
        result = simulate_runs(
            _teacher(voltage_limit, teacher), scenario, draws, voltage_limit=voltage_limit
        )
        keep = ~result.diverged
        states = result.state[keep][:, ::stride]
        b, t, n = states.shape
        flat = states.reshape(b * t, n)
        ref = ReferenceSample(
            **{
                name: np.tile(getattr(result.reference, name)[::stride], b)
                for name in ReferenceSample.__dataclass_fields__
            }
        )
        obs = Observation(0.0, flat, ref)
        model = _teacher(voltage_limit, teacher)
        model.reset(b * t)
        target = model.step(obs) - feedforward_voltages(vehicle, ref, b * t)
        differential, common = unmix(target, "mixer")
        xs.append(feedback_features(flat, ref))
        ys.append(np.stack((common, differential), -1) / OUTPUT_SCALE)
    return np.concatenate(xs), np.concatenate(ys)


# --------------------------------------------------------------------------------------------
# stage 2
# --------------------------------------------------------------------------------------------
def closed_loop_residuals(
    result: Any,
    voltage_limit: float,
    members: int,
    scales: dict[str, float] | None = None,
    late: tuple[float, float] | None = None,
    terms: Sequence[str] | None = None,
) -> np.ndarray:
    """Stage-2 residuals of a batched run, one row per member, shape ``(B, m)``.

    ``members`` is the number of runs per weight vector (the rows are normalised by
    ``√(members · samples)`` so the cost is a mean over runs and samples). ``scales`` are the
    residual scales (default :data:`RESIDUAL_SCALES`: metres, radians, m/s, volts).
    ``late = (t_late, w)`` weighs the tracking terms (position, heading, speed) of the samples
    at ``t >= t_late`` [s] ``w`` times more in the cost (their residuals times ``√w``), so that
    the steady state pays and not only the recovery from the start. The terms, in this order,
    are those of :func:`closed_loop_terms`; ``terms`` keeps only the named ones (default all).
    """
    parts = closed_loop_terms(result, voltage_limit, members, scales, late)
    kept = parts if terms is None else {name: parts[name] for name in terms}
    return np.concatenate(list(kept.values()), axis=1)


def closed_loop_terms(
    result: Any,
    voltage_limit: float,
    members: int,
    scales: dict[str, float] | None = None,
    late: tuple[float, float] | None = None,
) -> dict[str, np.ndarray]:
    """The stage-2 residuals of :func:`closed_loop_residuals` term by term, each ``(B, ·)``.

    Keys (:data:`RESIDUAL_SCALES`' order): ``along``, ``cross`` (the robot-frame position
    error), ``heading``, ``speed``, ``increment`` (the voltage increments ``ΔE`` of both
    wheels, whose sum of squares is the cost's voltage-variation term) and ``limit`` (the
    voltage beyond 85 % of the limit).
    """
    scales = RESIDUAL_SCALES if scales is None else scales
    ref = result.reference
    s = result.state
    e1, e2, e3 = robot_frame_errors(ref.x, ref.y, ref.theta, s[..., 0], s[..., 1], s[..., 2])
    speed = ref.v - s[..., 3]
    u = result.voltages
    increments = np.diff(u, axis=1)
    beyond = np.maximum(np.abs(u) - LIMIT_SHARE * voltage_limit, 0.0)
    b, t = e1.shape
    factor = 1.0
    if late is not None:
        factor = np.where(np.asarray(result.t) >= late[0], np.sqrt(late[1]), 1.0)
    norm = np.sqrt(members * t)
    return {
        "along": factor * e1 / scales["along"] / norm,
        "cross": factor * e2 / scales["cross"] / norm,
        "heading": factor * wrap_angle(e3) / scales["heading"] / norm,
        "speed": factor * speed / scales["speed"] / norm,
        "increment": increments.reshape(b, -1) / scales["increment"] / norm,
        "limit": beyond.reshape(b, -1) / scales["limit"] / norm,
    }


class TrackerRunsProblem:
    """Residuals of a weight batch on a fixed batch of runs (one simulation per scenario).

    Every scenario contributes runs ``0 … seeds − 1`` of its own stream (at most its ``seeds``
    with ``extra_draws=False``; with ``True`` indices beyond them are further draws of the same
    stream: other plants, start offsets and noise). ``terms`` keeps only the named residual
    terms (:func:`closed_loop_terms`; default all).
    """

    def __init__(
        self,
        net: MLP,
        scenarios: Sequence[Scenario],
        seeds: int,
        voltage_limit: float,
        scales: dict[str, float] | None = None,
        extra_draws: bool = False,
        factory: Callable[[np.ndarray, Scenario], Any] | None = None,
        late: tuple[float, float] | None = None,
        terms: Sequence[str] | None = None,
    ) -> None:
        if terms is not None and (not terms or not set(terms) <= set(RESIDUAL_SCALES)):
            raise ConfigError(
                "tracker.residual_terms", terms, f"names among {list(RESIDUAL_SCALES)}"
            )
        self.terms = None if terms is None else tuple(terms)
        self.net = net
        self.voltage_limit = voltage_limit
        self.scales = RESIDUAL_SCALES if scales is None else scales
        self.factory = factory or self._tracker
        self.late = late
        self.groups = draw_runs(scenarios, seeds, extra_draws)
        self.runs = sum(len(d) for _, d in self.groups)
        self.evaluations = 0
        self._weights: list[np.ndarray] | None = None

    def _tracker(self, thetas: np.ndarray, scenario: Scenario) -> Any:
        return NNTrackerController(self.net, theta=thetas, voltage_limit=self.voltage_limit)

    def _simulate(self, thetas: np.ndarray) -> Any:
        k = thetas.shape[0]
        for sc, draws in self.groups:
            controller = self.factory(np.repeat(thetas, len(draws), axis=0), sc)
            yield simulate_runs(controller, sc, draws, voltage_limit=self.voltage_limit, repeat=k)
        self.evaluations += k

    def residuals(self, thetas: np.ndarray) -> np.ndarray:
        """``(K, m)`` residuals of the weight vectors ``thetas (K, n)``."""
        thetas = np.atleast_2d(thetas)
        k = thetas.shape[0]
        rows = []
        for weights, result in zip(self.run_weights(), self._simulate(thetas), strict=True):
            r = closed_loop_residuals(
                result, self.voltage_limit, self.runs, self.scales, self.late, self.terms
            )
            rows.append((r.reshape(k, weights.size, -1) * weights[:, None]).reshape(k, -1))
        return np.concatenate(rows, axis=1)

    def cost_terms(self, theta: np.ndarray) -> dict[str, float]:
        """The cost ``½‖r‖²`` at ``theta`` split by term (:func:`closed_loop_terms`' keys, those
        the problem keeps); the values sum to :meth:`cost`."""
        totals = dict.fromkeys(self.terms or RESIDUAL_SCALES, 0.0)
        for weights, result in zip(self.run_weights(), self._simulate(theta[None, :]), strict=True):
            terms = closed_loop_terms(result, self.voltage_limit, self.runs, self.scales, self.late)
            for name in totals:
                totals[name] += float(0.5 * np.sum((terms[name] * weights[:, None]) ** 2))
        return totals

    def run_weights(self) -> list[np.ndarray]:
        """Per scenario, the factor on every run's residuals (ones unless :meth:`equalise`)."""
        if self._weights is None:
            return [np.ones(len(draws)) for _, draws in self.groups]
        return self._weights

    def equalise(self, theta: np.ndarray, *, count_lost: bool = False) -> np.ndarray:
        """Weigh every run by ``median / its position RMSE`` at ``theta``; returns those RMSEs.

        The cost then counts a relative change of every run's error alike, as the median over
        runs does, instead of being led by the runs with the largest errors. A run that diverges
        or is lost at ``theta`` is refused, unless ``count_lost``: then a lost run (finite
        states, farther than the runaway distance) is weighed by its own finite RMSE like any
        other, so that its metres of error do not make the whole cost.
        """
        if count_lost:
            rmse = np.concatenate(
                [
                    np.asarray(result.metrics()["position_rmse"], dtype=float)
                    for result in self._simulate(theta[None, :])
                ]
            )
        else:
            rmse = self.position_rmse(theta)
        if not np.all(np.isfinite(rmse) & (rmse > 0)):
            raise ConfigError("tracker.equal_runs", "diverged runs", "finite starting errors")
        factors = np.median(rmse) / rmse
        sizes = np.cumsum([len(draws) for _, draws in self.groups])[:-1]
        self._weights = np.split(factors, sizes)
        return rmse

    def cost(self, theta: np.ndarray) -> float:
        r = self.residuals(theta[None, :])[0]
        return float(0.5 * r @ r)

    def position_rmse(self, theta: np.ndarray) -> np.ndarray:
        """Position RMSE [m] of every run with the weights ``theta`` (``inf`` where diverged).

        Diverged as in the benchmark: the simulator's state bound, or a position error above
        :data:`~agvtrack.experiments.benchmark.RUNAWAY_DISTANCE`.
        """
        from agvtrack.experiments.benchmark import RUNAWAY_DISTANCE

        out = []
        for result in self._simulate(theta[None, :]):
            rmse = np.asarray(result.metrics()["position_rmse"], dtype=float)
            runaway = np.max(result.position_error, axis=1) > RUNAWAY_DISTANCE
            out.append(np.where(result.diverged | runaway, np.inf, rmse))
        return np.concatenate(out)

    def score(self, theta: np.ndarray, metric: str) -> float:
        """The validation score ``metric`` (:data:`VALIDATION_METRICS`) of ``theta``."""
        if metric == "median_position_rmse":
            return float(np.median(self.position_rmse(theta)))
        if metric == "mean_position_rmse":
            return float(np.mean(self.position_rmse(theta)))
        return self.cost(theta)


def train_tracker(
    settings: TrackerTrainingSettings | None = None,
    *,
    log: Callable[[str], None] | None = None,
    progress: bool = False,
) -> TrackerTrainingResult:
    """Train the tracker's feedback network (stage 1, then stage 2); no files written.

    Parameters
    ----------
    settings : TrackerTrainingSettings, optional
        Budget and suites (defaults: those of the shipped weights).
    log : callable, optional
        Receives one line per stage and per closed-loop iteration.
    progress : bool
        Show each stage as a progress task (with a heartbeat off a terminal).
    """
    from threadpoolctl import threadpool_limits

    from agvtrack.progress import stage

    settings = TrackerTrainingSettings() if settings is None else settings
    settings.check()
    say = log or (lambda message: None)
    timings: dict[str, float] = {}
    with threadpool_limits(limits=1):
        with stage("stage 1: imitation", disable=not progress):
            trained, imitation, fit = _imitation_stage(settings, say, timings)
        with stage("stage 2: closed-loop tuning", disable=not progress):
            final, closed = _closed_loop_stage(trained, settings, say, timings)
    return TrackerTrainingResult(final, settings, imitation, closed, timings, fit)


def imitation_network(
    X: np.ndarray, Y: np.ndarray, *, hidden: int, seed: int, epochs: int
) -> tuple[MLP, TrainingRecord]:
    """Stage 1's training: a new network fitted to the teacher's pairs by ``trainlm``.

    Parameters
    ----------
    X, Y : ndarray
        The tracker's inputs and the teacher's corrections (:func:`imitation_data`).
    hidden : int
        Hidden neurons of the new network (:func:`~agvtrack.control.nn_tracker.make_network`).
    seed : int
        Seed of the network's initial weights and of the random data division.
    epochs : int
        Most epochs of ``trainlm`` (it stops earlier on the validation set).

    Returns
    -------
    MLP
        The network of the best validation epoch.
    TrainingRecord
        The training's record.
    """
    return imitation_fit(make_network(hidden, seed=seed), X, Y, seed=seed, epochs=epochs)


def imitation_fit(
    net: MLP, X: np.ndarray, Y: np.ndarray, *, seed: int, epochs: int
) -> tuple[MLP, TrainingRecord]:
    """Stage 1's training of both learned trackers: ``trainlm`` from ``net``'s weights.

    Parameters
    ----------
    net : MLP
        The network to start from (not modified).
    X, Y : ndarray
        The tracker's inputs and the teacher's corrections.
    seed : int
        Seed of the random 70/15/15 data division.
    epochs : int
        Most epochs of ``trainlm`` (it stops earlier on the validation set).

    Returns
    -------
    MLP
        The network of the best validation epoch.
    TrainingRecord
        The training's record.
    """
    from agvtrack.nn.options import Division, Stop
    from agvtrack.nn.train import train

    return train(
        net, X, Y, "lm", stop=Stop(epochs=epochs), division=Division(seed=seed), configure=False
    )


def _imitation_stage(
    settings: TrackerTrainingSettings,
    say: Callable[[str], None],
    timings: dict[str, float],
) -> tuple[MLP, dict[str, Any], tuple[MLP, Any, np.ndarray, np.ndarray] | None]:
    """Stage 1: the network trained on the teacher's recorded voltages, or the start weights.

    Returns the network, the stage's record and (network, training record, X, Y) when it
    trained one; adds its timings to ``timings``.
    """
    if settings.start_weights is None:
        start = _time.perf_counter()
        suite = settings.imitation_suite()
        X, Y = imitation_data(suite, settings.voltage_limit, settings.stride, settings.teacher)
        timings["imitation_data"] = _time.perf_counter() - start
        say(f"imitation data: {X.shape[0]} samples from {len(suite)} scenarios")
        start = _time.perf_counter()
        trained, record = imitation_network(
            X, Y, hidden=settings.hidden, seed=settings.seed, epochs=settings.imitation_epochs
        )
        timings["imitation_training"] = _time.perf_counter() - start
        imitation = {
            "samples": int(X.shape[0]),
            "epochs": int(record.num_epochs),
            "best_epoch": int(record.best_epoch),
            "stop": record.stop,
            "mse_normalized": float(trained.performance(X, Y)),
        }
        say(
            f"stage 1: {record.num_epochs} epochs, MSE {imitation['mse_normalized']:.3g} "
            f"(output units of {OUTPUT_SCALE:g} V). {record.stop_message}"
        )
    else:
        from agvtrack.control.nn_tracker import load_weights

        trained, origin = load_weights(settings.start_weights)
        imitation = {"start_weights": settings.start_weights, "provenance": origin}
        say(f"stage 1: skipped, weights of {settings.start_weights}")
        return trained, imitation, None
    return trained, imitation, (trained, record, X, Y)


def _closed_loop_stage(
    trained: MLP,
    settings: TrackerTrainingSettings,
    say: Callable[[str], None],
    timings: dict[str, float],
) -> tuple[MLP, dict[str, Any]]:
    """Stage 2: LM on the closed-loop residuals, the validation-best weights kept.

    Returns the final network and the stage's record; adds its timing to ``timings``.
    """
    # stage-2 runs may be longer than stage 1's and hold further draws (extra_draws)
    training_suite = tuple(
        replace(s, duration=settings.closed_loop_duration) for s in settings.training_suite
    )
    validation_length = (
        settings.closed_loop_duration
        if settings.validation_duration is None
        else settings.validation_duration
    )
    validation_suite = tuple(
        replace(s, duration=min(s.duration, validation_length)) for s in settings.validation_suite
    )
    scales = settings.scales()
    problem = TrackerRunsProblem(
        trained,
        training_suite,
        settings.closed_loop_seeds,
        settings.voltage_limit,
        scales,
        extra_draws=True,
    )
    validation = TrackerRunsProblem(
        trained, validation_suite, settings.validation_seeds, settings.voltage_limit, scales
    )
    metric = settings.validation_metric
    theta0 = trained.get_params()
    if settings.equal_runs and settings.closed_loop_iterations > 0:
        problem.equalise(theta0)
    start = _time.perf_counter()
    theta, closed = closed_loop_lm(
        problem,
        validation,
        theta0,
        iterations=settings.closed_loop_iterations,
        max_fail=settings.max_fail,
        metric=metric,
        anchor_weight=settings.anchor_weight,
        fd_step=settings.fd_step,
        damping_tau=settings.damping_tau,
        say=say,
    )
    timings["closed_loop"] = _time.perf_counter() - start
    final = trained.copy()
    final.set_params(theta)
    closed |= {"residual_scales": scales, "limit_share": LIMIT_SHARE}
    return final, closed


def forward_difference_jacobian(
    residuals: Callable[[np.ndarray], np.ndarray], theta: np.ndarray, step: float
) -> tuple[np.ndarray, np.ndarray]:
    """Residuals and their forward-difference Jacobian at ``theta``, in one batched call.

    Parameter j moves by ``h_j = step · (1 + |θ_j|)``; ``residuals`` receives the base vector
    and the n perturbed ones as the rows of one ``(n + 1, n)`` array (one batched simulation of
    the closed loop) and returns their ``(n + 1, m)`` residuals.

    Parameters
    ----------
    residuals : callable
        ``(K, n) -> (K, m)`` residuals of K weight vectors.
    theta : ndarray, shape (n,)
        Point of evaluation.
    step : float
        Relative step (> 0).

    Returns
    -------
    r : ndarray, shape (m,)
        The residuals at ``theta``.
    jacobian : ndarray, shape (m, n)
        ``∂r/∂θ`` by forward differences.
    """
    h = step * (1.0 + np.abs(theta))
    r = residuals(np.vstack([theta, theta + np.diag(h)]))
    return r[0], ((r[1:] - r[0]) / h[:, None]).T


def closed_loop_lm(
    problem: TrackerRunsProblem,
    validation: TrackerRunsProblem,
    theta0: np.ndarray,
    *,
    iterations: int,
    max_fail: int,
    metric: str,
    anchor_weight: float,
    fd_step: float,
    damping_tau: float,
    say: Callable[[str], None],
    geodesic: bool = True,
    anchor_scale: np.ndarray | None = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Stage 2's LM: ``problem``'s residuals plus an anchor to ``theta0``, stopped on
    ``validation`` (``max_fail`` iterations without a new best ``metric``). ``geodesic``:
    the solver's geodesic acceleration (its default; off, every trial is the plain damped
    Gauss–Newton step). ``anchor_scale`` (shape ``(n,)``, > 0) divides each parameter's
    anchor residual, ``anchor_weight · (θ − θ₀) / anchor_scale`` (default ones: absolute units).

    Returns the parameters of the best validation score (``theta0`` if no iteration improves
    on it) and the stage's record.
    """
    from agvtrack.optim.lm import levenberg_marquardt

    best = {"theta": theta0.copy(), "cost": validation.score(theta0, metric), "iteration": 0}
    history = [{"iteration": 0, "validation_cost": best["cost"], "cost": None}]
    fails = {"count": 0}
    step = fd_step
    scale = np.ones(theta0.size) if anchor_scale is None else np.asarray(anchor_scale, float)
    if scale.shape != theta0.shape or not np.all(np.isfinite(scale) & (scale > 0)):
        raise ConfigError(
            "tracker.anchor_scale", anchor_scale, "positive numbers, one per parameter"
        )
    anchor = anchor_weight / scale

    def fun(theta: np.ndarray) -> np.ndarray:
        return np.concatenate((problem.residuals(theta[None, :])[0], anchor * (theta - theta0)))

    def jac(theta: np.ndarray) -> np.ndarray:
        _, jacobian = forward_difference_jacobian(problem.residuals, theta, step)
        return np.vstack((jacobian, np.diag(anchor)))

    def callback(it: Any) -> bool:
        vcost = validation.score(it.x, metric)
        history.append({"iteration": it.nit, "cost": it.cost, "validation_cost": vcost})
        if vcost < best["cost"]:
            best.update(theta=it.x.copy(), cost=vcost, iteration=it.nit)
            fails["count"] = 0
        else:
            fails["count"] += 1
        say(
            f"stage 2 iteration {it.nit}: cost {it.cost:.5g}, validation {vcost:.5g}"
            f" (best {best['cost']:.5g}, fails {fails['count']})"
        )
        return fails["count"] >= max_fail

    status = "skipped"
    if iterations > 0:
        outcome = levenberg_marquardt(
            fun,
            theta0,
            jac,
            damping="nielsen",
            tau=damping_tau,
            geodesic=geodesic,
            max_iter=iterations,
            callback=callback,
        )
        status = outcome.message
    closed = {
        "status": status,
        "runs": problem.runs,
        "validation_runs": validation.runs,
        "best_iteration": best["iteration"],
        "best_validation_cost": best["cost"],
        "start_validation_cost": history[0]["validation_cost"],
        "history": history,
        "validation_metric": metric,
    }
    say(
        f"stage 2: {status}; validation cost {history[0]['validation_cost']:.5g} → "
        f"{best['cost']:.5g} (iteration {best['iteration']})"
    )
    return best["theta"], closed


def holdout_scores(
    controllers: dict[str, dict[str, Any]],
    suite: Sequence[Scenario] = HOLDOUT_SUITE,
    voltage_limit: float = 24.0,
) -> dict[str, dict[str, float]]:
    """Pooled position RMSE and voltage variation of controllers on the held-out suite.

    How a teacher, a teacher's gains or a trained tracker are chosen without the evaluation
    suite: every controller table drives every run of ``suite`` (default
    :data:`~agvtrack.experiments.suites.HOLDOUT_SUITE`: references and streams in neither the
    training nor the evaluation suite) as :func:`~agvtrack.experiments.benchmark.run_benchmark`
    runs it (path-aware controllers given the reference).

    Returns
    -------
    dict
        Per label: ``median_position_rmse``, ``mean_position_rmse``, ``max_position_rmse`` [m]
        over all runs, ``mean_voltage_tv_per_s`` [V/s] and ``diverged`` (count of runs).
    """
    from agvtrack.experiments.benchmark import run_benchmark

    result = run_benchmark(controllers, suite, voltage_limit=voltage_limit)
    out = {}
    for label in controllers:
        per_run = {
            m: np.concatenate([result.metrics[s.name][label][m] for s in suite])
            for m in ("position_rmse", "voltage_tv_per_s", "diverged")
        }
        rmse = per_run["position_rmse"]
        out[label] = {
            "median_position_rmse": float(np.median(rmse)),
            "mean_position_rmse": float(np.mean(rmse)),
            "max_position_rmse": float(np.max(rmse)),
            "mean_voltage_tv_per_s": float(np.mean(per_run["voltage_tv_per_s"])),
            "diverged": int(np.sum(per_run["diverged"])),
        }
    return out


def save_weights(path: str | Path, result: TrackerTrainingResult, command: str) -> Path:
    """Write the network's weights and their provenance as versioned JSON (atomically)."""
    return write_network_file(path, result.net, WEIGHTS_KIND, result.provenance(command))
