"""``agvtrack benchmark``: race the trackers on the evaluation suite; leaderboard and report."""

from __future__ import annotations

import platform
import sys
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Annotated

from agvtrack._validate import integer
from agvtrack.cli.app import app, console, friendly_errors, stdout
from agvtrack.cli.options import (
    Force,
    OutFolder,
    Scheduler,
    count_option,
    duration_option,
    option,
    quick_option,
    seed_option,
)
from agvtrack.errors import ConfigError

__all__ = ["benchmark_command", "parse_controller_list"]


def parse_controller_list(text: str | None) -> list[str]:
    """Controller labels from ``--controllers a,b,c`` (default: the benchmark's list).

    A label is a controller name or a position-selected baseline (``lqr_pos``, …).

    Raises
    ------
    ConfigError
        For an empty, repeated or unknown name.
    """
    from agvtrack.control import CONTROLLER_NAMES
    from agvtrack.experiments.benchmark import DEFAULT_CONTROLLERS, POSITION_SELECTED

    if text is None:
        return list(DEFAULT_CONTROLLERS)
    names = [part.strip() for part in text.split(",")]
    if any(not n for n in names) or len(set(names)) != len(names):
        raise ConfigError("--controllers", text, "comma-separated distinct controller names")
    allowed = [n for n in CONTROLLER_NAMES if n != "open_loop"] + list(POSITION_SELECTED)
    for name in names:
        if name not in allowed:
            raise ConfigError("--controllers", name, f"names among {allowed}")
    return names


