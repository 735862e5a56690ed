"""``agvtrack train-tracker``: retrain the neural tracker (imitation, then closed-loop LM).

The run folder receives ``nn_tracker.json`` (the weights), ``training.json`` (settings and what
each stage did) and the training figures of
:func:`agvtrack.report.run_folders.save_tracker_training_figures`: stage 1's four, as
``agvtrack train`` writes them, and stage 2's costs per iteration.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from agvtrack.cli.app import app, command_line, friendly_errors, log_line, stdout
from agvtrack.cli.options import (
    Force,
    config_option,
    count_option,
    option,
    quick_option,
    seed_option,
)

if TYPE_CHECKING:
    from agvtrack.experiments.tracker import TrackerTrainingSettings

__all__ = ["MAX_CLOSED_LOOP_ITERATIONS", "tracker_settings", "train_tracker_command"]

#: Largest --closed-loop-iterations (each is a batch of closed-loop runs and an LM step).
MAX_CLOSED_LOOP_ITERATIONS = 100_000


def parse_gain_factors(items: list[str], option: str = "--teacher-gain") -> dict[str, float]:
    """``["q_along=30", "q_cross=30"]`` → ``{"q_along": 30.0, "q_cross": 30.0}``.

    ``option`` names the command-line option in the error for a malformed item.
    """
    from agvtrack.errors import ConfigError

    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            factor = float(value)
        except ValueError:
            factor = float("nan")
        if not sep or not name.strip() or not math.isfinite(factor):
            raise ConfigError(option, item, "NAME=VALUE with a finite number")
        out[name.strip()] = factor
    return out


@app.command("train-tracker")
@friendly_errors
def train_tracker_command(
    out: Annotated[
        Path,
        typer.Option(help="Output folder (nn_tracker.json, training.json, training figures)."),
    ] = Path("runs/tracker"),
    config: Annotated[
        Path | None,
        config_option(
            "settings: a \\[tracker] table of any TrackerTrainingSettings field, e.g. the "
            "stage-2 anchor_weight, max_fail, residual_scales (see docs/cli.md)"
        ),
    ] = None,
    quick: Annotated[bool, quick_option("about a minute")] = False,
    seed: Annotated[int | None, seed_option("the network's initial weights (default 0)")] = None,
    closed_loop_iterations: Annotated[
        int | None,
        count_option(
            "Stage-2 LM iterations on the closed loop (default 0: imitation only).",
            0,
            MAX_CLOSED_LOOP_ITERATIONS,
        ),
    ] = None,
    teacher: Annotated[str | None, option("Stage-1 teacher: kanayama (default) or lqr.")] = None,
    tuned_teacher: Annotated[
        bool,
        typer.Option(help="The teacher with its gains tuned on the training batch (shipped)."),
    ] = False,
    teacher_gain: Annotated[
        list[str] | None,
        typer.Option(
            help="Multiply a teacher gain, NAME=FACTOR (repeat), e.g. q_along=30 for lqr."
        ),
    ] = None,
    wide_offset_std: Annotated[
        float | None,
        option(
            "Also record the teacher on a copy of every training reference with start "
            "offsets of this σ \\[m, m, rad] (default 0: none; the shipped weights: 0.2)."
        ),
    ] = None,
    holdout_validation: Annotated[
        bool,
        typer.Option(
            help="Stop stage 2 on the held-out suite (other references, 40 s runs, 4 seeds) "
            "instead of other seeds of the training references."
        ),
    ] = False,
    start_weights: Annotated[
        Path | None, option("Skip stage 1: stage 2 starts from this weights file.")
    ] = None,
    force: Force = False,
) -> None:
    """Train the nn_tracker's feedback network on the training suite; write its weights and figures.

    The settings are the defaults (or --quick's), then the --config file's \\[tracker] table,
    then the options given on the command line.
    """
    from agvtrack.app.training import run_training_pipeline

    settings = tracker_settings(
        config,
        quick=quick,
        seed=seed,
        closed_loop_iterations=closed_loop_iterations,
        teacher=teacher,
        tuned_teacher=tuned_teacher,
        teacher_gain=teacher_gain or [],
        wide_offset_std=wide_offset_std,
        holdout_validation=holdout_validation,
        start_weights=start_weights,
    )
    weights = run_training_pipeline(
        settings, out, command=command_line(), force=force, log=log_line
    )
    stdout.print(f"tracker weights written to {weights}", highlight=False)


def tracker_settings(
    config: Path | None,
    *,
    quick: bool = False,
    seed: int | None = None,
    closed_loop_iterations: int | None = None,
    teacher: str | None = None,
    tuned_teacher: bool = False,
    teacher_gain: list[str] | None = None,
    wide_offset_std: float | None = None,
    holdout_validation: bool = False,
    start_weights: Path | None = None,
) -> TrackerTrainingSettings:
    """The settings of ``train-tracker``: defaults, the file's ``[tracker]`` table, options.

    An option left at ``None`` (or ``False``) keeps what the file or the defaults say.

    Raises
    ------
    ConfigError
        Naming the option, or ``tracker.KEY`` of the file, for anything invalid.
    """
    from agvtrack._validate import integer
    from agvtrack.config import read_toml
    from agvtrack.errors import ConfigError
    from agvtrack.experiments.tracker import (
        MEMORYLESS_TEACHERS,
        TrackerTrainingSettings,
        scale_teacher_gains,
    )

    if seed is not None:
        integer("--seed", seed, minimum=0)
    if closed_loop_iterations is not None:
        integer("--closed-loop-iterations", closed_loop_iterations, minimum=0)
    if teacher is not None and teacher not in MEMORYLESS_TEACHERS:
        raise ConfigError("--teacher", teacher, f"one of {list(MEMORYLESS_TEACHERS)}")
    settings = TrackerTrainingSettings.quick() if quick else TrackerTrainingSettings()
    if config is not None:
        document = read_toml(config)
        for key, value in document.items():
            if key != "tracker":
                raise ConfigError(key, value, "only a [tracker] table")
        table = document.get("tracker", {})
        if not isinstance(table, dict):
            raise ConfigError("tracker", table, "a table")
        settings = settings.updated(table)
    given = {
        "seed": seed,
        "closed_loop_iterations": closed_loop_iterations,
        "wide_offset_std": wide_offset_std,
        "start_weights": None if start_weights is None else str(start_weights),
    }
    settings = replace(settings, **{k: v for k, v in given.items() if v is not None})
    table = {"name": teacher} if teacher is not None else settings.teacher
    if tuned_teacher:
        from agvtrack.experiments.tune_baselines import baseline_tables

        table = baseline_tables()[table["name"]]
    if teacher_gain:
        table = scale_teacher_gains(table, parse_gain_factors(teacher_gain))
    settings = replace(settings, teacher=table)
    if holdout_validation:
        from agvtrack.experiments.suites import HOLDOUT_SUITE

        settings = replace(
            settings,
            validation_suite=HOLDOUT_SUITE,
            validation_seeds=max(s.seeds for s in HOLDOUT_SUITE),
            validation_duration=max(s.duration for s in HOLDOUT_SUITE),
        )
    settings.check()
    if settings.start_weights is not None and not Path(settings.start_weights).is_file():
        field = "--start-weights" if start_weights is not None else "tracker.start_weights"
        raise ConfigError(field, settings.start_weights, "an existing weights file")
    if settings.start_weights is not None:
        from agvtrack.control.nn_tracker import load_weights
        from agvtrack.errors import ModelFileError

        field = "--start-weights" if start_weights is not None else "tracker.start_weights"
        try:  # read now, so that a bad file is refused before the output folder exists
            load_weights(settings.start_weights)
        except ModelFileError as exc:
            raise ConfigError(
                field, settings.start_weights, f"a tracker weights file ({exc})"
            ) from None
    return settings
