"""``agvtrack reproduce`` as a pipeline: the experiment's stages, its run folder and report.

The stages are :mod:`agvtrack.experiments.paper`'s (teacher data, training, closed loops); the
files are :mod:`agvtrack.report.reproduce`'s (data, figures, ``report.html``). This module
schedules the two together: the training figures are drawn in a worker process
(:mod:`agvtrack.workers`) from the end of the training on, while the experiment goes on.

Matplotlib is imported in this process only once the experiment is done, to write its figures:
loaded from the start it would add its memory to that of every stage (the peak of
``agvtrack reproduce`` is in the closed-loop LM).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from agvtrack import workers
from agvtrack._validate import release_free_memory
from agvtrack.experiments import paper
from agvtrack.experiments.paper import ExperimentConfig, ExperimentResult, TrainedNetwork
from agvtrack.io import RunFolder, write_json
from agvtrack.progress import stage

__all__ = ["reproduce", "write_outputs"]  # noqa: F822 - write_outputs: see __getattr__


def __getattr__(name: str) -> Any:
    # write_outputs is the report's (matplotlib): imported when first asked for
    if name == "write_outputs":
        from agvtrack.report.reproduce import write_outputs

        return write_outputs
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _noop(message: str) -> None:
    pass


def _draw_training_figures(networks: dict[str, TrainedNetwork], folder: Path) -> None:
    """The training figures of ``networks`` into ``folder`` (run in the worker that draws
    them: matplotlib is imported there)."""
    from agvtrack.report.reproduce import save_network_figures

    save_network_figures(networks, folder)


class _TrainingFigures:
    """The training figures drawn by a worker process while the experiment goes on (on one
    core: at once, here); :meth:`wait` for them, :meth:`stop` them (the protocol of
    :class:`agvtrack.report.figures.Beside`, started without importing matplotlib here)."""

    def __init__(self, networks: dict[str, TrainedNetwork], folder: Path) -> None:
        self._job = workers.start(
            _draw_training_figures, networks, folder, what="drawing the training figures"
        )

    def wait(self) -> None:
        self._job.result()

    def stop(self) -> None:
        self._job.cancel()


def _timings_payload(result: ExperimentResult) -> dict[str, object]:
    """timings.json: every stage's wall time [s] and the online LM update's [ms]."""
    payload: dict[str, object] = {"seconds": result.timings}
    ms = result.online_log.get("wall_ms")
    if ms is not None and len(ms):
        payload["online_update_ms"] = {
            "median": float(np.median(ms)),
            "mean": float(np.mean(ms)),
            "max": float(np.max(ms)),
        }
    return payload


def reproduce(
    out: str | Path,
    config: ExperimentConfig,
    *,
    progress: bool = False,
    log: Callable[[str], None] = _noop,
    force: bool = False,
) -> ExperimentResult:
    """Run the experiment and write ``out`` (complete, or marked failed) via RunFolder.

    Parameters
    ----------
    out : str or Path
        The run folder to write.
    config : ExperimentConfig
    progress : bool
        Show progress bars.
    log : callable
        Called with a line at the end of each stage.
    force : bool
        Replace an earlier agvtrack run folder at ``out`` (see :class:`agvtrack.io.RunFolder`).

    Returns
    -------
    ExperimentResult
        With the writing stages' wall times and ``total`` [s] added to ``timings``.
    """
    start = time.perf_counter()
    with RunFolder(out, force=force, command="reproduce") as folder, contextlib.ExitStack() as job:
        figures = []

        def draw(networks: dict[str, TrainedNetwork]) -> None:
            figures.append(_TrainingFigures(networks, folder))
            job.callback(figures[0].stop)  # an error or Ctrl-C before the wait: stop it

        result = paper.run_experiment(config, progress=progress, log=log, after_training=draw)
        release_free_memory()  # before matplotlib and the figures add theirs
        from agvtrack.report.reproduce import write_outputs

        with stage("writing the figures and tables", disable=not progress):
            result.timings.update(write_outputs(result, folder, network_figures=figures[0]))
        result.timings["total"] = time.perf_counter() - start
        write_json(folder / "timings.json", _timings_payload(result), kind="timings")
    return result
