"""Tuning the benchmark's baselines on the training suite, with the tracker's closed-loop cost.

Fairness (the benchmark races controllers whose gains were chosen by the same rules): every
baseline is tuned on the same batch of training runs the tracker's closed-loop stage uses
(:data:`~agvtrack.experiments.suites.TRAINING_SUITE`, the first ``seeds`` seeds of every
reference, runs cut to ``duration`` seconds), scored by the same cost, ``0.5 ‖r‖²`` with the
stage-2 residuals of :func:`~agvtrack.experiments.tracker.closed_loop_residuals` (along/cross
track, heading, speed, voltage increments and the part of ``|E|`` near the limit, all at the
full control rate, a mean over runs and samples) without the tracker's weight anchor, and with
the same **budget** for every baseline: ``popsize × (generations + 1)`` candidate gain sets, each
scored on the whole batch (one *evaluation* = one closed-loop simulation of every batch run).

The search is :func:`agvtrack.tuning.differential_evolution` over ``log10`` of every positive
gain (within ÷``spread`` … ×``spread`` of the shipped default, inside the controller's own
``TUNABLE`` bounds where it has them) and over the FOPID's orders linearly; the shipped default
is one member of the initial population, and selection is elitist, so the tuned cost is never
above the default's on the training batch. A candidate with a diverged or non-finite run
costs ``+inf``. The evaluation suite is never simulated here.

LQR and NMPC are simulated one candidate at a time (their gains are not per-member arrays);
with a dask ``client`` those candidates run on the cluster's workers, one task
(:class:`CandidateTask`) per candidate and scenario, with the same costs bit for bit. NMPC's
weights are tuned like LQR's: ``q_position``, ``q_heading``, ``q_speed`` and
``terminal_weight``, with the increment weight ``r_increment`` held (scaling every weight
alike leaves the NLP's minimiser unchanged).

:func:`tune_baselines` returns the gains with their provenance; the file
``agvtrack/data/baseline_gains.json`` is its output (``agvtrack benchmark --tune-baselines``),
and :func:`baseline_tables` turns it into the controller tables the benchmark races.

**The tracker's selection, given to the baselines** (:func:`select_position_gains`,
``agvtrack benchmark --select-position-gains``): the shipped tracker's teacher was chosen on the
held-out suite by median position RMSE among the tuned LQR with its position weights, or its
position and heading weights, × 3, 10, 30, 100. Every position-aware classical baseline
(Kanayama, LQR, pure pursuit; :data:`POSITION_GAINS` says which gains) gets the same nine
candidates built on its tuned table, clipped to the controller's ``TUNABLE`` bounds, scored by
the same :func:`~agvtrack.experiments.tracker.holdout_scores` and chosen by the same rule
(:func:`choose_position_candidate`). NMPC is left out: one held-out evaluation is 22 400 IPOPT
solves per candidate. ``agvtrack/data/position_gains.json`` is that command's output and
:func:`position_selected_tables` gives the benchmark's ``kanayama_pos``, ``lqr_pos`` and
``pure_pursuit_pos`` rows.
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from agvtrack.errors import ConfigError
from agvtrack.experiments.benchmark import build_controller as _controller
from agvtrack.experiments.suites import (
    TRAINING_STREAM,
    TRAINING_SUITE,
    Scenario,
    draw_run,
    simulate_runs,
)
from agvtrack.io import utc_timestamp

__all__ = [
    "ALL_TUNABLE_BASELINES",
    "BASELINE_GAINS_KIND",
    "POSITION_BASELINES",
    "POSITION_FACTORS",
    "POSITION_GAINS",
    "POSITION_GAINS_KIND",
    "POSITION_TIE",
    "TUNABLE_BASELINES",
    "BaselineTuningSettings",
    "CandidateTask",
    "Parameter",
    "baseline_parameters",
    "baseline_tables",
    "candidate_residuals",
    "choose_position_candidate",
    "load_baseline_gains",
    "load_position_gains",
    "position_candidates",
    "position_selected_tables",
    "select_position_gains",
    "training_batch_cost",
    "tune_baseline",
    "tune_baselines",
]

BASELINE_GAINS_KIND = "baseline_gains"
#: Baselines tuned by default, in this order. ``nmpc`` is tuned on its own (``names=["nmpc"]``,
#: best with a dask ``client``): one evaluation of the training batch solves 5400 NLPs (IPOPT
#: every 50 ms, 18 runs of 15 s), 20 s to minutes of CPU, so its budget takes an hour or more.
TUNABLE_BASELINES: tuple[str, ...] = ("pid", "fopid", "kanayama", "lqr", "pure_pursuit")
#: Every baseline :func:`tune_baseline` can tune.
ALL_TUNABLE_BASELINES: tuple[str, ...] = (*TUNABLE_BASELINES, "nmpc")


@dataclass(frozen=True)
class Parameter:
    """One tuned quantity: where it sits in the controller table and its search interval.

    ``path`` is the key path in the table (``("heading", "kp")`` for a PID loop gain);
    ``log`` searches ``log10`` of the value in ``[low, high]``.
    """

    path: tuple[str, ...]
    default: float
    low: float
    high: float
    log: bool = True

    @property
    def label(self) -> str:
        return ".".join(self.path)

    def to_search(self, value: float) -> float:
        return float(np.log10(value)) if self.log else float(value)

    def from_search(self, x: np.ndarray) -> np.ndarray:
        return 10.0**x if self.log else np.asarray(x, dtype=float)

    def bounds(self) -> tuple[float, float]:
        return self.to_search(self.low), self.to_search(self.high)


@dataclass(frozen=True)
class BaselineTuningSettings:
    """Batch, cost and budget of :func:`tune_baselines` (the defaults ship the gains file).

    The batch is the tracker's stage-2 batch (3 seeds per training reference, 15 s runs).
    """

    seed: int = 0
    seeds: int = 3
    duration: float = 15.0
    voltage_limit: float = 24.0
    popsize: int = 10
    generations: int = 9
    spread: float = 10.0
    training_suite: tuple[Scenario, ...] = TRAINING_SUITE

    @property
    def budget(self) -> int:
        """Candidate gain sets scored on the whole training batch, per baseline."""
        return self.popsize * (self.generations + 1)

    def check(self) -> None:
        """Raise :class:`ConfigError` naming the first invalid field."""
        for name, minimum in (("seeds", 1), ("popsize", 4), ("generations", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ConfigError(f"tune_baselines.{name}", value, f"an integer >= {minimum}")
        for name, low in (("duration", 0.0), ("voltage_limit", 0.0), ("spread", 1.0)):
            value = getattr(self, name)
            number = isinstance(value, int | float) and not isinstance(value, bool)
            if not (number and np.isfinite(value) and value > low):
                raise ConfigError(f"tune_baselines.{name}", value, f"a finite number > {low:g}")
        if not self.training_suite or any(s.stream != TRAINING_STREAM for s in self.training_suite):
            raise ConfigError(
                "tune_baselines.training_suite", "a foreign scenario", "training scenarios only"
            )

    def batch(self) -> tuple[tuple[Scenario, list[Any]], ...]:
        """The scenarios (cut to ``duration``) and the run draws of the batch."""
        out = []
        for sc in self.training_suite:
            cut = replace(sc, duration=min(sc.duration, self.duration))
            out.append((cut, [draw_run(cut, i) for i in range(min(self.seeds, sc.seeds))]))
        return tuple(out)

    def to_dict(self) -> dict[str, Any]:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "training_suite"}
        out["training_suite"] = [s.name for s in self.training_suite]
        out["budget"] = self.budget
        return out


def baseline_parameters(name: str, spread: float = 10.0) -> list[Parameter]:
    """The tuned parameters of baseline ``name`` with their defaults and search intervals."""
    if name in ("pid", "fopid"):
        from agvtrack.control.fopid import DEFAULT_FOPID_GAINS
        from agvtrack.control.pid import DEFAULT_GAINS

        gains = (DEFAULT_GAINS if name == "pid" else DEFAULT_FOPID_GAINS)["paper"]
        out = []
        for loop in ("heading", "speed"):
            g = gains[loop].to_dict()
            for key in ("kp", "ki", "kd"):
                out.append(Parameter((loop, key), g[key], g[key] / spread, g[key] * spread))
            if name == "fopid":
                for key in ("lam", "mu"):
                    out.append(Parameter((loop, key), g[key], 0.5, 1.5, log=False))
        return out
    if name == "kanayama":
        defaults = {"kx": 1.0, "ky": 16.0, "ktheta": 8.0, "k4": 5.0}
        return [Parameter((k,), v, v / spread, v * spread) for k, v in defaults.items()]
    if name in ("lqr", "pure_pursuit", "nmpc"):
        from agvtrack.control.lqr import LQRController
        from agvtrack.control.mpc import NMPCController
        from agvtrack.control.pure_pursuit import PurePursuitController

        cls = {"lqr": LQRController, "pure_pursuit": PurePursuitController}.get(
            name, NMPCController
        )
        out = []
        for key, value in cls.DEFAULTS.items():
            if key in ("r_voltage", "r_increment"):
                continue  # scaling every weight alike changes nothing: the input weight stays
            low, high, _ = cls.TUNABLE[key]
            lo = max(value / spread, low) if low > 0 else value / spread
            out.append(Parameter((key,), value, lo, min(value * spread, high)))
        return out
    raise ConfigError("baseline", name, f"one of {list(ALL_TUNABLE_BASELINES)}")


def _table(name: str, parameters: Sequence[Parameter], values: Sequence[Any]) -> dict[str, Any]:
    table: dict[str, Any] = {"name": name}
    for p, v in zip(parameters, values, strict=True):
        node = table
        for key in p.path[:-1]:
            node = node.setdefault(key, {})
        node[p.path[-1]] = v
    return table


#: Controllers whose gains may be arrays with one value per batch member (the whole population
#: is then one simulation per scenario); the others are simulated one candidate at a time.
_PER_MEMBER = ("pid", "fopid", "kanayama", "pure_pursuit")


def _member_gains(table: dict[str, Any]) -> dict[str, Any]:
    """PID/FOPID loop tables with array gains as gains objects (their dict form takes scalars)."""
    if table["name"] not in ("pid", "fopid"):
        return table
    from agvtrack.control.fopid import DEFAULT_FOPID_GAINS
    from agvtrack.control.pid import DEFAULT_GAINS

    defaults = (DEFAULT_GAINS if table["name"] == "pid" else DEFAULT_FOPID_GAINS)["paper"]
    out = dict(table)
    for loop in ("heading", "speed"):
        base = defaults[loop]
        out[loop] = type(base)(**{**base.to_dict(), **table.get(loop, {})})
    return out


@dataclass(frozen=True)
class CandidateTask:
    """One candidate gain set of a baseline on one scenario's runs (plain data, picklable).

    The unit of work of :func:`training_batch_cost` for the baselines simulated one candidate
    at a time (LQR, NMPC): in-process or on a dask worker, the same arithmetic.
    """

    table: dict[str, Any]
    scenario: Scenario
    draws: tuple[Any, ...]
    voltage_limit: float
    runs: int


def candidate_residuals(task: CandidateTask) -> tuple[np.ndarray, bool]:
    """Stage-2 residuals of one candidate on one scenario's runs, and whether a run diverged."""
    from threadpoolctl import threadpool_limits

    from agvtrack.experiments.tracker import closed_loop_residuals

    with threadpool_limits(limits=1):
        controller = _controller(task.table, task.voltage_limit, task.scenario.build_reference())
        result = simulate_runs(
            controller, task.scenario, list(task.draws), voltage_limit=task.voltage_limit
        )
        r = closed_loop_residuals(result, task.voltage_limit, task.runs).ravel()
    return r, bool(result.diverged.any())


