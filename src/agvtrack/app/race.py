"""``agvtrack race`` as a pipeline: the optimiser race, ``race.json``, ``race.md``, the report.

Drives :mod:`agvtrack.experiments.race` (the training runs, the learning curves and the final
evaluation) and :mod:`agvtrack.report.race` (figures and ``report.html``) inside one run folder
(atomic, locked: :class:`agvtrack.io.RunFolder`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from agvtrack.app._provenance import machine, utc_minute

__all__ = ["run_race_pipeline"]

#: Receives one line of progress text.
Log = Callable[[str], None]


def run_race_pipeline(
    settings: Any,
    out: Path,
    *,
    command: str = "agvtrack race",
    force: bool = False,
    log: Log = print,
    progress: bool = True,
    jobs: int = 1,
) -> float:
    """Run the race; write ``race.json``, ``race.md``, the figures and ``report.html``.

    Parameters
    ----------
    settings : agvtrack.experiments.race.RaceSettings
    out : Path
        The run folder (a failed or interrupted run leaves ``OUT.failed``).
    command : str
        The command line, recorded in ``race.json``.
    force : bool
        Replace an existing run folder.
    log : callable
        Receives one line per training run.
    progress : bool
        Show the training runs as a progress task (lines off a terminal).
    jobs : int
        Processes for the training runs (1 or 2, :func:`agvtrack.experiments.race.run_race`).

    Returns
    -------
    float
        The wall time [s].

    Raises
    ------
    ConfigError
        For invalid settings, before any work.
    """
    from agvtrack.experiments.race import RACE_KIND, race_markdown, run_race
    from agvtrack.io import RunFolder, atomic_write_text, write_json
    from agvtrack.progress import progress_bar
    from agvtrack.report.race import write_race_report

    settings.check()
    start = time.perf_counter()
    with RunFolder(out, force=force, command="race") as folder:
        total = len(settings.optimizers) * settings.seeds * len(settings.initialisations)
        with progress_bar(transient=True, disable=not progress) as bar:
            task = bar.add_task("race training runs", total=total)

            def on_run(name: str, init: str, seed: int) -> None:
                bar.advance(task)

            payload = run_race(settings, log=log, on_run=on_run, jobs=jobs)
        payload["info"] = {
            "command": command,
            "date": utc_minute(),
            "machine": machine(),
            "total_wall_time": time.perf_counter() - start,
            "jobs": jobs,
        }
        write_json(folder / "race.json", payload, kind=RACE_KIND)
        atomic_write_text(folder / "race.md", race_markdown(payload) + "\n")
        write_race_report(folder, payload)
    return time.perf_counter() - start
