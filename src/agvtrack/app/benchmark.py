"""``agvtrack benchmark`` as a pipeline: settings, controller tables, the race, its outputs.

The application layer: it drives :mod:`agvtrack.experiments.benchmark` (the race and the
leaderboard) and :mod:`agvtrack.report.benchmark` (the figures and ``report.html``), so neither
of those needs the other. The command line (:mod:`agvtrack.cli.benchmark`) parses the options
into a :class:`BenchmarkSettings`, calls :func:`run_benchmark_pipeline` (or one of the two
gains-file pipelines) and prints where the files went.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from agvtrack.app._provenance import machine, utc_minute
from agvtrack.errors import ConfigError

__all__ = [
    "BenchmarkSettings",
    "benchmark_suite",
    "controller_tables",
    "run_benchmark_pipeline",
    "select_position_gains_file",
    "tune_baseline_gains_file",
]

#: Opens a dask client whose lifetime is the given stack (``None``: run in-process).
ClientOpener = Callable[[ExitStack], Any]
#: Receives one line of progress text.
Log = Callable[[str], None]

_SHIPPED_BASELINE_GAINS = "shipped agvtrack/data/baseline_gains.json"
_SHIPPED_POSITION_GAINS = "shipped agvtrack/data/position_gains.json"


@dataclass(frozen=True)
class BenchmarkSettings:
    """One ``agvtrack benchmark`` race, as the command line gives it.

    Attributes
    ----------
    names : sequence of str
        Controller labels, registry names or position-selected baselines (``lqr_pos``, ...).
    names_given : bool
        Whether the labels were asked for (``--controllers``) rather than the default list.
    quick : bool
        20 s runs instead of 40 s and a quick-trained ``nn``.
    seeds : int or None
        Seeds per stochastic scenario (``None``: the suite's).
    duration : float or None
        Cap on every run [s].
    chunk_size : int or None
        Seeds per task, a multiple of 5 (``None``: one task per scenario).
    tracker_weights : Path or None
        ``nn_tracker`` weights file (``None``: the shipped ones).
    seed : int
        Seed of the paper imitator's training.
    untuned : bool
        Race the baselines' shipped defaults, not the tuned gains.
    baseline_gains, position_gains : Path or None
        Tuned and position-selected gains files (``None``: the shipped ones).
    scheduler : str or None
        The ``--scheduler`` text, recorded in the leaderboard (``None``: in-process).
    command : str
        The command line, recorded in the leaderboard.
    """

    names: Sequence[str]
    names_given: bool = False
    quick: bool = False
    seeds: int | None = None
    duration: float | None = None
    chunk_size: int | None = 5
    tracker_weights: Path | None = None
    seed: int = 0
    untuned: bool = False
    baseline_gains: Path | None = None
    position_gains: Path | None = None
    scheduler: str | None = None
    command: str = "agvtrack benchmark"

    def check_race(self) -> None:
        """Refuse bad seeds, chunk size or tracker weights (before the suite is built).

        Raises
        ------
        ConfigError
            Naming the option.
        """
        if self.seeds is not None and (self.seeds < 2):
            raise ConfigError("--seeds", self.seeds, "an integer >= 2")
        if self.chunk_size is not None and (self.chunk_size < 1 or self.chunk_size % 5):
            raise ConfigError("--chunk-size", self.chunk_size, "a positive multiple of 5 seeds")
        if self.tracker_weights is not None and not self.tracker_weights.is_file():
            raise ConfigError(
                "--tracker-weights", str(self.tracker_weights), "an existing weights file"
            )

    def check_gains(self) -> None:
        """Refuse missing gains files and ``untuned`` with a gains file.

        Raises
        ------
        ConfigError
            Naming the option.
        """
        if self.baseline_gains is not None and not self.baseline_gains.is_file():
            raise ConfigError(
                "--baseline-gains", str(self.baseline_gains), "an existing gains file"
            )
        if self.untuned and self.baseline_gains is not None:
            raise ConfigError("--untuned", True, "not together with --baseline-gains")
        if self.untuned and self.position_gains is not None:
            raise ConfigError("--untuned", True, "not together with --position-gains")
        if self.position_gains is not None and not self.position_gains.is_file():
            raise ConfigError(
                "--position-gains", str(self.position_gains), "an existing gains file"
            )


def benchmark_suite(settings: BenchmarkSettings) -> tuple[Any, ...]:
    """The evaluation suite with the settings' quick runs, seed count and duration cap.

    Raises
    ------
    ConfigError
        For a duration outside (0, 1e4) s.
    """
    from agvtrack.experiments.suites import EVALUATION_SUITE, quick_suite

    suite = EVALUATION_SUITE
    if settings.quick:
        suite = quick_suite(EVALUATION_SUITE, duration=20.0, count=len(EVALUATION_SUITE))
    if settings.seeds is not None:
        suite = tuple(replace(s, seeds=settings.seeds) if s.stochastic else s for s in suite)
    if settings.duration is not None:
        cap = settings.duration
        if not (cap > 0 and cap < 1e4):
            raise ConfigError("--duration", cap, "a number of seconds in (0, 1e4)")
        suite = tuple(replace(s, duration=min(s.duration, cap)) for s in suite)
    return suite


def controller_tables(settings: BenchmarkSettings) -> tuple[dict[str, dict], list[str]]:
    """The controller table of every label, and the position-selected labels among them.

    Tuned gains from the baseline gains file unless ``untuned`` (which drops the
    position-selected labels of the default list), position-selected gains for the ``*_pos``
    labels, the tracker weights file for ``nn_tracker``; a ``*_twist`` label is its controller's
    table with ``output = "twist"``.

    Raises
    ------
    ConfigError
        For ``untuned`` with asked-for position-selected labels, or a position gains file
        without a label.
    """
    from agvtrack.experiments.benchmark import POSITION_SELECTED, TWIST_OUTPUT

    names = list(settings.names)
    selected = [name for name in names if name in POSITION_SELECTED]
    if settings.untuned and selected:
        if settings.names_given:
            raise ConfigError("--untuned", True, f"not together with {selected[0]}")
        names, selected = [name for name in names if name not in selected], []
    twisted = {name: TWIST_OUTPUT[name] for name in names if name in TWIST_OUTPUT}
    tables: dict[str, dict] = {name: {"name": TWIST_OUTPUT.get(name, name)} for name in names}
    if not settings.untuned:
        from agvtrack.experiments.tune_baselines import (
            baseline_tables,
            load_baseline_gains,
            load_position_gains,
            position_selected_tables,
        )

        tuned = baseline_tables(load_baseline_gains(settings.baseline_gains))
        tables |= {name: tuned[name] for name in names if name in tuned}
        tables |= {name: dict(tuned[base]) for name, base in twisted.items() if base in tuned}
        if selected:
            positioned = position_selected_tables(load_position_gains(settings.position_gains))
            for name in selected:
                if name not in positioned:
                    raise ConfigError("--position-gains", name, f"a file with {selected}")
                tables[name] = positioned[name]
    for name in twisted:
        tables[name]["output"] = "twist"
    if "nn_tracker" in tables and settings.tracker_weights is not None:
        tables["nn_tracker"]["path"] = str(settings.tracker_weights.resolve())
    return tables, selected


def _race_info(settings: BenchmarkSettings, selected: Sequence[str], wall: float) -> dict:
    """What the leaderboard records about the run besides the results."""
    if settings.untuned:
        baseline_gains = "untuned defaults"
    else:
        baseline_gains = str(settings.baseline_gains or _SHIPPED_BASELINE_GAINS)
    position_gains = str(settings.position_gains or _SHIPPED_POSITION_GAINS) if selected else None
    return {
        "command": settings.command,
        "quick": settings.quick,
        "scheduler": settings.scheduler or "in-process",
        "baseline_gains": baseline_gains,
        "position_gains": position_gains,
        "total_wall_time": wall,
        "machine": machine(),
        "date": utc_minute(),
    }


def _race(
    tables: dict[str, dict], suite: tuple[Any, ...], settings: BenchmarkSettings, client: Any
) -> Any:
    """Run every table on every scenario behind a transient progress bar."""
    from agvtrack.experiments.benchmark import run_benchmark
    from agvtrack.progress import progress_bar

    chunk_size = settings.chunk_size
    with progress_bar(transient=True) as bar:
        tasks_per_table = sum(len(range(0, sc.seeds, chunk_size or sc.seeds)) for sc in suite)
        task = bar.add_task("benchmark tasks", total=tasks_per_table * len(tables))

        def progress(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        return run_benchmark(tables, suite, chunk_size=chunk_size, client=client, progress=progress)


def run_benchmark_pipeline(
    settings: BenchmarkSettings,
    out: Path,
    *,
    force: bool = False,
    open_client: ClientOpener | None = None,
    log: Log = print,
) -> float:
    """Race the controllers; write ``leaderboard.json``, ``leaderboard.md`` and ``report.html``.

    Parameters
    ----------
    settings : BenchmarkSettings
    out : Path
        The run folder (a failed or interrupted run leaves ``OUT.failed``).
    force : bool
        Replace an existing run folder.
    open_client : callable, optional
        Opens the dask client for the race within the given stack (``None``: in-process).
    log : callable
        Receives the progress lines.

    Returns
    -------
    float
        The wall time of the whole benchmark [s].

    Raises
    ------
    ConfigError
        Naming the option, before any work.
    """
    from agvtrack.experiments import benchmark as bench
    from agvtrack.io import RunFolder, atomic_write_text, write_json
    from agvtrack.report.benchmark import write_benchmark_report

    settings.check_race()
    suite = benchmark_suite(settings)
    settings.check_gains()
    tables, selected = controller_tables(settings)
    start = time.perf_counter()
    # Enter the run folder before the work: an unusable --out is found at once, and a failed
    # or interrupted run leaves OUT.failed.
    with RunFolder(out, force=force, command="benchmark") as folder, ExitStack() as stack:
        client = open_client(stack) if open_client is not None else None
        if "nn" in tables:
            log("training the paper's imitator (nn) as reproduce does")
            tables["nn"] = bench.paper_imitator_table(
                settings.seed, quick=settings.quick, progress=True
            )
        result = _race(tables, suite, settings, client)
        wall = time.perf_counter() - start
        board = bench.leaderboard(result)
        board["info"] |= _race_info(settings, selected, wall)
        write_json(folder / "leaderboard.json", board, kind="benchmark_leaderboard")
        atomic_write_text(folder / "leaderboard.md", bench.leaderboard_markdown(board) + "\n")
        write_benchmark_report(folder, result, board)
    return wall


def tune_baseline_gains_file(
    names: Sequence[str],
    out: Path,
    *,
    seed: int = 0,
    command: str,
    force: bool = False,
    open_client: ClientOpener | None = None,
    log: Log = print,
) -> float:
    """Tune the baselines on the training suite; write ``OUT/baseline_gains.json``.

    Parameters
    ----------
    names : sequence of str
        Tunable baselines (:data:`agvtrack.experiments.tune_baselines.ALL_TUNABLE_BASELINES`).
    out : Path
        The run folder.
    seed : int
        Seed of the tuning.
    command : str
        The command line, recorded in the file's provenance.
    force, open_client, log
        As for :func:`run_benchmark_pipeline`.

    Returns
    -------
    float
        The wall time [s].
    """
    from agvtrack.experiments.tune_baselines import (
        BASELINE_GAINS_KIND,
        BaselineTuningSettings,
        tune_baselines,
    )
    from agvtrack.io import RunFolder, write_json
    from agvtrack.progress import stage

    tuning = BaselineTuningSettings(seed=seed)
    tuning.check()
    start = time.perf_counter()
    with (
        RunFolder(out, force=force, command="benchmark --tune-baselines") as folder,
        ExitStack() as stack,
    ):
        client = open_client(stack) if open_client is not None else None
        with stage(f"tuning the baselines' gains ({', '.join(names)})"):
            gains = tune_baselines(list(names), tuning, command=command, log=log, client=client)
        gains["provenance"]["machine"] = machine()
        write_json(folder / "baseline_gains.json", gains, kind=BASELINE_GAINS_KIND)
    return time.perf_counter() - start


def select_position_gains_file(
    names: Sequence[str],
    out: Path,
    *,
    baseline_gains: Path | None = None,
    command: str,
    force: bool = False,
    log: Log = print,
) -> float:
    """The tracker's teacher selection for the baselines; write ``OUT/position_gains.json``.

    Parameters
    ----------
    names : sequence of str
        Baselines among :data:`agvtrack.experiments.tune_baselines.POSITION_BASELINES`.
    out : Path
        The run folder.
    baseline_gains : Path or None
        The tuned gains to start from (``None``: the shipped file).
    command : str
        The command line, recorded in the file's provenance.
    force, log
        As for :func:`run_benchmark_pipeline`.

    Returns
    -------
    float
        The wall time [s].

    Raises
    ------
    ConfigError
        For a missing gains file.
    """
    from agvtrack.experiments.tune_baselines import (
        POSITION_GAINS_KIND,
        load_baseline_gains,
        select_position_gains,
    )
    from agvtrack.io import RunFolder, write_json
    from agvtrack.progress import stage

    if baseline_gains is not None and not baseline_gains.is_file():
        raise ConfigError("--baseline-gains", str(baseline_gains), "an existing gains file")
    gains = load_baseline_gains(baseline_gains)
    start = time.perf_counter()
    with RunFolder(out, force=force, command="benchmark --select-position-gains") as folder:
        with stage(f"selecting the position gains ({', '.join(names)})"):
            selected = select_position_gains(list(names), gains, command=command, log=log)
        provenance = selected["provenance"]
        provenance["start"] = str(baseline_gains) if baseline_gains else _SHIPPED_BASELINE_GAINS
        provenance["machine"] = machine()
        provenance["wall_time"] = time.perf_counter() - start
        write_json(folder / "position_gains.json", selected, kind=POSITION_GAINS_KIND)
    return time.perf_counter() - start