def _map(function: Callable[[Any], Any], tasks: Sequence[Any], client: Any) -> list[Any]:
    """``[function(t) for t in tasks]``, on ``client``'s workers if one is given (same order)."""
    if client is None:
        return [function(t) for t in tasks]
    futures = client.map(function, list(tasks), pure=False)
    return client.gather(futures)


def training_batch_cost(
    name: str,
    parameters: Sequence[Parameter],
    values: np.ndarray,
    settings: BaselineTuningSettings,
    client: Any = None,
) -> np.ndarray:
    """Stage-2 cost ``0.5 ‖r‖²`` on the training batch of every candidate row of ``values``.

    ``values`` has shape ``(P, len(parameters))`` (gains, not search coordinates). A candidate
    with a diverged or non-finite run costs ``+inf``. With a dask ``client`` the candidates of
    the baselines simulated one at a time (:class:`CandidateTask`: LQR, NMPC) run on its
    workers, one task per candidate and scenario; the sums are taken in the same order, so the
    costs are bit-identical to the in-process ones.
    """
    from agvtrack.experiments.tracker import closed_loop_residuals

    values = np.atleast_2d(np.asarray(values, dtype=float))
    count = values.shape[0]
    batch = settings.batch()
    runs = sum(len(d) for _, d in batch)
    total = np.zeros(count)
    bad = np.zeros(count, dtype=bool)
    if name not in _PER_MEMBER:
        tables = [_table(name, parameters, [float(v) for v in row]) for row in values]
        tasks = [
            CandidateTask(table, sc, tuple(draws), settings.voltage_limit, runs)
            for sc, draws in batch
            for table in tables
        ]
        outputs = _map(candidate_residuals, tasks, client)
    for k, (sc, draws) in enumerate(batch):
        if name in _PER_MEMBER:
            reference = sc.build_reference()
            columns = [np.repeat(values[:, j], len(draws)) for j in range(values.shape[1])]
            controller = _controller(
                _member_gains(_table(name, parameters, columns)), settings.voltage_limit, reference
            )
            result = simulate_runs(
                controller, sc, draws, voltage_limit=settings.voltage_limit, repeat=count
            )
            r = closed_loop_residuals(result, settings.voltage_limit, runs)
            diverged = result.diverged.reshape(count, -1).any(axis=1)
            r = r.reshape(count, -1)
        else:
            chunk = outputs[k * count : (k + 1) * count]
            r = np.stack([residuals for residuals, _ in chunk])
            diverged = np.array([flag for _, flag in chunk])
        with np.errstate(over="ignore", invalid="ignore"):
            total += 0.5 * np.sum(r * r, axis=1)
        bad |= diverged | ~np.all(np.isfinite(r), axis=1)
    return np.where(bad | ~np.isfinite(total), np.inf, total)


