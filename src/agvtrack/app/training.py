"""``agvtrack train-tracker`` and ``agvtrack train-preview`` as one pipeline.

The settings say which tracker is trained: :class:`~agvtrack.experiments.tracker.
TrackerTrainingSettings` train the neural tracker (``nn_tracker.json``),
:class:`~agvtrack.experiments.preview_tracker.PreviewTrainingSettings` the preview tracker
(``nn_preview.json``). Either way the weights file and ``training.json`` (the training's
provenance) are written inside one run folder (atomic, locked: :class:`agvtrack.io.RunFolder`),
with the neural tracker's training figures (stage 1 as ``agvtrack train`` draws them, stage 2's
closed-loop LM history).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from agvtrack.errors import ConfigError

__all__ = ["run_training_pipeline"]

#: Receives one line of progress text.
Log = Callable[[str], None]


def run_training_pipeline(
    settings: Any, out: Path, *, command: str, force: bool = False, log: Log = print
) -> Path:
    """Train the tracker ``settings`` are for; write its weights and ``training.json``.

    Parameters
    ----------
    settings : TrackerTrainingSettings or PreviewTrainingSettings
        Checked settings of the tracker to train.
    out : Path
        The run folder (a failed or interrupted run leaves ``OUT.failed``).
    command : str
        The command line, recorded in both files' provenance.
    force : bool
        Replace an existing run folder.
    log : callable
        Receives the training's progress lines.

    Returns
    -------
    Path
        The weights file (``OUT/nn_tracker.json`` or ``OUT/nn_preview.json``).

    Raises
    ------
    ConfigError
        For settings of neither trainer.
    """
    from agvtrack.experiments import tracker
    from agvtrack.io import RunFolder, write_json

    if isinstance(settings, tracker.TrackerTrainingSettings):
        name, train, save_weights = "tracker", tracker.train_tracker, tracker.save_weights
    else:
        from agvtrack.experiments import preview_tracker

        if not isinstance(settings, preview_tracker.PreviewTrainingSettings):
            raise ConfigError(
                "settings",
                type(settings).__name__,
                "TrackerTrainingSettings or PreviewTrainingSettings",
            )
        name = "preview"
        train, save_weights = preview_tracker.train_preview_tracker, preview_tracker.save_weights
    weights = out / f"nn_{name}.json"
    with RunFolder(out, force=force, command=f"train-{name}") as folder:
        result = train(settings, log=log, progress=True)
        save_weights(folder / weights.name, result, command)
        write_json(folder / "training.json", result.provenance(command), kind=f"{name}_training")
        if name == "tracker":
            from agvtrack.report.run_folders import save_tracker_training_figures  # matplotlib

            save_tracker_training_figures(result, folder)
    return weights
