"""``agvtrack train-tracker``: retrain the neural tracker (imitation, then closed-loop LM)."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from agvtrack._validate import integer
from agvtrack.cli.app import app, console, force_option, friendly_errors, stdout
from agvtrack.cli.options import option

__all__ = ["train_tracker_command"]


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
        if not sep or not name.strip() or not np.isfinite(factor):
            raise ConfigError(option, item, "NAME=VALUE with a finite number")
        out[name.strip()] = factor
    return out


@app.command("train-tracker")
@friendly_errors
def train_tracker_command(
    out: Annotated[
        Path, typer.Option(help="Output folder (nn_tracker.json, training.json).")
    ] = Path("runs/tracker"),
    quick: Annotated[bool, typer.Option(help="A small budget (about a minute).")] = False,
    seed: Annotated[int, typer.Option(help="Seed of the network's initial weights.")] = 0,
    closed_loop_iterations: Annotated[
        int, typer.Option(help="Stage-2 LM iterations on the closed loop (0: imitation only).")
    ] = 0,
    teacher: Annotated[str, typer.Option(help="Stage-1 teacher: kanayama or lqr.")] = "kanayama",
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
        float,
        option(
            "Also record the teacher on a copy of every training reference with start "
            "offsets of this σ \\[m, m, rad] (0: none; the shipped weights: 0.2)."
        ),
    ] = 0.0,
    holdout_validation: Annotated[
        bool,
        typer.Option(
            help="Stop stage 2 on the held-out suite (other references, 40 s runs, 4 seeds) "
            "instead of other seeds of the training references."
        ),
    ] = False,
    closed_loop_seeds: Annotated[
        int | None, option("Stage-2 runs per training reference (default 3, 1 with --quick).")
    ] = None,
    closed_loop_duration: Annotated[
        float | None, option("Length of the stage-2 runs [s] (default 15, 8 with --quick).")
    ] = None,
    anchor_weight: Annotated[
        float | None, option("Weight of stage 2's pull to the starting weights (default 0.05).")
    ] = None,
    damping_tau: Annotated[
        float | None, option("Stage 2's initial LM damping factor tau (default 1).")
    ] = None,
    max_fail: Annotated[
        int | None, option("Stage-2 iterations without a new best validation (default 3).")
    ] = None,
    residual_scale: Annotated[
        list[str] | None,
        option("Stage-2 residual scale NAME=VALUE (repeat): along, cross, heading, ..."),
    ] = None,
    validation_metric: Annotated[
        str, option("Stage 2 stops on: cost, median_position_rmse or mean_position_rmse.")
    ] = "cost",
    start_weights: Annotated[
        Path | None, option("Skip stage 1: stage 2 starts from this weights file.")
    ] = None,
    equal_runs: Annotated[
        bool, option("Weigh every stage-2 run by the inverse of its starting position RMSE.")
    ] = False,
    force: Annotated[bool, force_option()] = False,
) -> None:
    """Train the nn_tracker's feedback network on the training suite and write its weights."""
    from dataclasses import replace

    from agvtrack.errors import ConfigError
    from agvtrack.experiments.tracker import (
        TrackerTrainingSettings,
        save_weights,
        scale_teacher_gains,
        train_tracker,
    )
    from agvtrack.io import RunFolder, write_json

    integer("--seed", seed, minimum=0)
    if closed_loop_iterations < 0:
        raise ConfigError("--closed-loop-iterations", closed_loop_iterations, "an integer >= 0")
    settings = TrackerTrainingSettings.quick(seed) if quick else TrackerTrainingSettings(seed=seed)
    from agvtrack.experiments.tracker import MEMORYLESS_TEACHERS

    if teacher not in MEMORYLESS_TEACHERS:
        raise ConfigError("--teacher", teacher, f"one of {list(MEMORYLESS_TEACHERS)}")
    table = {"name": teacher}
    if tuned_teacher:
        from agvtrack.experiments.tune_baselines import baseline_tables

        table = baseline_tables()[teacher]
    if teacher_gain:
        table = scale_teacher_gains(table, parse_gain_factors(teacher_gain))
    settings = replace(
        settings,
        closed_loop_iterations=closed_loop_iterations,
        teacher=table,
        wide_offset_std=wide_offset_std,
    )
    stage2 = {
        "closed_loop_seeds": closed_loop_seeds,
        "closed_loop_duration": closed_loop_duration,
        "anchor_weight": anchor_weight,
        "damping_tau": damping_tau,
        "max_fail": max_fail,
    }
    settings = replace(
        settings,
        **{k: v for k, v in stage2.items() if v is not None},
        residual_scales=parse_gain_factors(residual_scale or [], "--residual-scale"),
        validation_metric=validation_metric,
        equal_runs=equal_runs,
        start_weights=None if start_weights is None else str(start_weights),
    )
    if start_weights is not None and not start_weights.is_file():
        raise ConfigError("--start-weights", str(start_weights), "an existing weights file")
    if holdout_validation:
        from agvtrack.experiments.suites import HOLDOUT_SUITE

        settings = replace(
            settings,
            validation_suite=HOLDOUT_SUITE,
            validation_seeds=max(s.seeds for s in HOLDOUT_SUITE),
            validation_duration=max(s.duration for s in HOLDOUT_SUITE),
        )
    settings.check()
    command = "agvtrack " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    with RunFolder(out, force=force, command="train-tracker") as folder:
        result = train_tracker(settings, log=lambda line: console.print(line, highlight=False))
        save_weights(folder / "nn_tracker.json", result, command)
        write_json(folder / "training.json", result.provenance(command), kind="tracker_training")
    stdout.print(f"tracker weights written to {out / 'nn_tracker.json'}", highlight=False)