def tune_baseline(
    name: str,
    settings: BaselineTuningSettings | None = None,
    *,
    log: Callable[[str], None] | None = None,
    client: Any = None,
    record: Callable[[np.ndarray, np.ndarray], None] | None = None,
) -> dict[str, Any]:
    """Tune one baseline (see the module docstring); the entry of the gains file.

    Parameters
    ----------
    name : str
        A baseline of :data:`TUNABLE_BASELINES` or ``"nmpc"``.
    settings : BaselineTuningSettings, optional
        Batch, cost and budget (the shipped file's by default).
    log : callable, optional
        Called with one line per generation.
    client : dask.distributed.Client, optional
        Score the candidates on its workers (see :func:`training_batch_cost`); the result is
        the same as in-process.
    record : callable, optional
        Called after every scored population with the candidates' gains ``(P, d)`` and their
        costs ``(P,)`` (a log of the search that survives an interrupted run).
    """
    from threadpoolctl import threadpool_limits

    from agvtrack.tuning import differential_evolution

    settings = BaselineTuningSettings() if settings is None else settings
    settings.check()
    parameters = baseline_parameters(name, settings.spread)
    say = log or (lambda message: None)
    evaluations = {"count": 0}

    def cost(x: np.ndarray) -> np.ndarray:
        values = np.column_stack([p.from_search(x[:, j]) for j, p in enumerate(parameters)])
        evaluations["count"] += values.shape[0]
        costs = training_batch_cost(name, parameters, values, settings, client)
        if record is not None:
            record(values, costs)
        return costs

    bounds = np.array([p.bounds() for p in parameters])
    start = _time.perf_counter()
    with threadpool_limits(limits=1):
        default_x = np.array([p.to_search(p.default) for p in parameters])
        search = differential_evolution(
            cost,
            bounds,
            popsize=settings.popsize,
            generations=settings.generations,
            seed=settings.seed,
            initial=default_x[None, :],
            progress=lambda g, best: say(f"{name}: generation {g}, best cost {best:.5g}"),
        )
        default_cost = float(cost(default_x[None, :])[0])
    evaluations["count"] -= 1  # the default's re-evaluation is bookkeeping, not search budget
    gains = [float(p.from_search(np.array(v))) for p, v in zip(parameters, search.x, strict=True)]
    table = _table(name, parameters, gains)
    say(f"{name}: cost {default_cost:.5g} (default) → {search.cost:.5g} (tuned)")
    return {
        "table": table,
        "cost": search.cost,
        "default_cost": default_cost,
        "evaluations": evaluations["count"],
        "history": search.history,
        "parameters": [
            {
                "name": p.label,
                "default": p.default,
                "low": p.low,
                "high": p.high,
                "scale": "log10" if p.log else "linear",
            }
            for p in parameters
        ],
        "seconds": _time.perf_counter() - start,
    }


