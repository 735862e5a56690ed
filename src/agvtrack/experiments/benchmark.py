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
reproduced.

The position-aware classical baselines race twice: with their gains tuned on the training cost
and, as ``kanayama_pos``, ``lqr_pos`` and ``pure_pursuit_pos`` (:data:`POSITION_SELECTED`),
after the tracker's own selection of position weights on the held-out suite
(:func:`agvtrack.experiments.tune_baselines.select_position_gains`); the best classical
baseline of the targets is taken over both.

Metrics per run (:data:`METRICS`): position, cross-track, heading and speed RMSE (time-weighted,
:func:`agvtrack.metrics.rmse`), final position error, control energy ``∫(E_R² + E_L²) dt``,
voltage total variation per second, share of control samples with a motor at the limit,
controller compute per control step and member [µs], and *diverged*: the simulator's state bound
was exceeded or the position error exceeded :data:`RUNAWAY_DISTANCE`.
"""

from __future__ import annotations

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
from agvtrack.vehicle import VehicleParams

__all__ = [
    "BASELINES",
    "DEFAULT_CONTROLLERS",
    "PATH_AWARE",
    "POSITION_SELECTED",
    "HEADLINE",
    "METRICS",
    "RUNAWAY_DISTANCE",
    "BenchmarkResult",
    "BenchmarkTask",
    "leaderboard",
    "leaderboard_markdown",
    "make_tasks",
    "paper_imitator_table",
    "run_benchmark",
    "run_task",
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
    "nn",
    "nn_tracker",
)
#: Labels of the position-selected baselines (the tuned gains given the tracker's teacher
#: selection on the held-out suite, ``agvtrack/data/position_gains.json``) and the controller
#: each is.
POSITION_SELECTED: dict[str, str] = {
    "kanayama_pos": "kanayama",
    "lqr_pos": "lqr",
    "pure_pursuit_pos": "pure_pursuit",
}
#: Controllers given the scenario's reference itself (the true path ahead: pure pursuit's
#: look-ahead, NMPC's horizon) unless their table names one; the others see only the
#: observation's reference sample. Keyed by the table's ``name``, not its label
#: (``pure_pursuit_pos`` is path-aware too).
PATH_AWARE: tuple[str, ...] = ("pure_pursuit", "nmpc", "nn_preview")
#: Classical position-aware baselines of the targets ("at or below the best classical"), the
#: position-selected ones included.
BASELINES: tuple[str, ...] = ("kanayama", "lqr", "pure_pursuit", *POSITION_SELECTED)
#: The controller the headline comparisons are about.
HEADLINE = "nn_tracker"
#: A run whose position error exceeds this [m] counts as diverged (ran away).
RUNAWAY_DISTANCE = 2.0
#: Metrics of every run, smaller is better for all of them.
METRICS: tuple[str, ...] = (
    "position_rmse",
    "cross_track_rmse",
    "heading_rmse",
    "speed_rmse",
    "position_final",
    "control_energy",
    "voltage_tv_per_s",
    "saturated_share",
    "compute_us",
    "diverged",
)
UNITS = {
    "position_rmse": "m",
    "cross_track_rmse": "m",
    "heading_rmse": "rad",
    "speed_rmse": "m/s",
    "position_final": "m",
    "control_energy": "V²·s",
    "voltage_tv_per_s": "V/s",
    "saturated_share": "1",
    "compute_us": "µs",
    "diverged": "1",
}
#: Metrics compared bit for bit between schedules (compute time is measured, not reproduced).
REPRODUCIBLE = tuple(m for m in METRICS if m != "compute_us")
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
        controller = StepTimer(
            build_controller(task.table, task.voltage_limit, task.scenario.build_reference())
        )
        result = simulate_runs(
            controller, task.scenario, draws, voltage_limit=task.voltage_limit, dt=task.dt
        )
    t = result.t
    duration = t[-1] - t[0]
    summary = result.metrics()
    position = result.position_error
    u = result.voltages
    at_limit = np.any(np.abs(u[:, :-1]) >= task.voltage_limit * (1 - 1e-9), axis=-1)
    members = len(draws)
    diverged = result.diverged | (np.max(position, axis=1) > RUNAWAY_DISTANCE)
    return {
        "position_rmse": summary["position_rmse"],
        "cross_track_rmse": summary["cross_track_rmse"],
        "heading_rmse": summary["heading_rmse"],
        "speed_rmse": summary["speed_rmse"],
        "position_final": summary["position_final"],
        "control_energy": summary["control_energy"],
        "voltage_tv_per_s": summary["smoothness"] / duration,
        "saturated_share": np.mean(at_limit, axis=1),
        "compute_us": np.full(
            members, 1e6 * controller.seconds / max(controller.calls, 1) / members
        ),
        "diverged": diverged.astype(float),
        "series_t": t[::SERIES_STRIDE],
        "series_position_error": position[:, ::SERIES_STRIDE],
        "series_xy": result.state[:, ::SERIES_STRIDE, :2],
        "reference_xy": np.stack((result.reference.x, result.reference.y), -1)[::SERIES_STRIDE],
    }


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
def leaderboard(result: BenchmarkResult, headline: str = HEADLINE) -> dict[str, Any]:
    """Means with 95 % intervals, paired win rates, Wilcoxon tests and the targets, as JSON."""
    from agvtrack.stats import mean_ci, paired_win_rate, wilcoxon_signed_rank

    labels = list(result.controllers)
    scenarios: dict[str, Any] = {}
    for sc in result.suite:
        per = result.metrics[sc.name]
        scenarios[sc.name] = {
            "scenario": sc.to_dict(),
            "metrics": {label: {m: mean_ci(per[label][m]) for m in METRICS} for label in labels},
        }
    comparisons: dict[str, Any] = {}
    if headline in labels:
        for other in labels:
            if other == headline:
                continue
            rows = {}
            pooled_a, pooled_b = [], []
            for sc in result.suite:
                a = result.metrics[sc.name][headline]["position_rmse"]
                b = result.metrics[sc.name][other]["position_rmse"]
                pooled_a.append(a)
                pooled_b.append(b)
                rows[sc.name] = {
                    "win_rate": paired_win_rate(a, b),
                    "mean_ratio": float(np.mean(a) / np.mean(b)),
                    "wilcoxon": wilcoxon_signed_rank(a, b),
                }
            a, b = np.concatenate(pooled_a), np.concatenate(pooled_b)
            comparisons[other] = {
                "metric": "position_rmse",
                "per_scenario": rows,
                "pooled": {
                    "runs": int(a.size),
                    "win_rate": paired_win_rate(a, b),
                    "wilcoxon": wilcoxon_signed_rank(a, b),
                },
            }
    return {
        "controllers": result.controllers,
        "headline": headline,
        "units": UNITS,
        "scenarios": scenarios,
        "comparisons": comparisons,
        "targets": targets(result, headline),
        "info": result.info,
    }


def _pooled(result: BenchmarkResult, label: str, metric: str) -> np.ndarray:
    return np.concatenate([result.metrics[s.name][label][metric] for s in result.suite])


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


def _fmt(value: float | None, digits: int = 3) -> str:
    if value is None:
        return "–"
    return f"{value:.{digits}g}"


def leaderboard_markdown(board: Mapping[str, Any], metrics: Sequence[str] = METRICS) -> str:
    """The leaderboard as Markdown: one table per scenario, comparisons, targets."""
    lines = ["# Benchmark leaderboard", ""]
    info = board["info"]
    lines.append(
        f"Voltage limit {info['voltage_limit']:g} V; mean ± 95 % t-interval half-width over "
        "the seeds of each scenario (smaller is better everywhere); diverged = share of runs "
        f"that exceeded the state bound or {info['runaway_distance']:g} m position error."
    )
    lines.append("")
    for name, entry in board["scenarios"].items():
        sc = entry["scenario"]
        lines.append(
            f"## {name} ({sc['reference']['name']}, {sc['duration']:g} s, {sc['seeds']} seeds)"
        )
        lines.append("")
        header = ["controller"] + [f"{m} [{board['units'][m]}]" for m in metrics]
        lines.append("| " + " | ".join(header) + " |")
        lines.append("|" + "---|" * len(header))
        for label, values in entry["metrics"].items():
            cells = [label]
            for m in metrics:
                v = values[m]
                half = v["half_width"]
                cells.append(_fmt(v["mean"]) + ("" if half is None else f" ± {_fmt(half, 2)}"))
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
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
        lines.append("| " + " | ".join(header) + " |")
        lines.append("|" + "---|" * len(header))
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
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    if board["targets"]:
        lines.append("## Targets")
        lines.append("")
        for key, value in board["targets"].items():
            details = {k: v for k, v in value.items() if k != "holds"}
            status = "holds" if value["holds"] else "MISSED"
            lines.append(f"- **{key}**: {status} — {_describe(details)}")
        lines.append("")
    return "\n".join(lines)


def _describe(details: Mapping[str, Any]) -> str:
    parts = []
    for key, value in details.items():
        if isinstance(value, dict):
            inner = ", ".join(f"{k} {_fmt(v)}" for k, v in value.items())
            parts.append(f"{key}: {inner}")
        elif isinstance(value, float):
            parts.append(f"{key} {_fmt(value)}")
        else:
            parts.append(f"{key} {value}")
    return "; ".join(parts)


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
