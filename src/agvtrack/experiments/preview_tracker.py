"""Training the preview tracker (``nn_preview``): an NMPC teacher by dataset aggregation, then LM.

**The teacher** is the nonlinear MPC of :mod:`agvtrack.control.mpc` at the full 100 Hz: one
solve every 10 ms over a horizon of 100 intervals of 10 ms (one second ahead, the preview of the
learner, which sees the corners and the 24 V bound), on the nominal model, given the true
reference. Its weights are the tuned ones of ``agvtrack/data/baseline_gains.json`` (tuned at
20 Hz over 20 intervals of 50 ms) converted to the finer grid so that the NLP approximates the
same continuous-time cost: the stage weights times ``h/h₀ = 0.2`` (five times as many stages
sum the same integral), the voltage-increment weight times ``h₀/h = 5`` (a voltage ramp's
increments are five times smaller and five times as many) and the terminal factor times 5 (it
keeps its share of the stage sum), then the position weight times ``position_factor`` (the
selection the position-aware baselines were given; see docs/tracker.md for what was tried).

The targets are in the network's own coordinates: the common-mode correction of a sample
driven in reverse is turned by its direction of travel, as the law turns the output back
(:mod:`agvtrack.control.preview_tracker`).

**Stage 1, dataset aggregation** (DAgger, Ross, Gordon & Bagnell 2011): a policy drives every
run of the training suite; at every ``stride``-th sample the teacher solves from the state the
policy reached (warm-started along the run, its voltage-increment term given the voltage the
policy applied one sample before), and the pair (the learner's inputs at that state, the
teacher's voltages minus the feed-forward, in mixer coordinates / 10 V) joins the data set. The
network is trained by :func:`agvtrack.nn.train` (``"lm"``, MATLAB ``trainlm`` semantics, random
70/15/15 division, validation stop) on all pairs so far, continuing from its last weights; the
next iteration's policy is the trained learner. The first iteration's policy is the
position-selected LQR of ``agvtrack/data/position_gains.json`` (an NMPC closed loop would cost
one solve per sample; DAgger only needs states near the ones the expert would visit, then the
learner's own).

**Integral gains** start from the trained network's proportional gains: ``k = K_p / T_i`` with
``K_p`` the derivative of the network's common (differential) voltage with respect to the
along-track (cross-track) error at zero error on a straight reference at 0.35 m/s, and
``T_i`` = :data:`INTEGRAL_TIME` seconds.

**Stage 2** is the closed-loop LM of :mod:`agvtrack.experiments.tracker` on the whole
parameter vector (network and integral gains), with the samples after ``late_time`` weighed
``late_weight`` times more in the tracking terms so that the steady state pays. Its residual
terms are chosen (``residual_terms``: the shipped parameters' are the position error and the
voltage increments, :data:`POSITION_AND_VARIATION_TERMS`, the increments at
``increment_scale`` = 4 V), every run may be weighed alike (``equal_runs``), and each term's
share of the starting cost is recorded (docs/preview_tracker.md has the selection of the cost
on the coverage held-out suite).
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from agvtrack.control.base import Controller, Observation, unmix
from agvtrack.control.nn_tracker import OUTPUT_SCALE, feedforward_voltages, write_network_file
from agvtrack.control.preview_tracker import (
    FEATURE_SCALES,
    N_GAINS,
    WEIGHTS_KIND,
    PreviewTrackerController,
    make_network,
    preview_features,
    preview_window,
    travel_direction,
)
from agvtrack.errors import ConfigError
from agvtrack.experiments.suites import (
    COVERAGE_HOLDOUT_SUITE,
    COVERAGE_TRAINING_SUITE,
    HOLDOUT_SUITE,
    TRAINING_SUITE,
    Scenario,
    draw_run,
    simulate_runs,
)
from agvtrack.io import utc_timestamp
from agvtrack.nn.network import MLP
from agvtrack.trajectory import ReferenceSample
from agvtrack.vehicle import Vehicle, VehicleParams

__all__ = [
    "INTEGRAL_TIME",
    "POSITION_AND_VARIATION_TERMS",
    "PREVIEW_TRAINING_SUITE",
    "STAGE2_TERMS",
    "TRAINING_SUITES",
    "PreviewTrainingSettings",
    "PreviewTrainingResult",
    "aggregate",
    "initial_integral_gains",
    "label_states",
    "save_weights",
    "teacher_table",
    "train_preview_tracker",
]

#: Integral time [s] of the starting integral gains (``k = K_p / T_i``).
INTEGRAL_TIME = 2.0
#: The tuned NMPC's shooting interval [s] (``agvtrack/data/baseline_gains.json``).
TUNED_INTERVAL = 0.05
#: A visited state farther than this from the reference [m] is not labelled: the learner has
#: lost the path there and the teacher's plan from it teaches nothing about tracking.
LABEL_DISTANCE = 1.0
#: Every term of the closed-loop residuals (the first tracker's stage-2 cost).
STAGE2_TERMS: tuple[str, ...] = ("along", "cross", "heading", "speed", "increment", "limit")
#: The terms of the shipped parameters' stage 2: the position error (with the late window
#: weighed ``late_weight`` times) and the voltage increments.
POSITION_AND_VARIATION_TERMS: tuple[str, ...] = ("along", "cross", "increment")
#: What the preview tracker trains on: the coverage suite (the whole speed range, reversing,
#: tight corners, speed changes, motor and wheel spread) and the tracker's own training suite
#: with 3 of its seeds.
PREVIEW_TRAINING_SUITE: tuple[Scenario, ...] = (
    *(replace(s, seeds=3) for s in TRAINING_SUITE),
    *COVERAGE_TRAINING_SUITE,
)
#: The suites ``train-preview --training-suite`` names (the shipped stage 2: ``coverage``).
TRAINING_SUITES: dict[str, tuple[Scenario, ...]] = {
    "preview": PREVIEW_TRAINING_SUITE,
    "coverage": COVERAGE_TRAINING_SUITE,
}


@dataclass(frozen=True)
class PreviewTrainingSettings:
    """Budget and choices of :func:`train_preview_tracker` (see ``quick()``)."""

    seed: int = 0
    hidden: int = 12
    voltage_limit: float = 24.0
    stride: int = 10
    dagger_iterations: int = 2
    imitation_epochs: int = 60
    #: Factor on the teacher's position weight (the position selection).
    position_factor: float = 10.0
    teacher_horizon: int = 100
    closed_loop_iterations: int = 0
    closed_loop_duration: float = 15.0
    closed_loop_seeds: int = 1
    late_time: float = 5.0
    late_weight: float = 3.0
    anchor_weight: float = 0.05
    fd_step: float = 1e-5
    max_fail: int = 3
    #: Stage 2's residual terms (names of :data:`~agvtrack.experiments.tracker.RESIDUAL_SCALES`;
    #: default all of them, the first tracker's cost).
    residual_terms: tuple[str, ...] = STAGE2_TERMS
    #: Scale [V] of the voltage increments in stage 2's cost (their term is ``Σ (ΔE / scale)²``
    #: over both wheels and every sample): a smaller scale weighs the voltage variation more.
    increment_scale: float = 10.0
    #: Weigh every stage-2 run by the median of the starting position RMSEs over its own (a
    #: run lost at the start counts by its own RMSE), in training and validation alike.
    equal_runs: bool = False
    #: What stage 2 stops on and keeps the best of (``VALIDATION_METRICS`` of the tracker's
    #: stage 2: the validation suite's cost, or its median or mean position RMSE).
    validation_metric: str = "median_position_rmse"
    #: Stage 2's LM: the initial damping relative to the largest diagonal entry of ``JᵀJ``
    #: (Nielsen's ``τ``) and whether trials take the geodesic acceleration.
    damping_tau: float = 1.0
    geodesic: bool = True
    #: Anchor the integral gains by their relative change, ``(k − k₀)/k₀`` (``anchor_weight``
    #: times that), instead of their change in V/(m·s): at hundreds of V/(m·s) the absolute
    #: anchor holds them where stage 1 left them.
    relative_gain_anchor: bool = False
    #: A parameter file (``preview_tracker_weights``) stage 2 starts from instead of stage 1's
    #: network and starting gains (``None``: stage 1 runs).
    start_weights: str | None = None
    training_suite: tuple[Scenario, ...] = PREVIEW_TRAINING_SUITE
    validation_suite: tuple[Scenario, ...] = COVERAGE_HOLDOUT_SUITE

    @classmethod
    def quick(cls, seed: int = 0) -> PreviewTrainingSettings:
        """A small budget for tests: short runs, few seeds, one aggregation, few epochs."""
        return cls(
            seed=seed,
            hidden=4,
            stride=20,
            dagger_iterations=1,
            imitation_epochs=15,
            teacher_horizon=30,
            closed_loop_duration=3.0,
            training_suite=tuple(replace(s, seeds=1, duration=4.0) for s in TRAINING_SUITE[:2]),
            validation_suite=tuple(replace(s, seeds=1, duration=6.0) for s in HOLDOUT_SUITE[:2]),
        )

    def check(self) -> None:
        """Raise :class:`ConfigError` naming the first field out of range."""
        for name in ("hidden", "stride", "imitation_epochs", "teacher_horizon"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 100_000:
                raise ConfigError(f"tracker.{name}", value, "an integer in [1, 100000]")
        for name in ("dagger_iterations", "closed_loop_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 1000:
                raise ConfigError(f"tracker.{name}", value, "an integer in [0, 1000]")
        for name in (
            "position_factor",
            "voltage_limit",
            "late_weight",
            "fd_step",
            "increment_scale",
            "closed_loop_duration",
            "damping_tau",
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"tracker.{name}", value, "a finite number > 0")
        if (
            isinstance(self.max_fail, bool)
            or not isinstance(self.max_fail, int)
            or self.max_fail < 1
        ):
            raise ConfigError("tracker.max_fail", self.max_fail, "an integer >= 1")
        terms = self.residual_terms
        if not (
            isinstance(terms, tuple)
            and len(terms) > 0
            and set(terms) <= set(STAGE2_TERMS)
            and len(set(terms)) == len(terms)
        ):
            allowed = f"distinct names among {STAGE2_TERMS}"
            raise ConfigError("tracker.residual_terms", terms, allowed)
        for name in ("equal_runs", "geodesic", "relative_gain_anchor"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"tracker.{name}", getattr(self, name), "True or False")
        from agvtrack.experiments.tracker import VALIDATION_METRICS

        if self.validation_metric not in VALIDATION_METRICS:
            raise ConfigError(
                "tracker.validation_metric", self.validation_metric, f"one of {VALIDATION_METRICS}"
            )


@dataclass
class PreviewTrainingResult:
    """The trained law and what each stage did."""

    net: MLP
    gains: np.ndarray
    settings: PreviewTrainingSettings
    imitation: dict[str, Any]
    closed_loop: dict[str, Any]
    timings: dict[str, float] = field(default_factory=dict)

    def controller(self, **options: Any) -> PreviewTrackerController:
        """The trained controller (``options``: reference, voltage limit, ...)."""
        return PreviewTrackerController(self.net, self.gains, **options)

    def teacher(self) -> dict[str, Any] | None:
        """The NMPC table that labelled the imitation data of these parameters.

        Stage 1 of this run when it ran; otherwise the teacher recorded in the start file's
        provenance (``None`` when that file records none), never the table this run's own
        ``position_factor`` would give: a stage 2 from a file imitates nothing itself.
        """
        if "start_weights" in self.imitation:
            origin = self.imitation.get("provenance") or {}
            return origin.get("teacher") if isinstance(origin, dict) else None
        s = self.settings
        return teacher_table(s.position_factor, s.teacher_horizon, s.voltage_limit)

    def provenance(self, command: str) -> dict[str, Any]:
        """Command, seed, date, settings and stage statistics, for the weights file."""
        s = self.settings
        return {
            "command": command,
            "seed": s.seed,
            "date": utc_timestamp(),
            "teacher": self.teacher(),
            "settings": {
                k: getattr(s, k)
                for k in s.__dataclass_fields__
                if k not in ("training_suite", "validation_suite")
            },
            "training_suite": [sc.to_dict() for sc in s.training_suite],
            "validation_suite": [sc.to_dict() for sc in s.validation_suite],
            "imitation": self.imitation,
            "closed_loop": self.closed_loop,
            "timings": self.timings,
        }


def teacher_table(
    position_factor: float = 10.0, horizon: int = 100, voltage_limit: float = 24.0
) -> dict[str, Any]:
    """The NMPC teacher's table at 100 Hz (see the module docstring for the conversion)."""
    from agvtrack.control.mpc import NMPCController
    from agvtrack.experiments.tune_baselines import baseline_tables

    tuned = baseline_tables()["nmpc"]
    tuned.pop("name", None)
    weights = {**NMPCController.DEFAULTS, **tuned}
    fine = 0.01
    ratio = fine / TUNED_INTERVAL
    return {
        "name": "nmpc",
        "sample_time": fine,
        "horizon": int(horizon),
        "q_position": weights["q_position"] * ratio * float(position_factor),
        "q_heading": weights["q_heading"] * ratio,
        "q_speed": weights["q_speed"] * ratio,
        "r_increment": weights["r_increment"] / ratio,
        "terminal_weight": weights["terminal_weight"] / ratio,
        "voltage_limit": voltage_limit,
    }