def tune_baselines(
    names: Sequence[str] = TUNABLE_BASELINES,
    settings: BaselineTuningSettings | None = None,
    *,
    command: str = "",
    log: Callable[[str], None] | None = None,
    client: Any = None,
) -> dict[str, Any]:
    """Tune every baseline in ``names``; the content of ``baseline_gains.json``.

    ``client`` (a dask client) scores the candidates on its workers, see :func:`tune_baseline`.
    """
    settings = BaselineTuningSettings() if settings is None else settings
    settings.check()
    names = list(names)
    for name in names:
        baseline_parameters(name)  # unknown names fail before any simulation
    from agvtrack.experiments.tracker import LIMIT_SHARE, RESIDUAL_SCALES

    return {
        "provenance": {
            "command": command,
            "seed": settings.seed,
            "date": utc_timestamp(),
            "settings": settings.to_dict(),
            "cost": "0.5·‖r‖², r = stage-2 residuals of agvtrack.experiments.tracker "
            "(closed_loop_residuals), no anchor term; +inf for a diverged run",
            "residual_scales": RESIDUAL_SCALES,
            "limit_share": LIMIT_SHARE,
            "search": "agvtrack.tuning.differential_evolution on log10 gains (FOPID orders "
            "linear), the default gains one member of the initial population",
        },
        "baselines": {
            name: tune_baseline(name, settings, log=log, client=client) for name in names
        },
    }