@app.command("benchmark")
@friendly_errors
def benchmark_command(
    out: OutFolder = Path("runs/benchmark"),
    quick: Annotated[bool, quick_option("20 s runs instead of 40 s, a quick-trained nn")] = False,
    controllers: Annotated[
        str | None, option("Comma-separated controllers (default: every one but open_loop).")
    ] = None,
    seeds: Annotated[
        int | None, count_option("Seeds per stochastic scenario (default 10).", 1, 100_000)
    ] = None,
    duration: Annotated[float | None, duration_option("caps every run; for smoke tests")] = None,
    chunk_size: Annotated[
        int | None, count_option("Seeds per task, a multiple of 5 (default 5).", 1, 100_000)
    ] = 5,
    scheduler: Scheduler = None,
    tracker_weights: Annotated[
        Path | None, option("nn_tracker weights file (default: the shipped ones).")
    ] = None,
    seed: Annotated[int, seed_option("the paper imitator's training")] = 0,
    untuned: Annotated[
        bool, option("Race the baselines' shipped defaults, not the tuned gains.")
    ] = False,
    baseline_gains: Annotated[
        Path | None, option("Tuned baseline gains file (default: the shipped one).")
    ] = None,
    position_gains: Annotated[
        Path | None,
        option("Position-selected gains file for the *_pos rows (default: the shipped one)."),
    ] = None,
    tune_baselines: Annotated[
        bool,
        option(
            "Only tune the baselines on the training suite and write "
            "OUT/baseline_gains.json (the shipped file's command); nmpc only when "
            "named in --controllers, best with --scheduler."
        ),
    ] = False,
    select_position_gains: Annotated[
        bool,
        option(
            "Only give kanayama, lqr and pure_pursuit the tracker's teacher selection (tuned "
            "gains, position or position and heading gains x3/10/30/100, chosen on the "
            "held-out suite) and write OUT/position_gains.json (the shipped file's command)."
        ),
    ] = False,
    force: Force = False,
) -> None:
    """Run every controller on every evaluation run; write leaderboard.json/.md and report.html."""
    integer("--seed", seed, minimum=0)
    if tune_baselines and select_position_gains:
        raise ConfigError("--select-position-gains", True, "not together with --tune-baselines")
    if tune_baselines:
        _tune_baselines(out, controllers, seed, force, scheduler)
        return
    if select_position_gains:
        _select_position_gains(out, controllers, baseline_gains, force)
        return
    from dataclasses import replace

    from agvtrack.cli.robustness import open_client
    from agvtrack.experiments import benchmark as bench
    from agvtrack.experiments.suites import EVALUATION_SUITE, quick_suite
    from agvtrack.io import RunFolder, atomic_write_text, write_json
    from agvtrack.progress import progress_bar

    names = parse_controller_list(controllers)
    if seeds is not None and (seeds < 2):
        raise ConfigError("--seeds", seeds, "an integer >= 2")
    if chunk_size is not None and (chunk_size < 1 or chunk_size % 5):
        raise ConfigError("--chunk-size", chunk_size, "a positive multiple of 5 seeds")
    if tracker_weights is not None and not tracker_weights.is_file():
        raise ConfigError("--tracker-weights", str(tracker_weights), "an existing weights file")
    suite = EVALUATION_SUITE
    if quick:
        suite = quick_suite(EVALUATION_SUITE, duration=20.0, count=len(EVALUATION_SUITE))
    if seeds is not None:
        suite = tuple(replace(s, seeds=seeds) if s.stochastic else s for s in suite)
    if duration is not None:
        if not (duration > 0 and duration < 1e4):
            raise ConfigError("--duration", duration, "a number of seconds in (0, 1e4)")
        suite = tuple(replace(s, duration=min(s.duration, duration)) for s in suite)
    command = "agvtrack " + " ".join(sys.argv[1:])
    if baseline_gains is not None and not baseline_gains.is_file():
        raise ConfigError("--baseline-gains", str(baseline_gains), "an existing gains file")
    if untuned and baseline_gains is not None:
        raise ConfigError("--untuned", True, "not together with --baseline-gains")
    if untuned and position_gains is not None:
        raise ConfigError("--untuned", True, "not together with --position-gains")
    if position_gains is not None and not position_gains.is_file():
        raise ConfigError("--position-gains", str(position_gains), "an existing gains file")
    selected = [name for name in names if name in bench.POSITION_SELECTED]
    if untuned and selected:
        if controllers is not None:
            raise ConfigError("--untuned", True, f"not together with {selected[0]}")
        names, selected = [name for name in names if name not in selected], []
    tables: dict[str, dict] = {name: {"name": name} for name in names}
    if not untuned:
        from agvtrack.experiments.tune_baselines import (
            baseline_tables,
            load_baseline_gains,
            load_position_gains,
            position_selected_tables,
        )

        tuned = baseline_tables(load_baseline_gains(baseline_gains))
        tables |= {name: tuned[name] for name in names if name in tuned}
        if selected:
            positioned = position_selected_tables(load_position_gains(position_gains))
            for name in selected:
                if name not in positioned:
                    raise ConfigError("--position-gains", name, f"a file with {selected}")
                tables[name] = positioned[name]
    if "nn_tracker" in tables and tracker_weights is not None:
        tables["nn_tracker"]["path"] = str(tracker_weights.resolve())
    start = time.perf_counter()
    # Enter the run folder before the work: an unusable --out is found at once, and a failed
    # or interrupted run leaves OUT.failed.
    with RunFolder(out, force=force, command="benchmark") as folder, ExitStack() as stack:
        client = None
        if scheduler is not None:
            client, _ = open_client(scheduler, stack)
        if "nn" in tables:
            console.print("training the paper's imitator (nn) as reproduce does", highlight=False)
            tables["nn"] = bench.paper_imitator_table(seed, quick=quick)
        bar = stack.enter_context(progress_bar(transient=True))
        total = sum(len(range(0, sc.seeds, chunk_size or sc.seeds)) for sc in suite) * len(tables)
        task = bar.add_task("benchmark tasks", total=total)

        def progress(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        result = bench.run_benchmark(
            tables, suite, chunk_size=chunk_size, client=client, progress=progress
        )
        wall = time.perf_counter() - start
        board = bench.leaderboard(result)
        board["info"] |= {
            "command": command,
            "quick": quick,
            "scheduler": scheduler or "in-process",
            "baseline_gains": "untuned defaults"
            if untuned
            else str(baseline_gains or "shipped agvtrack/data/baseline_gains.json"),
            "position_gains": str(position_gains or "shipped agvtrack/data/position_gains.json")
            if selected
            else None,
            "total_wall_time": wall,
            "machine": f"{platform.system()} {platform.machine()}, "
            f"python {platform.python_version()}",
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        }
        write_json(folder / "leaderboard.json", board, kind="benchmark_leaderboard")
        atomic_write_text(folder / "leaderboard.md", bench.leaderboard_markdown(board) + "\n")
        from agvtrack.report.benchmark import write_benchmark_report

        write_benchmark_report(folder, result, board)
    stdout.print(
        f"leaderboard: {out}/leaderboard.md, report: {out}/report.html ({wall:.0f} s)",
        highlight=False,
    )


def _tune_baselines(
    out: Path, controllers: str | None, seed: int, force: bool, scheduler: str | None
) -> None:
    """``--tune-baselines``: tune on the training suite, write ``OUT/baseline_gains.json``.

    Without ``--controllers`` the five classical baselines; ``nmpc`` only when named (one
    evaluation of the training batch is 5400 IPOPT solves: give it ``--scheduler``).
    """
    from agvtrack.cli.robustness import open_client
    from agvtrack.experiments.tune_baselines import (
        ALL_TUNABLE_BASELINES,
        BASELINE_GAINS_KIND,
        TUNABLE_BASELINES,
        BaselineTuningSettings,
        tune_baselines,
    )
    from agvtrack.io import RunFolder, write_json

    if controllers is None:
        names = list(TUNABLE_BASELINES)
    else:
        names = parse_controller_list(controllers)
        for name in names:
            if name not in ALL_TUNABLE_BASELINES:
                raise ConfigError(
                    "--controllers", name, f"baselines among {list(ALL_TUNABLE_BASELINES)}"
                )
    settings = BaselineTuningSettings(seed=seed)
    settings.check()
    command = "agvtrack " + " ".join(sys.argv[1:])
    start = time.perf_counter()
    with (
        RunFolder(out, force=force, command="benchmark --tune-baselines") as folder,
        ExitStack() as stack,
    ):
        client = open_client(scheduler, stack)[0] if scheduler is not None else None
        gains = tune_baselines(
            names,
            settings,
            command=command,
            log=lambda line: console.print(line, highlight=False),
            client=client,
        )
        gains["provenance"]["machine"] = (
            f"{platform.system()} {platform.machine()}, python {platform.python_version()}"
        )
        write_json(folder / "baseline_gains.json", gains, kind=BASELINE_GAINS_KIND)
    wall = time.perf_counter() - start
    stdout.print(f"tuned gains: {out}/baseline_gains.json ({wall:.0f} s)", highlight=False)


def _select_position_gains(
    out: Path, controllers: str | None, baseline_gains: Path | None, force: bool
) -> None:
    """``--select-position-gains``: write ``OUT/position_gains.json``.

    The tracker's teacher selection on the held-out suite, given to kanayama, lqr and
    pure_pursuit (or those named in ``--controllers``), from the shipped tuned gains or
    ``--baseline-gains``.
    """
    from agvtrack.experiments.tune_baselines import (
        POSITION_BASELINES,
        POSITION_GAINS_KIND,
        load_baseline_gains,
        select_position_gains,
    )
    from agvtrack.io import RunFolder, write_json

    names = list(POSITION_BASELINES) if controllers is None else parse_controller_list(controllers)
    for name in names:
        if name not in POSITION_BASELINES:
            raise ConfigError("--controllers", name, f"baselines among {list(POSITION_BASELINES)}")
    if baseline_gains is not None and not baseline_gains.is_file():
        raise ConfigError("--baseline-gains", str(baseline_gains), "an existing gains file")
    gains = load_baseline_gains(baseline_gains)
    command = "agvtrack " + " ".join(sys.argv[1:])
    start = time.perf_counter()
    with RunFolder(out, force=force, command="benchmark --select-position-gains") as folder:
        selected = select_position_gains(
            names,
            gains,
            command=command,
            log=lambda line: console.print(line, highlight=False),
        )
        selected["provenance"]["start"] = (
            str(baseline_gains) if baseline_gains else "shipped agvtrack/data/baseline_gains.json"
        )
        selected["provenance"]["machine"] = (
            f"{platform.system()} {platform.machine()}, python {platform.python_version()}"
        )
        selected["provenance"]["wall_time"] = time.perf_counter() - start
        write_json(folder / "position_gains.json", selected, kind=POSITION_GAINS_KIND)
    wall = time.perf_counter() - start
    stdout.print(
        f"position-selected gains: {out}/position_gains.json ({wall:.0f} s)", highlight=False
    )