def label_states(
    teacher: dict[str, Any],
    scenario: Scenario,
    times: np.ndarray,
    states: np.ndarray,
    previous: np.ndarray,
) -> np.ndarray:
    """The teacher's voltages [V] at visited states of one run, shape ``(K, 2)``.

    Parameters
    ----------
    teacher : dict
        NMPC table (:func:`teacher_table`); it is given the scenario's reference.
    scenario : Scenario
        The run's scenario (its reference).
    times : ndarray, shape (K,)
        Sampling instants [s], increasing.
    states : ndarray, shape (K, n)
        The states at those instants.
    previous : ndarray, shape (K, 2)
        The voltages applied one sample before each instant (the teacher's increment term).
    """
    from agvtrack.control import make_controller

    reference = scenario.build_reference()
    controller = make_controller({**teacher, "reference": reference}, VehicleParams())
    controller.reset(1)
    out = np.empty((times.size, 2))
    for k, t in enumerate(times):
        controller.applied(previous[k : k + 1])  # the increment term's E_{-1}
        sample = reference.sample(np.array([t]))
        out[k] = controller.step(Observation(float(t), states[k : k + 1], sample))[0]
    return out


def _label_many(
    teacher: dict[str, Any], jobs: Sequence[tuple[Scenario, np.ndarray, np.ndarray, np.ndarray]]
) -> list[np.ndarray]:
    """:func:`label_states` of every job (a module-level function: it runs in a worker)."""
    return [label_states(teacher, *job) for job in jobs]