def _load_data(path: str | Path | None, shipped: str, kind: str) -> dict[str, Any]:
    from agvtrack.io import read_json

    if path is None:
        with resources.as_file(resources.files("agvtrack.data") / shipped) as p:
            return read_json(p, kind=kind)
    return read_json(path, kind=kind)


def load_baseline_gains(path: str | Path | None = None) -> dict[str, Any]:
    """The tuned gains file (default: the shipped ``agvtrack/data/baseline_gains.json``)."""
    return _load_data(path, "baseline_gains.json", BASELINE_GAINS_KIND)


def baseline_tables(gains: Mapping[str, Any] | None = None) -> dict[str, dict[str, Any]]:
    """Controller tables of the tuned baselines, by name (default: the shipped file)."""
    gains = load_baseline_gains() if gains is None else gains
    return {name: dict(entry["table"]) for name, entry in gains["baselines"].items()}


# --------------------------------------------------------------------------------------------
# the tracker's selection, given to the baselines: position gains scaled, chosen on held-out runs
# --------------------------------------------------------------------------------------------
POSITION_GAINS_KIND = "position_gains"
#: Factors of the position (and heading) gains tried, as in the tracker's teacher search.
POSITION_FACTORS: tuple[float, ...] = (3.0, 10.0, 30.0, 100.0)
#: Relative tie of held-out medians (the tracker's teacher choice: a median within 1 % of the
#: smallest, then the smallest mean).
POSITION_TIE = 0.01
#: Baselines given :func:`select_position_gains` by default (NMPC is not: one held-out
#: evaluation of it is 22 400 IPOPT solves per candidate).
POSITION_BASELINES: tuple[str, ...] = ("kanayama", "lqr", "pure_pursuit")
#: Per baseline, ``(position gains, heading gains)``, each ``(name, power)``: a factor ``f``
#: multiplies the gain by ``f ** power``. LQR as the tracker's teacher search; Kanayama's
#: along/cross-track gains ``kx, ky`` and heading gain ``ktheta``; pure pursuit's along-track
#: gain ``k_along`` and cross-track stiffness ``1/lookahead`` (a shorter look-ahead turns
#: harder onto the path), with the yaw-rate loop ``k_yaw_rate`` as its heading gain (the law
#: has no heading-error gain of its own; the yaw-rate loop tracks the curvature command that
#: carries the heading correction).
POSITION_GAINS: dict[str, tuple[tuple[tuple[str, int], ...], tuple[tuple[str, int], ...]]] = {
    "kanayama": ((("kx", 1), ("ky", 1)), (("ktheta", 1),)),
    "lqr": ((("q_along", 1), ("q_cross", 1)), (("q_heading", 1),)),
    "pure_pursuit": ((("k_along", 1), ("lookahead", -1)), (("k_yaw_rate", 1),)),
    "nmpc": ((("q_position", 1),), (("q_heading", 1),)),
}


