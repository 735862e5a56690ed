"""``agvtrack train-preview``: train the preview tracker (NMPC teacher by aggregation, then LM)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer

from agvtrack.cli.app import app, command_line, friendly_errors, log_line, stdout
from agvtrack.cli.options import Force, count_option, option, quick_option, seed_option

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
        count_option("Aggregation rounds after the first (default 3).", 0, 1000),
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
