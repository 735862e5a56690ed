"""``agvtrack benchmark``: race the trackers on the evaluation suite; leaderboard and report."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Annotated, Any

from agvtrack.cli.app import app, command_line, friendly_errors, log_line, stdout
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

    A label is a controller name, a position-selected baseline (``lqr_pos``, …) or a
    twist-output variant (``kanayama_twist``, …).

    Raises
    ------
    ConfigError
        For an empty, repeated or unknown name.
    """
    from agvtrack.control import CONTROLLER_NAMES
    from agvtrack.experiments.benchmark import (
        DEFAULT_CONTROLLERS,
        POSITION_SELECTED,
        TWIST_OUTPUT,
    )

    if text is None:
        return list(DEFAULT_CONTROLLERS)
    names = [part.strip() for part in text.split(",")]
    if any(not n for n in names) or len(set(names)) != len(names):
        raise ConfigError("--controllers", text, "comma-separated distinct controller names")
    allowed = [n for n in CONTROLLER_NAMES if n != "open_loop"] + list(POSITION_SELECTED)
    allowed += list(TWIST_OUTPUT)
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
    from agvtrack._validate import integer
    from agvtrack.app.benchmark import BenchmarkSettings, run_benchmark_pipeline

    integer("--seed", seed, minimum=0)
    if tune_baselines and select_position_gains:
        raise ConfigError("--select-position-gains", True, "not together with --tune-baselines")
    if tune_baselines:
        _tune_baselines(out, controllers, seed, force, scheduler)
        return
    if select_position_gains:
        _select_position_gains(out, controllers, baseline_gains, force)
        return
    settings = BenchmarkSettings(
        names=parse_controller_list(controllers),
        names_given=controllers is not None,
        quick=quick,
        seeds=seeds,
        duration=duration,
        chunk_size=chunk_size,
        tracker_weights=tracker_weights,
        seed=seed,
        untuned=untuned,
        baseline_gains=baseline_gains,
        position_gains=position_gains,
        scheduler=scheduler,
        command=command_line(),
    )
    wall = run_benchmark_pipeline(
        settings, out, force=force, open_client=_client_opener(scheduler), log=log_line
    )
    stdout.print(
        f"leaderboard: {out}/leaderboard.md, report: {out}/report.html ({wall:.0f} s)",
        highlight=False,
    )


def _client_opener(scheduler: str | None) -> Callable[[ExitStack], Any] | None:
    """Opens the ``--scheduler`` client within a stack, or ``None`` for in-process runs."""
    if scheduler is None:
        return None
    from agvtrack.cli.robustness import open_client

    return lambda stack: open_client(scheduler, stack)[0]


def _tune_baselines(
    out: Path, controllers: str | None, seed: int, force: bool, scheduler: str | None
) -> None:
    """``--tune-baselines``: tune on the training suite, write ``OUT/baseline_gains.json``.

    Without ``--controllers`` the five classical baselines; ``nmpc`` only when named (one
    evaluation of the training batch is 5400 IPOPT solves: give it ``--scheduler``).
    """
    from agvtrack.app.benchmark import tune_baseline_gains_file
    from agvtrack.experiments.tune_baselines import ALL_TUNABLE_BASELINES, TUNABLE_BASELINES

    if controllers is None:
        names = list(TUNABLE_BASELINES)
    else:
        names = parse_controller_list(controllers)
        for name in names:
            if name not in ALL_TUNABLE_BASELINES:
                raise ConfigError(
                    "--controllers", name, f"baselines among {list(ALL_TUNABLE_BASELINES)}"
                )
    wall = tune_baseline_gains_file(
        names,
        out,
        seed=seed,
        command=command_line(),
        force=force,
        open_client=_client_opener(scheduler),
        log=log_line,
    )
    stdout.print(f"tuned gains: {out}/baseline_gains.json ({wall:.0f} s)", highlight=False)


def _select_position_gains(
    out: Path, controllers: str | None, baseline_gains: Path | None, force: bool
) -> None:
    """``--select-position-gains``: write ``OUT/position_gains.json``.

    The tracker's teacher selection on the held-out suite, given to kanayama, lqr and
    pure_pursuit (or those named in ``--controllers``), from the shipped tuned gains or
    ``--baseline-gains``.
    """
    from agvtrack.app.benchmark import select_position_gains_file
    from agvtrack.experiments.tune_baselines import POSITION_BASELINES, POSITION_GAINS

    names = list(POSITION_BASELINES) if controllers is None else parse_controller_list(controllers)
    for name in names:
        if name not in POSITION_GAINS:
            raise ConfigError("--controllers", name, f"baselines among {list(POSITION_GAINS)}")
    wall = select_position_gains_file(
        names,
        out,
        baseline_gains=baseline_gains,
        command=command_line(),
        force=force,
        log=log_line,
    )
    stdout.print(
        f"position-selected gains: {out}/position_gains.json ({wall:.0f} s)", highlight=False
    )