def _tunable_bounds(name: str) -> dict[str, tuple[float, float, str]]:
    from agvtrack.control import make_controller
    from agvtrack.vehicle import VehicleParams

    return dict(getattr(type(make_controller({"name": name}, VehicleParams())), "TUNABLE", {}))


def position_candidates(
    table: Mapping[str, Any], factors: Sequence[float] = POSITION_FACTORS
) -> dict[str, dict[str, Any]]:
    """The tuned table, its position gains × each factor, its position and heading gains × each.

    Every scaled gain is clipped to the controller's ``TUNABLE`` bounds (Kanayama has none: its
    gains need only be > 0). Returns, per label (``"tuned"``, ``"position x3"``, …,
    ``"position+heading x100"``), ``{"table", "group", "factor", "clipped"}``; ``clipped`` maps a
    clipped gain to ``[unclipped, bound]``.

    Raises
    ------
    ConfigError
        For a baseline without position gains (:data:`POSITION_GAINS`) or a factor that is not
        finite and > 0.
    """
    name = table.get("name")
    if name not in POSITION_GAINS:
        raise ConfigError("select_position_gains.baseline", name, f"one of {list(POSITION_GAINS)}")
    for f in factors:
        if not (
            isinstance(f, int | float) and not isinstance(f, bool) and np.isfinite(f) and f > 0
        ):
            raise ConfigError("select_position_gains.factors", f, "finite factors > 0")
    bounds = _tunable_bounds(name)
    position, heading = POSITION_GAINS[name]
    out: dict[str, dict[str, Any]] = {
        "tuned": {"table": dict(table), "group": "tuned", "factor": 1.0, "clipped": {}}
    }
    for group, gains in (("position", position), ("position+heading", position + heading)):
        for f in factors:
            scaled, clipped = dict(table), {}
            for key, power in gains:
                value = float(table[key]) * float(f) ** power
                low, high, _ = bounds.get(key, (0.0, np.inf, ""))
                kept = float(np.clip(value, low, high))
                if kept != value:
                    clipped[key] = [value, kept]
                scaled[key] = kept
            out[f"{group} x{f:g}"] = {
                "table": scaled,
                "group": group,
                "factor": float(f),
                "clipped": clipped,
            }
    return out


def choose_position_candidate(
    scores: Mapping[str, Mapping[str, float]], tie: float = POSITION_TIE
) -> str:
    """The label chosen from :func:`~agvtrack.experiments.tracker.holdout_scores` output.

    Candidates with a diverged run are out. Among the rest, those whose median position RMSE is
    within ``tie`` (relative) of the smallest are tied, and the tie goes to the smallest mean
    position RMSE, then the smallest voltage variation (``tie = 0``: the argmin of the median).

    Raises
    ------
    ConfigError
        If every candidate diverged.
    """
    ok = {k: s for k, s in scores.items() if s["diverged"] == 0}
    if not ok:
        raise ConfigError("select_position_gains", "every candidate diverged", "one that did not")
    best = min(s["median_position_rmse"] for s in ok.values())
    tied = [k for k, s in ok.items() if s["median_position_rmse"] <= best * (1.0 + tie)]
    return min(
        tied,
        key=lambda k: (
            ok[k]["mean_position_rmse"],
            ok[k]["mean_voltage_tv_per_s"],
            ok[k]["median_position_rmse"],
        ),
    )


