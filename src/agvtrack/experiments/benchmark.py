"""``agvtrack benchmark``: a race of trackers on the evaluation suite, with statistics.

Every controller drives every run of every scenario of the evaluation suite
(:data:`~agvtrack.experiments.suites.EVALUATION_SUITE`) at the same voltage limit; run ``i`` of a
scenario is the same perturbed plant, start offset and sensor-noise realisation for every
controller (paired comparisons). Model-based controllers use the nominal model.

Runs are independent, so they are grouped into tasks (:class:`BenchmarkTask`: one controller,
one scenario, a range of seed indices, as plain data) that run in-process or on a dask cluster.
Each run draws its randomness from its own stream (:func:`~agvtrack.experiments.suites.draw_run`)
and each member of a batched simulation evolves on its own, so the metrics are bit-identical
whatever the chunk size or scheduler (tested). Compute time per control step is measured, not
reproduced: a controller with a compiled kernel races on the compiled loop and its compute is
the compiled closed loop's time less that of a replay of its voltages through the same loop
(:func:`_compiled_run`, docs/benchmarks.md gives its resolution); any other controller runs
the NumPy loop, each ``step`` timed (:class:`~agvtrack.control.wrappers.StepTimer`).

The position-aware classical baselines race twice: with their gains tuned on the training cost
and, as ``kanayama_pos``, ``lqr_pos`` and ``pure_pursuit_pos`` (:data:`POSITION_SELECTED`),
after the tracker's own selection of position weights on the held-out suite
(:func:`agvtrack.experiments.tune_baselines.select_position_gains`); the best classical
baseline of the targets is taken over both.

Metrics per run (:data:`METRICS`): position, cross-track, heading and speed RMSE (time-weighted,
:func:`agvtrack.metrics.rmse`), the position RMSE of the late window (after
:func:`late_window_start`, :func:`agvtrack.metrics.late_rmse`), the largest position error, the
recovery time (the position error within :data:`~agvtrack.metrics.RECOVERY_THRESHOLD` for good;
the end of the run if never, :func:`agvtrack.metrics.recovery_time`), final position error,
control energy ``∫(E_R² + E_L²) dt``, voltage total variation per second, share of control
samples with a motor at the limit, controller compute per control step and member [µs] and per
second of control at the controller's own rate [µs/s], and *diverged*: the simulator's state
bound was exceeded or the position error exceeded :data:`RUNAWAY_DISTANCE`.

The leaderboard marks the Pareto front (:func:`pareto_front` on :data:`PARETO_OBJECTIVES`) per
scenario and pooled, and holds the targets of the learned tracker (:func:`tracker_targets`).
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agvtrack.control.base import Controller
from agvtrack.control.wrappers import StepTimer
from agvtrack.defaults import VOLTAGE_LIMIT
from agvtrack.errors import ConfigError
from agvtrack.experiments.suites import EVALUATION_SUITE, Scenario, draw_run, simulate_runs
from agvtrack.metrics import (
    LATE_WINDOW_START,
    RECOVERY_THRESHOLD,
    compute_per_second,
    late_rmse,
    recovery_time,
    voltage_tv_per_second,
)
from agvtrack.vehicle import VehicleParams

__all__ = [
    "BASELINES",
    "DEFAULT_CONTROLLERS",
    "PATH_AWARE",
    "POSITION_SELECTED",
    "TWIST_OUTPUT",
    "FIRST_TRACKER",
    "HEADLINE",
    "METRICS",
    "PAIRED_METRICS",
    "PARETO_OBJECTIVES",
    "POOLED_STATISTICS",
    "QUICK_NOTE",
    "RUNAWAY_DISTANCE",
    "BenchmarkResult",
    "BenchmarkTask",
    "leaderboard",
    "leaderboard_markdown",
    "late_window_start",
    "make_tasks",
    "paper_imitator_table",
    "pareto_front",
    "pooled_objectives",
    "is_reverse_scenario",
    "run_benchmark",
    "run_task",
    "format_value",
    "target_sentence",
    "target_status",
    "tracker_targets",
    "TRACKER_TARGETS",
]

#: The controllers raced by default. A registered controller joins by adding its name here.
DEFAULT_CONTROLLERS: tuple[str, ...] = (
    "pid",
    "fopid",
    "kanayama",
    "lqr",
    "pure_pursuit",
    "kanayama_pos",
    "lqr_pos",
    "pure_pursuit_pos",
    "nmpc",
    "nmpc_pos",
    "nn",
    "nn_tracker",
    "nn_preview",
)
#: Labels of the position-selected baselines (the tuned gains given the tracker's teacher
#: selection on the held-out suite, ``agvtrack/data/position_gains.json``) and the controller
#: each is.
POSITION_SELECTED: dict[str, str] = {
    "kanayama_pos": "kanayama",
    "lqr_pos": "lqr",
    "pure_pursuit_pos": "pure_pursuit",
    "nmpc_pos": "nmpc",
}
#: Labels of the twist-output variants (``output = "twist"`` inside a wheel-speed loop,
#: :mod:`agvtrack.control.twist`, with the controller's tuned gains) and the controller each
#: is; raced when named in ``--controllers``.
TWIST_OUTPUT: dict[str, str] = {
    "kanayama_twist": "kanayama",
    "lqr_twist": "lqr",
    "pure_pursuit_twist": "pure_pursuit",
}
#: Controllers given the scenario's reference itself (the true path ahead: pure pursuit's
#: look-ahead, NMPC's horizon) unless their table names one; the others see only the
#: observation's reference sample. Keyed by the table's ``name``, not its label
#: (``pure_pursuit_pos`` is path-aware too).
PATH_AWARE: tuple[str, ...] = ("pure_pursuit", "nmpc", "nn_preview")
#: Classical position-aware baselines of the targets ("at or below the best classical"), the
#: position-selected ones included.
BASELINES: tuple[str, ...] = (
    "kanayama",
    "lqr",
    "pure_pursuit",
    *(label for label, name in POSITION_SELECTED.items() if name != "nmpc"),
)
#: The learned tracker the headline comparisons and targets are about (the second design).
HEADLINE = "nn_preview"
#: The first learned tracker: the headline of a benchmark that did not race :data:`HEADLINE`.
FIRST_TRACKER = "nn_tracker"
#: A run whose position error exceeds this [m] counts as diverged (ran away).
RUNAWAY_DISTANCE = 2.0
#: Metrics of every run, smaller is better for all of them.
METRICS: tuple[str, ...] = (
    "position_rmse",
    "late_position_rmse",
    "max_position_error",
    "recovery_time",
    "cross_track_rmse",
    "heading_rmse",
    "speed_rmse",
    "position_final",
    "control_energy",
    "voltage_tv_per_s",
    "saturated_share",
    "compute_us",
    "compute_per_second_us",
    "diverged",
)
UNITS = {
    "position_rmse": "m",
    "late_position_rmse": "m",
    "max_position_error": "m",
    "recovery_time": "s",
    "cross_track_rmse": "m",
    "heading_rmse": "rad",
    "speed_rmse": "m/s",
    "position_final": "m",
    "control_energy": "V²·s",
    "voltage_tv_per_s": "V/s",
    "saturated_share": "1",
    "compute_us": "µs",
    "compute_per_second_us": "µs/s",
    "diverged": "1",
}
#: Each metric in words, for the leaderboard's and the report's column headers.
METRIC_LABELS = {
    "position_rmse": "position RMSE",
    "late_position_rmse": "late-window position RMSE",
    "max_position_error": "max position error",
    "recovery_time": "recovery time",
    "cross_track_rmse": "cross-track RMSE",
    "heading_rmse": "heading RMSE",
    "speed_rmse": "speed RMSE",
    "position_final": "final position error",
    "control_energy": "control energy",
    "voltage_tv_per_s": "voltage variation",
    "saturated_share": "share of time at the voltage limit",
    "compute_us": "compute per step",
    "compute_per_second_us": "compute per second of control",
    "diverged": "diverged",
}
#: Metrics compared bit for bit between schedules (compute time is measured, not reproduced).
REPRODUCIBLE = tuple(m for m in METRICS if m not in ("compute_us", "compute_per_second_us"))
#: Metrics besides the position RMSE that the headline controller is compared on, run by run
#: (``metric_comparisons`` of the leaderboard).
PAIRED_METRICS: tuple[str, ...] = (
    "late_position_rmse",
    "max_position_error",
    "recovery_time",
    "voltage_tv_per_s",
)
#: The objectives of the Pareto front, all smaller-is-better: accuracy, smoothness, cost.
PARETO_OBJECTIVES: tuple[str, ...] = ("position_rmse", "voltage_tv_per_s", "compute_per_second_us")
#: Seeds simulated together in one batch. A member's arithmetic may depend on the batch it is
#: in (a BLAS matrix product, as in the FOPID's fractional filters, sums in a batch-dependent
#: order), so runs are always simulated in these fixed blocks of seed indices, and tasks are
#: whole blocks: the bits then do not depend on the chunk size or the scheduler.
SIMULATION_BLOCK = 5
#: Every how many samples the stored time series keep a point (for the figures).
SERIES_STRIDE = 10


@dataclass(frozen=True)
class BenchmarkTask:
    """One unit of work: a controller on seeds ``start:stop`` of a scenario (plain data)."""

    label: str
    table: dict[str, Any]
    scenario: Scenario
    start: int
    stop: int
    voltage_limit: float
    dt: float = 0.01


def late_window_start(duration: float) -> float:
    """Start of the late window of a run of ``duration`` seconds [s].

    :data:`~agvtrack.metrics.LATE_WINDOW_START` (10 s), or half the run for a run shorter than
    twice that (a 1 s smoke run's window is its second half), so every run has a late window.
    """
    return min(LATE_WINDOW_START, 0.5 * float(duration))


def build_controller(
    table: Mapping[str, Any], voltage_limit: float, reference: Any = None
) -> Controller:
    """A controller from its table, with the benchmark's voltage limit (nominal model).

    ``nn`` may carry its networks inline (``orientation``/``velocity`` as :meth:`MLP.to_dict`
    dictionaries), so a task is self-contained on a remote worker. A :data:`PATH_AWARE`
    controller without a ``reference`` in its table is given ``reference`` (the scenario's).
    """
    from agvtrack.control import make_controller

    options = dict(table)
    options.setdefault("voltage_limit", voltage_limit)
    if options.get("name") in PATH_AWARE and reference is not None:
        options.setdefault("reference", reference)
    if options.get("name") == "nn" and isinstance(options.get("orientation"), dict):
        from agvtrack.control.neural import NeuralController
        from agvtrack.nn.network import MLP

        options.pop("name")
        orientation = MLP.from_dict(options.pop("orientation"))
        velocity = MLP.from_dict(options.pop("velocity"))
        return NeuralController(orientation, velocity, **options)
    return make_controller(options, VehicleParams())


def run_task(task: BenchmarkTask) -> dict[str, np.ndarray]:
    """Simulate one task (block by block) and return per-run metrics and subsampled series."""
    outputs = []
    for start in range(task.start, task.stop, SIMULATION_BLOCK):
        stop = min(start + SIMULATION_BLOCK, task.stop)
        outputs.append(_run_block(task, start, stop))
    return {key: np.concatenate([o[key] for o in outputs]) for key in outputs[0]} | {
        key: outputs[0][key] for key in ("series_t", "reference_xy")
    }


def _run_block(task: BenchmarkTask, start: int, stop: int) -> dict[str, np.ndarray]:
    from threadpoolctl import threadpool_limits

    draws = [draw_run(task.scenario, i) for i in range(start, stop)]
    with threadpool_limits(limits=1):
        controller = build_controller(
            task.table, task.voltage_limit, task.scenario.build_reference()
        )
        if _runs_compiled(controller, task, len(draws)):
            result, compute_seconds = _compiled_run(controller, task, draws)
        else:
            timer = StepTimer(controller)
            result = simulate_runs(
                timer, task.scenario, draws, voltage_limit=task.voltage_limit, dt=task.dt
            )
            compute_seconds = timer.seconds / max(timer.calls, 1)
    t = result.t
    summary = result.metrics()
    position = result.position_error
    u = result.voltages
    at_limit = np.any(np.abs(u[:, :-1]) >= task.voltage_limit * (1 - 1e-9), axis=-1)
    members = len(draws)
    diverged = result.diverged | (np.max(position, axis=1) > RUNAWAY_DISTANCE)
    compute_us = np.full(members, 1e6 * compute_seconds / members)
    return {
        "position_rmse": summary["position_rmse"],
        "late_position_rmse": late_rmse(position, t, late_window_start(task.scenario.duration)),
        "max_position_error": summary["position_max"],
        "recovery_time": recovery_time(position, t),
        "cross_track_rmse": summary["cross_track_rmse"],
        "heading_rmse": summary["heading_rmse"],
        "speed_rmse": summary["speed_rmse"],
        "position_final": summary["position_final"],
        "control_energy": summary["control_energy"],
        "voltage_tv_per_s": voltage_tv_per_second(u, t),
        "saturated_share": np.mean(at_limit, axis=1),
        "compute_us": compute_us,
        "compute_per_second_us": compute_per_second(compute_us, controller.sample_time),
        "diverged": diverged.astype(float),
        "series_t": t[::SERIES_STRIDE],
        "series_position_error": position[:, ::SERIES_STRIDE],
        "series_xy": result.state[:, ::SERIES_STRIDE, :2],
        "reference_xy": np.stack((result.reference.x, result.reference.y), -1)[::SERIES_STRIDE],
    }


#: Compiled closed loops and their replays are timed this many times each (the least time of
#: each counts: the first run in a process also loads or compiles the loop), and up to
#: :data:`TIMING_MAX_REPEATS` times while the difference is not yet above zero.
TIMING_REPEATS = 5
TIMING_MAX_REPEATS = 10


def _runs_compiled(controller: Controller, task: BenchmarkTask, members: int) -> bool:
    """Whether the simulation of ``members`` runs of the task runs ``controller`` compiled:
    it has a kernel for these settings, and the scenario's plant does not change during the
    run (a plant change runs the NumPy loop, see :func:`agvtrack.sim.simulate`)."""
    from agvtrack.sim.kernels import has_kernel

    change = task.scenario.plant_change
    if change is not None and change[0] < task.scenario.duration:
        return False
    samples = -(-round(task.scenario.duration / task.dt) // _hold_steps(controller, task.dt))
    return has_kernel(controller, members, samples)


def _hold_steps(controller: Controller, dt: float) -> int:
    return max(1, round(controller.sample_time / dt))


def _compiled_run(
    controller: Controller, task: BenchmarkTask, draws: Sequence[Any]
) -> tuple[Any, float]:
    """The runs on the compiled loop, and the law's compute time per control step [s].

    The compute time is the wall time of the compiled closed loop (its compiled calls,
    ``SimResult.info["compiled_time"]``) less that of the same
    simulation (plant, noise, limit, members, bookkeeping) replaying the voltages the closed
    loop applied (:class:`~agvtrack.sim.kernels.VoltageReplay`), which retraces the same
    states: what remains is the law's own cost. Each is the least of :data:`TIMING_REPEATS`
    runs on one numba thread, as the Python-stepped laws are timed on one BLAS thread.
    """
    import numba

    from agvtrack.sim.kernels import VoltageReplay

    def run(law: Controller) -> Any:
        return simulate_runs(
            law, task.scenario, draws, voltage_limit=task.voltage_limit, dt=task.dt
        )

    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        result = run(controller)
        hold = _hold_steps(controller, task.dt)
        steps = len(result.t) - 1
        samples = -(-steps // hold)
        replay = VoltageReplay(result.voltages[:, :steps:hold], controller.sample_time)
        closed_loop, plant_only = [result.info["compiled_time"]], []
        while len(plant_only) < TIMING_REPEATS or (
            min(closed_loop) <= min(plant_only) and len(plant_only) < TIMING_MAX_REPEATS
        ):
            timed = run(replay)
            if timed.info["kernel"] != "compiled":
                raise RuntimeError("the voltage replay ran the NumPy loop")
            plant_only.append(timed.info["compiled_time"])
            if len(closed_loop) < len(plant_only):
                closed_loop.append(run(controller).info["compiled_time"])
    finally:
        numba.set_num_threads(threads)
    if result.info["kernel"] != "compiled":
        raise RuntimeError(f"{task.label} was expected to run compiled, and ran the NumPy loop")
    return result, max(0.0, min(closed_loop) - min(plant_only)) / samples


def make_tasks(
    controllers: Mapping[str, Mapping[str, Any]],
    suite: Sequence[Scenario],
    *,
    chunk_size: int | None = None,
    voltage_limit: float = VOLTAGE_LIMIT,
) -> list[BenchmarkTask]:
    """All tasks, scenario by scenario and controller by controller, seeds in chunks."""
    tasks = []
    for scenario in suite:
        size = scenario.seeds if chunk_size is None else chunk_size
        for label, table in controllers.items():
            for start in range(0, scenario.seeds, size):
                stop = min(start + size, scenario.seeds)
                tasks.append(
                    BenchmarkTask(label, dict(table), scenario, start, stop, voltage_limit)
                )
    return tasks


@dataclass
class BenchmarkResult:
    """Per scenario and controller: metric arrays over seeds, and time series for figures."""

    suite: tuple[Scenario, ...]
    controllers: dict[str, dict[str, Any]]
    metrics: dict[str, dict[str, dict[str, np.ndarray]]]
    series: dict[str, dict[str, dict[str, np.ndarray]]]
    info: dict[str, Any] = field(default_factory=dict)


def _check_controllers(controllers: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    from agvtrack.control import CONTROLLER_NAMES

    if not controllers:
        raise ConfigError("controllers", "none", "at least one controller")
    out = {}
    for label, table in controllers.items():
        if table.get("name") not in CONTROLLER_NAMES:
            raise ConfigError(
                f"controllers.{label}", table.get("name"), f"one of {list(CONTROLLER_NAMES)}"
            )
        out[str(label)] = dict(table)
    return out


def run_benchmark(
    controllers: Mapping[str, Mapping[str, Any]],
    suite: Sequence[Scenario] = EVALUATION_SUITE,
    *,
    chunk_size: int | None = None,
    voltage_limit: float = VOLTAGE_LIMIT,
    client: Any = None,
    progress: Callable[[int, int], None] | None = None,
) -> BenchmarkResult:
    """Run every controller on every run of ``suite``.

    Parameters
    ----------
    controllers : mapping of label to controller table
        ``{"fopid": {"name": "fopid"}, ...}``; tables as :func:`build_controller` takes them.
    suite : sequence of Scenario
    chunk_size : int, optional
        Seeds per task, a multiple of :data:`SIMULATION_BLOCK` (default: a scenario's seeds in
        one task).
    voltage_limit : float
        Actuator limit [V] of the plant and the controllers.
    client : dask.distributed.Client, optional
        Run the tasks on this client; in-process if ``None``.
    progress : callable, optional
        ``progress(done, total)`` after every task.
    """
    tables = _check_controllers(controllers)
    if chunk_size is not None and (
        isinstance(chunk_size, bool)
        or not isinstance(chunk_size, int)
        or chunk_size < 1
        or chunk_size % SIMULATION_BLOCK
    ):
        raise ConfigError(
            "chunk_size", chunk_size, f"a positive multiple of {SIMULATION_BLOCK} seeds"
        )
    if not (np.isfinite(voltage_limit) and voltage_limit > 0):
        raise ConfigError("voltage_limit", voltage_limit, "a number > 0 [V]")
    names = [s.name for s in suite]
    if len(set(names)) != len(names) or not names:
        raise ConfigError("suite", names, "at least one scenario, distinct names")
    sample_times = {}
    for label, table in tables.items():  # fail before the expensive work on a bad table
        sample_times[label] = build_controller(table, voltage_limit).sample_time
    tasks = make_tasks(tables, suite, chunk_size=chunk_size, voltage_limit=voltage_limit)
    start = _time.perf_counter()
    outputs = _run_tasks(tasks, client, progress)
    wall = _time.perf_counter() - start
    metrics: dict[str, dict[str, dict[str, np.ndarray]]] = {s.name: {} for s in suite}
    series: dict[str, dict[str, dict[str, np.ndarray]]] = {s.name: {} for s in suite}
    grouped: dict[tuple[str, str], list[dict[str, np.ndarray]]] = {}
    for task, out in zip(tasks, outputs, strict=True):
        grouped.setdefault((task.scenario.name, task.label), []).append(out)
    for (scenario, label), parts in grouped.items():
        metrics[scenario][label] = {m: np.concatenate([p[m] for p in parts]) for m in METRICS}
        series[scenario][label] = {
            "t": parts[0]["series_t"],
            "position_error": np.concatenate([p["series_position_error"] for p in parts]),
            "xy": np.concatenate([p["series_xy"] for p in parts]),
            "reference_xy": parts[0]["reference_xy"],
        }
    info = {
        "tasks": len(tasks),
        "chunk_size": chunk_size,
        "voltage_limit": voltage_limit,
        "wall_time": wall,
        "runaway_distance": RUNAWAY_DISTANCE,
        "sample_times": sample_times,
        "late_window_start": LATE_WINDOW_START,
        "recovery_threshold": RECOVERY_THRESHOLD,
    }
    return BenchmarkResult(tuple(suite), tables, metrics, series, info)


def _run_tasks(
    tasks: list[BenchmarkTask], client: Any, progress: Callable[[int, int], None] | None
) -> list[dict[str, np.ndarray]]:
    total = len(tasks)
    if client is None:
        outputs = []
        for done, task in enumerate(tasks, start=1):
            outputs.append(run_task(task))
            if progress is not None:
                progress(done, total)
        return outputs
    from dask.distributed import as_completed  # optional dependency: only with a client

    futures = client.map(run_task, tasks, pure=False)
    index = {future.key: k for k, future in enumerate(futures)}
    results: list[dict[str, np.ndarray] | None] = [None] * total
    for done, future in enumerate(as_completed(futures), start=1):
        results[index[future.key]] = future.result()
        if progress is not None:
            progress(done, total)
    return [r for r in results if r is not None]


# --------------------------------------------------------------------------------------------
# statistics and the leaderboard
# --------------------------------------------------------------------------------------------
def leaderboard(result: BenchmarkResult, headline: str | None = None) -> dict[str, Any]:
    """Means with 95 % intervals, paired win rates, Wilcoxon tests and the targets, as JSON.

    ``headline`` is the controller the comparisons and targets are about (default:
    :data:`HEADLINE`, ``nn_preview``, when it raced, else :data:`FIRST_TRACKER`); the learned
    tracker's targets compare it with the position-selected NMPC ``nmpc_pos`` when that raced,
    else with ``nmpc``.
    """
    from agvtrack.stats import mean_ci

    labels = list(result.controllers)
    if headline is None:
        headline = HEADLINE if HEADLINE in labels else FIRST_TRACKER
    nmpc = "nmpc_pos" if "nmpc_pos" in labels else "nmpc"
    scenarios: dict[str, Any] = {}
    for sc in result.suite:
        per = result.metrics[sc.name]
        scenarios[sc.name] = {
            "scenario": sc.to_dict(),
            "metrics": {label: {m: mean_ci(per[label][m]) for m in METRICS} for label in labels},
            "late_window_start": late_window_start(sc.duration),
            "pareto_front": pareto_front(
                {
                    label: [float(np.mean(per[label][m])) for m in PARETO_OBJECTIVES]
                    for label in labels
                }
            ),
        }
    others = [label for label in labels if label != headline] if headline in labels else []
    comparisons = {other: _paired(result, headline, other, "position_rmse") for other in others}
    metric_comparisons = {
        m: {other: _paired(result, headline, other, m) for other in others} for m in PAIRED_METRICS
    }
    return {
        "controllers": result.controllers,
        "headline": headline,
        "units": UNITS,
        "scenarios": scenarios,
        "comparisons": comparisons,
        "metric_comparisons": metric_comparisons if others else {},
        "targets": targets(result, headline),
        "pareto_front": {
            "objectives": list(PARETO_OBJECTIVES),
            "per_scenario_statistic": "mean over the scenario's runs",
            "pooled_statistics": dict(POOLED_STATISTICS),
            "pooled": pareto_front(
                {label: list(pooled_objectives(result, label).values()) for label in labels}
            ),
        },
        "tracker_targets": tracker_targets(result, headline, nmpc=nmpc),
        "info": result.info,
    }


def _paired(result: BenchmarkResult, headline: str, other: str, metric: str) -> dict[str, Any]:
    """Paired statistics of ``headline`` against ``other`` on ``metric``, per scenario, pooled."""
    from agvtrack.stats import paired_win_rate, wilcoxon_signed_rank

    rows = {}
    pooled_a, pooled_b = [], []
    for sc in result.suite:
        a = result.metrics[sc.name][headline][metric]
        b = result.metrics[sc.name][other][metric]
        pooled_a.append(a)
        pooled_b.append(b)
        rows[sc.name] = {
            "win_rate": paired_win_rate(a, b),
            "mean_ratio": _ratio(float(np.mean(a)), float(np.mean(b))),
            "wilcoxon": wilcoxon_signed_rank(a, b),
        }
    a, b = np.concatenate(pooled_a), np.concatenate(pooled_b)
    return {
        "metric": metric,
        "per_scenario": rows,
        "pooled": {
            "runs": int(a.size),
            "win_rate": paired_win_rate(a, b),
            "wilcoxon": wilcoxon_signed_rank(a, b),
        },
    }


def _pooled(result: BenchmarkResult, label: str, metric: str) -> np.ndarray:
    return np.concatenate([result.metrics[s.name][label][metric] for s in result.suite])


def pareto_front(points: Mapping[str, Sequence[float]]) -> list[str]:
    """The labels of the non-dominated points, in the order given (all smaller-is-better).

    A point is dominated when another is at least as good on every objective and better on
    one. Equal points do not dominate one another (both stay on the front), and a single point
    is its own front.

    Parameters
    ----------
    points : mapping of label to sequence of float
        One point per label, all with the same number of objectives (finite values).

    Returns
    -------
    list of str
        The labels on the front.

    Raises
    ------
    ConfigError
        For no points, points of different lengths or non-finite values.

    Examples
    --------
    >>> pareto_front({"a": [1.0, 5.0], "b": [2.0, 2.0], "c": [2.0, 3.0], "d": [1.0, 5.0]})
    ['a', 'b', 'd']
    """
    labels = list(points)
    if not labels:
        raise ConfigError("points", "none", "at least one labelled point")
    rows = [np.asarray(points[label], dtype=float).ravel() for label in labels]
    if len({row.size for row in rows}) != 1 or rows[0].size == 0:
        sizes = {label: row.size for label, row in zip(labels, rows, strict=True)}
        raise ConfigError("points", sizes, "the same number (>= 1) of objectives for every label")
    values = np.stack(rows)
    if not np.all(np.isfinite(values)):
        raise ConfigError("points", "non-finite values", "finite objective values")
    # [i, j]: point j is at least as good as point i everywhere, and better somewhere
    no_worse = np.all(values[None, :, :] <= values[:, None, :], axis=-1)
    better = np.any(values[None, :, :] < values[:, None, :], axis=-1)
    dominated = np.any(no_worse & better, axis=1)
    return [label for label, out in zip(labels, dominated, strict=True) if not out]


#: The statistic over every run of the suite that places a controller on the pooled front (and
#: in the report's accuracy-against-effort plot).
POOLED_STATISTICS: dict[str, str] = {
    "position_rmse": "median",
    "voltage_tv_per_s": "mean",
    "compute_per_second_us": "mean",
}


def pooled_objectives(result: BenchmarkResult, label: str) -> dict[str, float]:
    """A controller's :data:`PARETO_OBJECTIVES` over every run of the suite.

    The median position RMSE (robust to the few runs that run away) and the means of the
    voltage variation and the compute per second (:data:`POOLED_STATISTICS`).
    """
    reducers = {"median": np.median, "mean": np.mean}
    return {
        m: float(reducers[POOLED_STATISTICS[m]](_pooled(result, label, m)))
        for m in PARETO_OBJECTIVES
    }


def targets(result: BenchmarkResult, headline: str = HEADLINE) -> dict[str, Any]:
    """The issue's targets for ``headline``: each with the measured value and whether it holds."""
    labels = list(result.controllers)
    if headline not in labels:
        return {}
    out: dict[str, Any] = {}
    diverged = int(_pooled(result, headline, "diverged").sum())
    out["never_diverges"] = {"diverged_runs": diverged, "holds": diverged == 0}
    median = float(np.median(_pooled(result, headline, "position_rmse")))
    if "fopid" in labels:
        ratios = {
            s.name: float(
                np.mean(result.metrics[s.name][headline]["position_rmse"])
                / np.mean(result.metrics[s.name]["fopid"]["position_rmse"])
            )
            for s in result.suite
        }
        out["beats_fopid_every_scenario"] = {
            "mean_position_rmse_ratio": ratios,
            "holds": all(r < 1 for r in ratios.values()),
        }
        tv = float(
            np.mean(_pooled(result, headline, "voltage_tv_per_s"))
            / np.mean(_pooled(result, "fopid", "voltage_tv_per_s"))
        )
        out["voltage_tv_at_most_2x_fopid"] = {"ratio": tv, "holds": tv <= 2.0}
    classical = [b for b in BASELINES if b in labels]
    if classical:
        medians = {b: float(np.median(_pooled(result, b, "position_rmse"))) for b in classical}
        best = min(medians, key=medians.__getitem__)
        out["median_position_rmse_at_most_best_classical"] = {
            "median": median,
            "classical_medians": medians,
            "ratio_to_best": median / medians[best],
            "holds": median <= medians[best],
        }
    if "nmpc" in labels:
        accuracy = median / float(np.median(_pooled(result, "nmpc", "position_rmse")))
        compute = float(
            np.mean(_pooled(result, headline, "compute_us"))
            / np.mean(_pooled(result, "nmpc", "compute_us"))
        )
        entry = {"median_ratio": accuracy, "compute_ratio": compute}
        rates = result.info.get("sample_times", {})
        if headline in rates and "nmpc" in rates:
            # per second of control: the two may step at different rates
            entry["compute_ratio_per_second"] = compute * rates["nmpc"] / rates[headline]
        entry["holds"] = accuracy <= 1.5 and compute <= 0.01
        out["within_1.5x_of_nmpc_at_1_100_compute"] = entry
    return out


def is_reverse_scenario(scenario: Scenario) -> bool:
    """Whether a scenario drives in reverse: its reference says ``reverse = true``, or ``reverse``
    is a word of its name (``circle_reverse``; not ``circle_reversed``, the circle driven
    forwards the other way round)."""
    return scenario.reference.get("reverse") is True or "reverse" in scenario.name.split("_")


def _ratio(a: float, b: float) -> float:
    if b > 0:
        return a / b
    return 1.0 if a == b else float("inf")


#: The targets of the learned tracker: key, what it asks, threshold and whether the measured
#: value must be at most (``"<="``) or at least (``">="``) the threshold.
TRACKER_TARGETS: tuple[tuple[str, str, float, str], ...] = (
    (
        "never_lost_where_classical_holds",
        f"runs more than {RUNAWAY_DISTANCE:g} m off where a classical baseline holds the path",
        0,
        "<=",
    ),
    (
        "median_ratio_to_best_classical",
        "median over scenarios of the position-RMSE ratio to the best classical baseline",
        0.85,
        "<=",
    ),
    (
        "late_window_at_or_below_best_classical",
        "share of scenarios with a late-window RMSE at or below the best classical baseline's",
        0.8,
        ">=",
    ),
    (
        "reverse_within_1.5x_best_baseline",
        "largest position-RMSE ratio to the best baseline in a reverse scenario",
        1.5,
        "<=",
    ),
    ("median_within_1.1x_nmpc", "ratio of the median position RMSE to NMPC's", 1.1, "<="),
    (
        "compute_per_second_at_most_1_100_nmpc",
        "ratio of the compute per second of control to NMPC's",
        0.01,
        "<=",
    ),
    (
        "median_voltage_tv_at_most_lqr",
        "ratio of the median voltage total variation to the LQR's",
        1.0,
        "<=",
    ),
)


class _Measure:
    """Per-scenario means and pooled values of one result, for the targets."""

    def __init__(self, result: BenchmarkResult) -> None:
        self.result = result
        self.names = [s.name for s in result.suite]

    def mean(self, scenario: str, label: str, metric: str) -> float:
        return float(np.mean(self.result.metrics[scenario][label][metric]))

    def best(self, scenario: str, candidates: Sequence[str], metric: str) -> tuple[str, float]:
        values = {c: self.mean(scenario, c, metric) for c in candidates}
        winner = min(values, key=values.__getitem__)
        return winner, values[winner]

    def pooled(self, label: str, metric: str, statistic: Callable = np.median) -> float:
        return float(statistic(_pooled(self.result, label, metric)))


def _classical_targets(
    measure: _Measure, tracker: str, classical: Sequence[str]
) -> dict[str, tuple[Any, dict]]:
    """Targets 1–3: lost runs, the median ratio and the late window against the classical."""
    lost, ratios, late, late_best = {}, {}, {}, {}
    for name in measure.names:
        runs = measure.result.metrics[name]
        held = np.any([runs[b]["diverged"] == 0 for b in classical], axis=0)
        lost[name] = int(np.sum((runs[tracker]["diverged"] > 0) & held))
        _, value = measure.best(name, classical, "position_rmse")
        ratios[name] = _ratio(measure.mean(name, tracker, "position_rmse"), value)
        late_best[name], value = measure.best(name, classical, "late_position_rmse")
        late[name] = measure.mean(name, tracker, "late_position_rmse") <= value
    return {
        "never_lost_where_classical_holds": (
            sum(lost.values()),
            {"runs_per_scenario": lost, "baselines": list(classical)},
        ),
        "median_ratio_to_best_classical": (
            float(np.median(list(ratios.values()))),
            {"ratio_per_scenario": ratios},
        ),
        "late_window_at_or_below_best_classical": (
            float(np.mean(list(late.values()))),
            {"at_or_below": late, "best_classical": late_best},
        ),
    }


def _reverse_target(
    measure: _Measure, tracker: str, others: Sequence[str], reverse: Sequence[str]
) -> dict[str, tuple[Any, dict]]:
    """Target 4: the worst ratio to the best other controller over the reverse scenarios."""
    ratios, winners = {}, {}
    for name in reverse:
        winners[name], value = measure.best(name, others, "position_rmse")
        ratios[name] = _ratio(measure.mean(name, tracker, "position_rmse"), value)
    details = {"ratio_per_scenario": ratios, "best_baseline": winners}
    return {"reverse_within_1.5x_best_baseline": (max(ratios.values()), details)}


def _nmpc_targets(measure: _Measure, tracker: str, nmpc: str) -> dict[str, tuple[Any, dict]]:
    """Targets 5–6: accuracy and compute per second against the NMPC."""
    ours, theirs = measure.pooled(tracker, "position_rmse"), measure.pooled(nmpc, "position_rmse")
    compute = measure.pooled(tracker, "compute_per_second_us", np.mean)
    nmpc_compute = measure.pooled(nmpc, "compute_per_second_us", np.mean)
    return {
        "median_within_1.1x_nmpc": (
            _ratio(ours, theirs),
            {"median": ours, "nmpc": nmpc, "nmpc_median": theirs},
        ),
        "compute_per_second_at_most_1_100_nmpc": (
            _ratio(compute, nmpc_compute),
            {
                "compute_per_second_us": compute,
                "nmpc": nmpc,
                "nmpc_compute_per_second_us": nmpc_compute,
            },
        ),
    }


def _voltage_target(
    measure: _Measure, tracker: str, lqrs: Sequence[str]
) -> dict[str, tuple[Any, dict]]:
    """Target 7: the median voltage variation against the smoothest LQR."""
    ours = measure.pooled(tracker, "voltage_tv_per_s")
    theirs = {b: measure.pooled(b, "voltage_tv_per_s") for b in lqrs}
    ratio = _ratio(ours, min(theirs.values()))
    return {"median_voltage_tv_at_most_lqr": (ratio, {"median": ours, "lqr_medians": theirs})}


def tracker_targets(
    result: BenchmarkResult,
    tracker: str = HEADLINE,
    *,
    nmpc: str = "nmpc",
    is_reverse: Callable[[Scenario], bool] = is_reverse_scenario,
) -> list[dict[str, Any]]:
    """The targets of the learned tracker, each with its measured value and whether it holds.

    Per scenario a controller's value is its mean over the scenario's runs; "best classical" is
    the smallest of the :data:`BASELINES` raced (Kanayama, LQR, pure pursuit and their
    position-selected variants); pooled values are over every run of the suite. In the order of
    :data:`TRACKER_TARGETS`:

    1. ``never_lost_where_classical_holds``: runs in which ``tracker`` diverged (more than
       :data:`RUNAWAY_DISTANCE` off at some time, or the state bound: stricter than ending
       that far off) while a classical baseline held the path on the same run (same plant,
       offset and noise); holds at 0.
    2. ``median_ratio_to_best_classical``: the median over scenarios of the position-RMSE ratio
       to the scenario's best classical baseline; holds at ≤ 0.85.
    3. ``late_window_at_or_below_best_classical``: the share of scenarios whose late-window RMSE
       is at or below the best classical baseline's; holds at ≥ 0.8.
    4. ``reverse_within_1.5x_best_baseline``: in every reverse scenario (``is_reverse``) the
       position-RMSE ratio to the best of every other controller raced (NMPC included); the
       measured value is the largest ratio; holds at ≤ 1.5.
    5. ``median_within_1.1x_nmpc``: the ratio of the pooled median position RMSE to ``nmpc``'s;
       holds at ≤ 1.1.
    6. ``compute_per_second_at_most_1_100_nmpc``: the ratio of the mean compute per second of
       control to ``nmpc``'s; holds at ≤ 0.01.
    7. ``median_voltage_tv_at_most_lqr``: the ratio of the pooled median voltage variation to the
       smallest of the LQRs raced (``lqr``, ``lqr_pos``); holds at ≤ 1.

    A target whose reference controllers (or reverse scenarios) were not raced has
    ``measured = None`` and ``holds = None``.

    Parameters
    ----------
    result : BenchmarkResult
    tracker : str
        Label of the learned tracker (default :data:`HEADLINE`).
    nmpc : str
        Label of the NMPC to compare with.
    is_reverse : callable
        Which scenarios drive in reverse (default :func:`is_reverse_scenario`).

    Returns
    -------
    list of dict
        One per target: ``key``, ``target`` (what it asks), ``threshold``, ``sense`` (``"<="``
        or ``">="``), ``measured``, ``holds`` and ``details``. Empty if ``tracker`` was not
        raced.
    """
    labels = list(result.controllers)
    if tracker not in labels:
        return []
    measure = _Measure(result)
    others = [label for label in labels if label != tracker]
    classical = [b for b in BASELINES if b in others]
    reverse = [s.name for s in result.suite if is_reverse(s)]
    lqrs = [b for b in ("lqr", "lqr_pos") if b in others]
    measured: dict[str, tuple[Any, dict]] = {}
    if classical:
        measured |= _classical_targets(measure, tracker, classical)
    if reverse and others:
        measured |= _reverse_target(measure, tracker, others, reverse)
    if nmpc in others:
        measured |= _nmpc_targets(measure, tracker, nmpc)
    if lqrs:
        measured |= _voltage_target(measure, tracker, lqrs)
    rows = []
    for key, text, threshold, sense in TRACKER_TARGETS:
        value, details = measured.get(key, (None, {}))
        if value is None:
            holds = None
        else:
            holds = bool(value <= threshold if sense == "<=" else value >= threshold)
        rows.append(
            {
                "key": key,
                "target": text,
                "threshold": threshold,
                "sense": sense,
                "measured": value,
                "holds": holds,
                "details": details,
            }
        )
    return rows


def _markdown_row(cells: Sequence[str]) -> str:
    """One row of a Markdown table: ``| a | b |``."""
    return "| " + " | ".join(cells) + " |"


def _markdown_head(header: Sequence[str]) -> list[str]:
    """A Markdown table's header row and the rule under it."""
    return [_markdown_row(header), "|" + "---|" * len(header)]


def _fmt(value: float | None, digits: int = 3) -> str:
    if value is None:
        return "–"
    return f"{value:.{digits}g}"


def leaderboard_markdown(board: Mapping[str, Any], metrics: Sequence[str] = METRICS) -> str:
    """The leaderboard as Markdown: one table per scenario, comparisons, targets.

    A ``●`` in a scenario's last column marks a controller on that scenario's Pareto front.
    """
    lines = ["# Benchmark leaderboard", ""]
    info = board["info"]
    lines.append(
        f"Voltage limit {info['voltage_limit']:g} V; mean ± 95 % t-interval half-width over "
        "the seeds of each scenario (smaller is better everywhere); diverged = share of runs "
        f"that exceeded the state bound or {info['runaway_distance']:g} m position error."
    )
    lines.append("")
    lines += _quick_note(board)
    for name, entry in board["scenarios"].items():
        sc = entry["scenario"]
        lines.append(
            f"## {name} ({sc['reference']['name']}, {sc['duration']:g} s, {sc['seeds']} seeds)"
        )
        lines.append("")
        front = entry.get("pareto_front")
        header = ["controller"]
        header += [f"{METRIC_LABELS.get(m, m)} [{board['units'][m]}]" for m in metrics]
        header += [] if front is None else ["Pareto"]
        lines += _markdown_head(header)
        for label, values in entry["metrics"].items():
            cells = [label]
            for m in metrics:
                v = values[m]
                half = v["half_width"]
                cells.append(_fmt(v["mean"]) + ("" if half is None else f" ± {_fmt(half, 2)}"))
            cells += [] if front is None else ["●" if label in front else ""]
            lines.append(_markdown_row(cells))
        lines.append("")
    lines += _pareto_markdown(board)
    if board["comparisons"]:
        head = board["headline"]
        lines.append(f"## Paired comparisons: {head} against each (position RMSE)")
        lines.append("")
        lines.append(
            "win rate = share of paired runs where "
            f"{head} has the smaller position RMSE; ratio = ratio of means; Wilcoxon signed-rank "
            "two-sided p-value."
        )
        lines.append("")
        names = list(board["scenarios"])
        header = ["against"] + names + ["pooled"]
        lines += _markdown_head(header)
        for other, comp in board["comparisons"].items():
            cells = [other]
            for name in names:
                row = comp["per_scenario"][name]
                p = row["wilcoxon"]["p_value"]
                cells.append(f"{row['win_rate']:.0%}, ×{row['mean_ratio']:.2f}, p {_fmt(p, 2)}")
            pooled = comp["pooled"]
            cells.append(
                f"{pooled['win_rate']:.0%} of {pooled['runs']}, "
                f"p {_fmt(pooled['wilcoxon']['p_value'], 2)}"
            )
            lines.append(_markdown_row(cells))
        lines.append("")
    lines += _metric_comparisons_markdown(board)
    if board["targets"]:
        head = board["headline"]
        lines += [f"## Headline targets of {head}", "", *_quick_note(board)]
        lines += _markdown_head(["target", "measured", "status"])
        for key, value in board["targets"].items():
            sentence, measured = target_sentence(key, value, head)
            lines.append(f"| {sentence} | {measured} | {target_status(value['holds'])} |")
        lines.append("")
    lines += _tracker_targets_markdown(board)
    return "\n".join(lines)


#: What a ``--quick`` run's leaderboard and report say of its targets.
QUICK_NOTE = (
    "NOTE: a --quick run (shorter runs, a quick-trained nn): a check that the benchmark "
    "runs, not held to the targets; only the full benchmark measures them."
)


def _quick_note(board: Mapping[str, Any]) -> list[str]:
    return [QUICK_NOTE, ""] if board["info"].get("quick") else []


def format_value(value: float | None) -> str:
    """A number for a table: three significant digits, no exponent, no negative zero.

    Values of magnitude 1000 and above are shown whole; values below 0.0005 (below the last
    digit a table shows) as ``0``; ``None`` as an en dash.

    Examples
    --------
    >>> [format_value(v) for v in (0.02482, 12.345, 19530.2, -0.0, -1e-12, 1.033e-12, None)]
    ['0.0248', '12.3', '19530', '0', '0', '0', '–']
    """
    if value is None:
        return "–"
    value = float(value)
    if not math.isfinite(value):
        return "∞" if value > 0 else ("−∞" if value < 0 else "–")
    if abs(value) < 5e-4:
        return "0"
    if abs(value) >= 1e3:
        return f"{value:.0f}"
    return f"{value:.3g}"


def target_sentence(key: str, value: Mapping[str, Any], headline: str) -> tuple[str, str]:
    """One of :func:`targets` in words: the target as a sentence and what it measured.

    Parameters
    ----------
    key : str
        The target's key in :func:`targets` (``"never_diverges"``, ...).
    value : mapping
        Its entry: the measured values and ``holds``.
    headline : str
        The controller the targets are about.

    Returns
    -------
    sentence, measured : str
        E.g. ``("nn_preview never diverges", "0 diverged runs")``; ratios are dimensionless.
    """
    if key == "never_diverges":
        return f"{headline} never diverges", f"{value['diverged_runs']} diverged runs"
    if key == "beats_fopid_every_scenario":
        worst = max(value["mean_position_rmse_ratio"].values())
        return (
            f"{headline} has a lower mean position RMSE than fopid in every scenario",
            f"largest ratio to fopid {format_value(worst)}",
        )
    if key == "voltage_tv_at_most_2x_fopid":
        return (
            f"{headline}'s mean voltage variation is at most twice fopid's",
            f"ratio {format_value(value['ratio'])}",
        )
    if key == "median_position_rmse_at_most_best_classical":
        best = min(value["classical_medians"], key=value["classical_medians"].__getitem__)
        return (
            f"{headline}'s median position RMSE is at most the best classical baseline's",
            f"ratio to {best}'s {format_value(value['ratio_to_best'])}",
        )
    if key == "within_1.5x_of_nmpc_at_1_100_compute":
        return (
            f"{headline}'s median position RMSE is within 1.5 times NMPC's, at 1/100 of its "
            "compute per step",
            f"RMSE ratio {format_value(value['median_ratio'])}, compute ratio "
            f"{format_value(value['compute_ratio'])}",
        )
    return key.replace("_", " "), ""


def target_status(holds: bool | None) -> str:
    """``holds``, ``MISSED`` or ``not measured`` (its reference controllers were not raced)."""
    return "not measured" if holds is None else ("holds" if holds else "MISSED")


def _pareto_markdown(board: Mapping[str, Any]) -> list[str]:
    front = board.get("pareto_front")
    if not front:
        return []
    statistics = ", ".join(f"{stat} {m}" for m, stat in front["pooled_statistics"].items())
    return [
        "## Pareto front",
        "",
        f"Non-dominated on ({', '.join(METRIC_LABELS.get(m, m) for m in front['objectives'])}), "
        "smaller is better on each: per "
        f"scenario on the means (● above); over every run on the {statistics}: "
        f"**{', '.join(front['pooled'])}**.",
        "",
    ]


def _metric_comparisons_markdown(board: Mapping[str, Any]) -> list[str]:
    comparisons = board.get("metric_comparisons")
    if not comparisons:
        return []
    head = board["headline"]
    metrics = list(comparisons)
    lines = [
        f"## Paired comparisons on the other metrics: {head} against each (every run)",
        "",
        f"win rate = share of paired runs where {head} has the smaller value; Wilcoxon "
        "signed-rank two-sided p-value.",
        "",
    ]
    header = ["against", *(METRIC_LABELS.get(m, m) for m in metrics)]
    lines += _markdown_head(header)
    for other in comparisons[metrics[0]]:
        cells = [other]
        for m in metrics:
            pooled = comparisons[m][other]["pooled"]
            cells.append(f"{pooled['win_rate']:.0%}, p {_fmt(pooled['wilcoxon']['p_value'], 2)}")
        lines.append(_markdown_row(cells))
    lines.append("")
    return lines


def _tracker_targets_markdown(board: Mapping[str, Any]) -> list[str]:
    rows = board.get("tracker_targets")
    if not rows:
        return []
    lines = [
        f"## Targets of the learned tracker ({board['headline']})",
        "",
        *_markdown_head(["target", "measured", "threshold", "status"]),
    ]
    sense = {"<=": "≤", ">=": "≥"}
    for row in rows:
        threshold = f"{sense[row['sense']]} {format_value(row['threshold'])}"
        cells = [row["target"], format_value(row["measured"]), threshold]
        lines.append(_markdown_row([*cells, target_status(row["holds"])]))
    lines.append("")
    return lines


def paper_imitator_table(
    seed: int = 0, quick: bool = False, progress: bool = False
) -> dict[str, Any]:
    """The paper's imitator (``nn``) trained as ``agvtrack reproduce`` trains it, as a table.

    Teacher data from the FOPID on the paper's circle and the two networks by ``trainlm``
    (:func:`agvtrack.experiments.paper.train_network`), with the experiment's defaults or its
    ``--quick`` preset, behind progress bars if ``progress``. The networks are carried inline
    (``MLP.to_dict``).
    """
    from agvtrack.control.fopid import FOPIDController
    from agvtrack.experiments.dataset import record_teacher
    from agvtrack.experiments.paper import ExperimentConfig, train_networks
    from agvtrack.vehicle import Vehicle

    config = ExperimentConfig.load(quick=quick, seed=seed)
    teacher = FOPIDController.default(config.topology)
    data = record_teacher(teacher, Vehicle(), **config.teacher_options(), progress=progress)
    trained = train_networks(data, config, progress=progress).networks
    nets = {loop: trained[loop].net for loop in ("heading", "speed")}
    return {
        "name": "nn",
        "orientation": nets["heading"].to_dict(include_record=False),
        "velocity": nets["speed"].to_dict(include_record=False),
        "features": config.features,
        "topology": config.topology,
    }
