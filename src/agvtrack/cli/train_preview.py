"""``agvtrack train-preview``: train the preview tracker (NMPC teacher by aggregation, then LM)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from agvtrack.cli.app import app, command_line, friendly_errors, log_line, stdout
from agvtrack.cli.options import Force, count_option, option, quick_option, seed_option

if TYPE_CHECKING:
    from agvtrack.experiments.suites import Scenario

__all__ = ["train_preview_command"]


@app.command("train-preview")
@friendly_errors
def train_preview_command(
    out: Annotated[
        Path, typer.Option(help="Output folder (nn_preview.json, training.json).")
    ] = Path("runs/preview"),
    quick: Annotated[bool, quick_option("a few seconds, for a smoke test")] = False,
    seed: Annotated[int | None, seed_option("the network's initial weights (default 0)")] = None,
    dagger_iterations: Annotated[
        int | None,
        count_option("Aggregation rounds after the first (default 2).", 0, 1000),
    ] = None,
    closed_loop_iterations: Annotated[
        int | None,
        count_option("Stage-2 LM iterations on the closed loop (default 0).", 0, 1000),
    ] = None,
    position_factor: Annotated[
        float | None, option("Factor on the NMPC teacher's position weight (default 10).")
    ] = None,
    start_weights: Annotated[
        Path | None, option("Skip stage 1: stage 2 starts from this parameter file.")
    ] = None,
    training_suite: Annotated[
        str | None,
        option(
            "The suite both stages train on: preview (default: the coverage suite and the "
            "tracker's training suite) or coverage (the coverage training suite alone)."
        ),
    ] = None,
    residual_terms: Annotated[
        str | None,
        option(
            "Stage 2's residual terms, comma-separated among along, cross, heading, speed, "
            "increment, limit (default all)."
        ),
    ] = None,
    increment_scale: Annotated[
        float | None,
        option("Scale \\[V] of the voltage increments in stage 2's cost (default 10)."),
    ] = None,
    late_weight: Annotated[
        float | None,
        option("Factor on stage 2's tracking terms after the first 5 s (default 3)."),
    ] = None,
    equal_runs: Annotated[
        bool | None,
        typer.Option(
            "--equal-runs/--no-equal-runs",
            help="Weigh every stage-2 run by the median starting position RMSE over its own "
            "(default: no).",
        ),
    ] = None,
    validation_metric: Annotated[
        str | None,
        option(
            "What stage 2 stops on and keeps the best of: median_position_rmse (default), "
            "mean_position_rmse or cost (the stage-2 cost on the held-out runs)."
        ),
    ] = None,
    damping_tau: Annotated[
        float | None,
        option("Stage 2's initial LM damping relative to max diag(JᵀJ) (default 1)."),
    ] = None,
    geodesic: Annotated[
        bool | None,
        typer.Option(
            "--geodesic/--no-geodesic",
            help="Stage 2's LM trials with the geodesic acceleration (default: yes).",
        ),
    ] = None,
    fd_step: Annotated[
        float | None,
        option(
            "Relative step of stage 2's forward-difference Jacobian (default 1e-5): parameter "
            "j moves by step · (1 + |θ_j|)."
        ),
    ] = None,
    relative_gain_anchor: Annotated[
        bool | None,
        typer.Option(
            "--relative-gain-anchor/--absolute-gain-anchor",
            help="Anchor stage 2's integral gains by their relative change (default: "
            "absolute, in V/(m s)).",
        ),
    ] = None,
    force: Force = False,
) -> None:
    """Train the nn_preview tracker on the coverage training suite and write its parameters.

    Stage 1: the NMPC teacher at 100 Hz labels the states the learner visits (dataset
    aggregation) and the network is trained on them by trainlm; stage 2: LM on the closed loop.
    """
    from agvtrack.app.training import run_training_pipeline
    from agvtrack.experiments.preview_tracker import PreviewTrainingSettings

    settings = PreviewTrainingSettings.quick() if quick else PreviewTrainingSettings()
    given = {
        "seed": seed,
        "dagger_iterations": dagger_iterations,
        "closed_loop_iterations": closed_loop_iterations,
        "position_factor": position_factor,
        "start_weights": None if start_weights is None else str(start_weights),
        "training_suite": None if training_suite is None else _suite(training_suite),
        "residual_terms": None if residual_terms is None else _terms(residual_terms),
        "increment_scale": increment_scale,
        "late_weight": late_weight,
        "equal_runs": equal_runs,
        "validation_metric": validation_metric,
        "damping_tau": damping_tau,
        "geodesic": geodesic,
        "fd_step": fd_step,
        "relative_gain_anchor": relative_gain_anchor,
    }
    settings = replace(settings, **{k: v for k, v in given.items() if v is not None})
    settings.check()
    if settings.start_weights is not None:
        from agvtrack.control.preview_tracker import load_weights
        from agvtrack.errors import ConfigError, ModelFileError

        try:  # read now, so that a bad file is refused before the output folder exists
            load_weights(settings.start_weights)
        except (ConfigError, ModelFileError) as exc:
            raise ConfigError("--start-weights", settings.start_weights, str(exc)) from None
    weights = run_training_pipeline(
        settings, out, command=command_line(), force=force, log=log_line
    )
    stdout.print(f"preview-tracker parameters written to {weights}", highlight=False)


def _suite(name: str) -> tuple[Scenario, ...]:
    """The training suite ``--training-suite`` names (refused by name otherwise)."""
    from agvtrack.errors import ConfigError
    from agvtrack.experiments.preview_tracker import TRAINING_SUITES

    if name not in TRAINING_SUITES:
        raise ConfigError("--training-suite", name, f"one of {list(TRAINING_SUITES)}")
    return TRAINING_SUITES[name]


def _terms(text: str) -> tuple[str, ...]:
    """``"along,cross,increment"`` → ``("along", "cross", "increment")`` (checked by the
    settings, which name the field)."""
    return tuple(item.strip() for item in text.split(",") if item.strip())