def select_position_gains(
    names: Sequence[str] = POSITION_BASELINES,
    gains: Mapping[str, Any] | None = None,
    *,
    suite: Sequence[Scenario] | None = None,
    factors: Sequence[float] = POSITION_FACTORS,
    tie: float = POSITION_TIE,
    command: str = "",
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Give each baseline the tracker's teacher selection; the content of ``position_gains.json``.

    For every baseline in ``names``, the candidates of :func:`position_candidates` built on its
    tuned table (``gains``, default the shipped file) are raced on the held-out suite by
    :func:`~agvtrack.experiments.tracker.holdout_scores` (``suite``, default
    :data:`~agvtrack.experiments.suites.HOLDOUT_SUITE`) and one is chosen by
    :func:`choose_position_candidate`. Identical candidates (after clipping) are simulated once.
    """
    from agvtrack.experiments.suites import HOLDOUT_SUITE
    from agvtrack.experiments.tracker import holdout_scores

    names = list(names)
    for name in names:
        if name not in POSITION_GAINS:
            raise ConfigError(
                "select_position_gains.baseline", name, f"one of {list(POSITION_GAINS)}"
            )
    if not (isinstance(tie, int | float) and np.isfinite(tie) and tie >= 0):
        raise ConfigError("select_position_gains.tie", tie, "a finite number >= 0")
    suite = HOLDOUT_SUITE if suite is None else tuple(suite)
    tables = baseline_tables(gains)
    candidates = {name: position_candidates(tables[name], factors) for name in names}
    say = log or (lambda message: None)
    out: dict[str, Any] = {}
    for name in names:
        start = _time.perf_counter()
        unique: dict[str, dict[str, Any]] = {}
        alias: dict[str, str] = {}
        for label, entry in candidates[name].items():
            key = next((k for k, t in unique.items() if t == entry["table"]), label)
            unique.setdefault(key, entry["table"])
            alias[label] = key
        scored = holdout_scores(unique, suite)
        scores = {label: scored[alias[label]] for label in candidates[name]}
        chosen = choose_position_candidate(scores, tie)
        seconds = _time.perf_counter() - start
        say(
            f"{name}: {chosen} (held-out median {scores[chosen]['median_position_rmse']:.5g} m, "
            f"tuned {scores['tuned']['median_position_rmse']:.5g} m; {seconds:.0f} s)"
        )
        out[name] = {
            "table": candidates[name][chosen]["table"],
            "chosen": chosen,
            "group": candidates[name][chosen]["group"],
            "factor": candidates[name][chosen]["factor"],
            "candidates": {
                label: {
                    **entry,
                    "scores": scores[label],
                    "same_as": None if alias[label] == label else alias[label],
                }
                for label, entry in candidates[name].items()
            },
            "simulated": len(unique),
            "seconds": seconds,
        }
    return {
        "provenance": {
            "command": command,
            "date": utc_timestamp(),
            "suite": [s.name for s in suite],
            "runs": int(sum(s.seeds for s in suite)),
            "factors": [float(f) for f in factors],
            "tie": tie,
            "start": "the tuned tables of agvtrack/data/baseline_gains.json"
            if gains is None
            else "the tuned tables given",
            "gains": {name: [[k for k, _ in g] for g in POSITION_GAINS[name]] for name in names},
            "selection": "agvtrack.experiments.tracker.holdout_scores; diverged runs "
            "disqualify; the smallest median position RMSE, medians within `tie` of it tied, "
            "the tie to the smallest mean position RMSE, then the smallest voltage TV",
        },
        "baselines": out,
    }


def load_position_gains(path: str | Path | None = None) -> dict[str, Any]:
    """The position-selected gains (default: the shipped ``agvtrack/data/position_gains.json``)."""
    return _load_data(path, "position_gains.json", POSITION_GAINS_KIND)


def position_selected_tables(gains: Mapping[str, Any] | None = None) -> dict[str, dict[str, Any]]:
    """Controller tables of the position-selected baselines, by benchmark label (``lqr_pos``)."""
    gains = load_position_gains() if gains is None else gains
    return {f"{name}_pos": dict(entry["table"]) for name, entry in gains["baselines"].items()}