def _visited(
    result: Any, scenario: Scenario, stride: int
) -> list[tuple[Scenario, np.ndarray, np.ndarray, np.ndarray]]:
    """Per run, the labelling job of its visited states: every ``stride``-th sample, kept while
    the run is within :data:`LABEL_DISTANCE` of the reference and not diverged."""
    jobs = []
    t = result.t
    index = np.arange(1, t.size - 1, stride)
    for b in range(result.state.shape[0]):
        near = result.position_error[b, index] < LABEL_DISTANCE
        keep = index[near & np.all(np.isfinite(result.state[b, index]), axis=1)]
        if keep.size == 0:
            continue
        previous = result.voltages[b, keep - 1]
        jobs.append((scenario, t[keep], result.state[b, keep], previous))
    return jobs


def _pairs(
    jobs: Sequence[tuple[Scenario, np.ndarray, np.ndarray, np.ndarray]],
    labels: Sequence[np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """The learner's inputs and the correction targets of labelled states."""
    vehicle = Vehicle()
    xs, ys = [], []
    for (scenario, times, states, _), voltages in zip(jobs, labels, strict=True):
        reference = scenario.build_reference()
        for k, t in enumerate(times):
            sample = reference.sample(np.array([t]))
            window = preview_window(reference, float(t), sample, 1)
            xs.append(preview_features(states[k : k + 1], sample, window))
        sample = reference.sample(times)
        ff = feedforward_voltages(vehicle, sample, times.size)
        differential, common = unmix(voltages - ff, "mixer")
        # the network's common-mode output is the virtual robot's (turned by the direction)
        direction = travel_direction(sample.v)
        ys.append(np.stack((direction * common, differential), -1) / OUTPUT_SCALE)
    return np.concatenate(xs), np.concatenate(ys)


def aggregate(
    policy: Callable[[Scenario], Controller],
    teacher: dict[str, Any],
    suite: Sequence[Scenario],
    *,
    stride: int,
    voltage_limit: float,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """One aggregation round: ``policy`` drives every run of ``suite``, the teacher labels.

    Returns the inputs ``X (P, N_FEATURES)`` (scaled), the targets ``Y (P, 2)`` (mixer
    coordinates / 10 V) and statistics of the round. The labelling of half the runs goes to a
    worker process when a second core is free.
    """
    from agvtrack import workers

    jobs = []
    rmse = []
    for scenario in suite:
        draws = [draw_run(scenario, i) for i in range(scenario.seeds)]
        result = simulate_runs(policy(scenario), scenario, draws, voltage_limit=voltage_limit)
        rmse.append(np.asarray(result.metrics()["position_rmse"], dtype=float))
        jobs.extend(_visited(result, scenario, stride))
    half = len(jobs) // 2
    beside = workers.start(_label_many, teacher, jobs[:half], what="the teacher's labels")
    labels_here = _label_many(teacher, jobs[half:])
    labels = [*beside.result(), *labels_here]
    X, Y = _pairs(jobs, labels)
    runs = np.concatenate(rmse)
    stats = {
        "pairs": int(X.shape[0]),
        "runs": int(runs.size),
        "median_position_rmse": float(np.median(runs)),
    }
    return X, Y, stats


def initial_integral_gains(net: MLP) -> np.ndarray:
    """``[k_along, k_cross]`` [V/(m·s)] from the network's proportional gains (module docstring).

    The network is differentiated by central differences of 1 mm at zero error on a straight
    reference at 0.35 m/s; a gain of the wrong sign (the network pushing the error up) gives 0.
    """
    controller = PreviewTrackerController(net)
    controller.reset(4)
    sample = ReferenceSample(
        t=np.zeros(4),
        x=np.zeros(4),
        y=np.zeros(4),
        theta=np.zeros(4),
        v=np.full(4, 0.35),
        omega=np.zeros(4),
        dv=np.zeros(4),
        domega=np.zeros(4),
    )
    h = 1e-3
    # the reference moved ahead (e1 = ±h) and to the left (e2 = ±h) of a robot at the origin
    state = np.zeros((4, 5))
    state[:, 3] = 0.35
    state[0, 0], state[1, 0], state[2, 1], state[3, 1] = -h, h, -h, h
    window = preview_window(None, 0.0, sample, 4)
    out = controller.feedback(preview_features(state, sample, window))
    k_along = (out[0, 0] - out[1, 0]) / (2 * h)
    k_cross = (out[2, 1] - out[3, 1]) / (2 * h)
    return np.maximum(np.array([k_along, k_cross]), 0.0) / INTEGRAL_TIME


def _lqr_policy(voltage_limit: float) -> Callable[[Scenario], Controller]:
    from agvtrack.control import make_controller
    from agvtrack.experiments.tune_baselines import position_selected_tables

    table = position_selected_tables()["lqr_pos"]
    return lambda scenario: make_controller(
        {**table, "voltage_limit": voltage_limit}, VehicleParams()
    )


def _learner_policy(
    net: MLP, gains: np.ndarray, voltage_limit: float
) -> Callable[[Scenario], Controller]:
    return lambda scenario: PreviewTrackerController(
        net, gains, reference=scenario.build_reference(), voltage_limit=voltage_limit
    )


def _imitation_stage(
    settings: PreviewTrainingSettings,
    say: Callable[[str], None],
    timings: dict[str, float],
    on_round: Callable[[], None] = lambda: None,
) -> tuple[MLP, dict[str, Any]]:
    from agvtrack.experiments.tracker import imitation_fit

    teacher = teacher_table(
        settings.position_factor, settings.teacher_horizon, settings.voltage_limit
    )
    net = make_network(settings.hidden, seed=settings.seed)
    policy = _lqr_policy(settings.voltage_limit)
    xs: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    rounds = []
    for round_index in range(settings.dagger_iterations + 1):
        start = _time.perf_counter()
        X, Y, stats = aggregate(
            policy,
            teacher,
            settings.training_suite,
            stride=settings.stride,
            voltage_limit=settings.voltage_limit,
        )
        xs.append(X)
        ys.append(Y)
        labelled = _time.perf_counter() - start
        X_all, Y_all = np.concatenate(xs), np.concatenate(ys)
        start = _time.perf_counter()
        net, record = imitation_fit(
            net,
            X_all,
            Y_all,
            seed=settings.seed + round_index,
            epochs=settings.imitation_epochs,
        )
        stats |= {
            "round": round_index,
            "policy": "lqr_pos" if round_index == 0 else "learner",
            "total_pairs": int(X_all.shape[0]),
            "epochs": int(record.num_epochs),
            "stop": record.stop,
            "mse_normalized": float(net.performance(X_all, Y_all)),
            "label_seconds": labelled,
            "training_seconds": _time.perf_counter() - start,
        }
        rounds.append(stats)
        say(
            f"aggregation round {round_index} ({stats['policy']}): median position RMSE "
            f"{stats['median_position_rmse']:.4g} m over {stats['runs']} runs; "
            f"{stats['total_pairs']} pairs, MSE {stats['mse_normalized']:.3g}"
        )
        policy = _learner_policy(net, np.zeros(N_GAINS), settings.voltage_limit)
        timings[f"round_{round_index}"] = labelled + stats["training_seconds"]
        on_round()
    return net, {"teacher": teacher, "rounds": rounds}


def train_preview_tracker(
    settings: PreviewTrainingSettings | None = None,
    *,
    log: Callable[[str], None] | None = None,
    progress: bool = False,
) -> PreviewTrainingResult:
    """Train the preview tracker (stage 1 by aggregation, then stage 2); no files written."""
    from threadpoolctl import threadpool_limits

    from agvtrack.progress import progress_bar, stage

    settings = PreviewTrainingSettings() if settings is None else settings
    settings.check()
    say = log or (lambda message: None)
    timings: dict[str, float] = {}
    with threadpool_limits(limits=1):
        if settings.start_weights is None:
            with progress_bar(transient=True, disable=not progress) as bar:
                rounds = bar.add_task(
                    "stage 1: aggregation rounds (label, imitate)",
                    total=settings.dagger_iterations + 1,
                )
                net, imitation = _imitation_stage(
                    settings, say, timings, on_round=lambda: bar.advance(rounds)
                )
            gains = initial_integral_gains(net)
            imitation["initial_integral_gains"] = gains.tolist()
            say(f"integral gains from the network: {gains.round(3).tolist()} V/(m s)")
        else:
            from agvtrack.control.preview_tracker import load_weights

            net, gains, origin = load_weights(settings.start_weights)
            imitation = {"start_weights": settings.start_weights, "provenance": origin}
            say(f"stage 1: skipped, parameters of {settings.start_weights}")
        with stage("stage 2: closed-loop LM", disable=not progress):
            start = _time.perf_counter()
            theta, closed = _closed_loop_stage(net, gains, settings, say)
            timings["closed_loop"] = _time.perf_counter() - start
    final = net.copy()
    final.set_params(theta[: net.n_params])
    return PreviewTrainingResult(
        final, theta[net.n_params :].copy(), settings, imitation, closed, timings
    )


def _closed_loop_stage(
    net: MLP,
    gains: np.ndarray,
    settings: PreviewTrainingSettings,
    say: Callable[[str], None],
) -> tuple[np.ndarray, dict[str, Any]]:
    """Stage 2: LM on the closed loop of the whole parameter vector, stopped on the
    validation suite's median position RMSE (the best validation parameters kept)."""
    from agvtrack.experiments.tracker import RESIDUAL_SCALES, TrackerRunsProblem, closed_loop_lm

    factory = _member_factory(net, settings.voltage_limit)
    late = (settings.late_time, settings.late_weight)
    scales = {**RESIDUAL_SCALES, "increment": float(settings.increment_scale)}
    training = tuple(
        replace(s, duration=settings.closed_loop_duration) for s in settings.training_suite
    )
    common = {"factory": factory, "late": late, "scales": scales, "terms": settings.residual_terms}
    problem = TrackerRunsProblem(
        net,
        training,
        settings.closed_loop_seeds,
        settings.voltage_limit,
        extra_draws=True,
        **common,
    )
    validation = TrackerRunsProblem(
        net,
        settings.validation_suite,
        max(s.seeds for s in settings.validation_suite),
        settings.voltage_limit,
        **common,
    )
    theta0 = np.concatenate((net.get_params(), gains))
    if settings.equal_runs and settings.closed_loop_iterations > 0:
        problem.equalise(theta0, count_lost=True)
        validation.equalise(theta0, count_lost=True)
    shares = {}
    if settings.closed_loop_iterations > 0:
        terms = problem.cost_terms(theta0)
        total = sum(terms.values())
        shares = {name: value / total for name, value in terms.items()}
        say(
            "stage 2 cost at the start: "
            + ", ".join(f"{name} {100 * share:.1f} %" for name, share in shares.items())
        )
    theta, record = closed_loop_lm(
        problem,
        validation,
        theta0,
        iterations=settings.closed_loop_iterations,
        max_fail=settings.max_fail,
        metric=settings.validation_metric,
        anchor_weight=settings.anchor_weight,
        fd_step=settings.fd_step,
        damping_tau=settings.damping_tau,
        say=say,
        geodesic=settings.geodesic,
        anchor_scale=_anchor_scale(theta0, net.n_params, settings.relative_gain_anchor),
    )
    return theta, record | {
        "late": list(late),
        "residual_terms": list(settings.residual_terms),
        "residual_scales": scales,
        "equal_runs": settings.equal_runs,
        "damping_tau": settings.damping_tau,
        "geodesic": settings.geodesic,
        "relative_gain_anchor": settings.relative_gain_anchor,
        "start_cost_shares": shares,
    }


def _anchor_scale(theta0: np.ndarray, n_weights: int, relative_gains: bool) -> np.ndarray:
    """Per parameter, the divisor of its stage-2 anchor residual: 1 for the network's weights;
    for the integral gains 1, or their starting value (at least 1 V/(m·s)) when relative."""
    scale = np.ones(theta0.size)
    if relative_gains:
        scale[n_weights:] = np.maximum(np.abs(theta0[n_weights:]), 1.0)
    return scale


def _member_factory(net: MLP, voltage_limit: float) -> Callable[[np.ndarray, Scenario], Controller]:
    """Controllers with one parameter vector per batch member, for the closed-loop problem."""

    def build(thetas: np.ndarray, scenario: Scenario) -> Controller:
        return PreviewTrackerController(
            net,
            theta=thetas,
            reference=scenario.build_reference(),
            voltage_limit=voltage_limit,
        )

    return build


def save_weights(path: str | Path, result: PreviewTrainingResult, command: str) -> Path:
    """Write the law's parameters and their provenance as versioned JSON (atomically)."""
    return write_network_file(
        path,
        result.net,
        WEIGHTS_KIND,
        result.provenance(command),
        integral_gains=result.gains,
        feature_scales=FEATURE_SCALES,
    )
