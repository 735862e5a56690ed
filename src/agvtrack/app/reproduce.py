"""``agvtrack reproduce`` as a pipeline: the experiment's stages, its run folder and report.

The stages are :mod:`agvtrack.experiments.paper`'s (teacher data, training, closed loops); the
files are :mod:`agvtrack.report.reproduce`'s (data, figures, ``report.html``). This module
schedules the two together: the training figures are drawn in a worker process
(:mod:`agvtrack.workers`) from the end of the training on, while the experiment goes on.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from agvtrack.experiments import paper
from agvtrack.experiments.paper import ExperimentConfig, ExperimentResult, TrainedNetwork
from agvtrack.io import RunFolder, write_json
from agvtrack.progress import stage
from agvtrack.report.reproduce import start_network_figures, write_outputs

__all__ = ["reproduce", "write_outputs"]


def _noop(message: str) -> None:
    pass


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
            figures.append(start_network_figures(networks, folder))
            job.callback(figures[0].stop)  # an error or Ctrl-C before the wait: stop it

        result = paper.run_experiment(config, progress=progress, log=log, after_training=draw)
        with stage("writing the figures and tables", disable=not progress):
            result.timings.update(write_outputs(result, folder, network_figures=figures[0]))
        result.timings["total"] = time.perf_counter() - start
        write_json(folder / "timings.json", _timings_payload(result), kind="timings")
    return result
