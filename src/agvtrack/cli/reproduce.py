"""``agvtrack reproduce``: the paper's experiment end to end, written to one run folder."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

from agvtrack.cli.app import app, console, friendly_errors, stdout
from agvtrack.cli.options import Force, OutFolder, config_option, quick_option, seed_option

__all__ = ["reproduce_command"]


@app.command("reproduce")
@friendly_errors
def reproduce_command(
    out: OutFolder = Path("runs/reproduce"),
    config: Annotated[
        Path | None, config_option("experiment configuration (see docs/experiment.md)")
    ] = None,
    seed: Annotated[int | None, seed_option("data, initial weights, division")] = None,
    quick: Annotated[bool, quick_option("short horizons and fewer LM iterations (< 30 s)")] = False,
    force: Force = False,
) -> None:
    """Teacher data, LM training, the closed loops on the circle, figures and report."""
    from agvtrack._validate import integer
    from agvtrack.app.reproduce import reproduce
    from agvtrack.config import check_experiment
    from agvtrack.experiments.paper import ExperimentConfig

    if seed is not None:
        integer("--seed", seed, minimum=0)
    resolved = ExperimentConfig.load(config, quick=quick, seed=seed)
    check_experiment(resolved)
    start = time.perf_counter()

    def log(message: str) -> None:
        console.print(f"[dim]{time.perf_counter() - start:6.1f} s[/] {message}", highlight=False)

    result = reproduce(out, resolved, progress=True, log=log, force=force)
    controllers = result.metrics["controllers"]
    for name, m in controllers.items():
        stdout.print(
            f"[bold]{name:>15}[/]: heading RMSE {m['heading_rmse']:.4g} rad, speed RMSE "
            f"{m['speed_rmse']:.4g} m/s, position RMSE {100 * m['position_rmse']:.3g} cm"
            + ("  [red](diverged)[/]" if m["diverged"] else "")
        )
    stdout.print(f"report: {out}/report.html ({result.timings['total']:.1f} s)")
