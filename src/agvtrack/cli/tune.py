"""``agvtrack tune``: tune the two-loop PID or FOPID on a reference; write gains and figures."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Annotated

from agvtrack.cli.app import app, command_line, console, friendly_errors, stdout
from agvtrack.cli.options import (
    Force,
    OutFolder,
    count_option,
    duration_option,
    option,
    seed_option,
)
from agvtrack.defaults import GAIN_BOUND, HEADING_NOISE, SPEED_NOISE, VOLTAGE_LIMIT
from agvtrack.errors import ConfigError

__all__ = ["MAX_GENERATIONS", "MAX_POPSIZE", "tune_command"]

#: Largest --popsize (each member is one closed-loop simulation per generation).
MAX_POPSIZE = 10_000
#: Largest --generations.
MAX_GENERATIONS = 100_000


@app.command("tune")
@friendly_errors
def tune_command(
    controller: Annotated[str, option("Controller to tune: fopid or pid.")] = "fopid",
    topology: Annotated[str, option("Loop topology: paper or mixer.")] = "paper",
    cost: Annotated[str, option("Criterion: itae, ise, iae or itse.")] = "itae",
    method: Annotated[str, option("Search: de or pso.")] = "de",
    popsize: Annotated[
        int, count_option("Population size (de: >= 4, pso: >= 2).", 2, MAX_POPSIZE)
    ] = 40,
    generations: Annotated[int, count_option("Generations.", 1, MAX_GENERATIONS)] = 60,
    seed: Annotated[int, seed_option("the search")] = 0,
    effort_weight: Annotated[
        float, option("Weight on the integral of E_R² + E_L² \\[V² s].")
    ] = 0.0,
    position_weight: Annotated[
        float, option("Weight on the criterion of the position error.")
    ] = 0.0,
    voltage_cap: Annotated[
        float, option("Peak |E| \\[V] above which 10 per volt is added.")
    ] = VOLTAGE_LIMIT,
    duration: Annotated[float | None, duration_option("default: one 40 s lap")] = None,
    max_gain: Annotated[
        float, option("Upper bound of every kp, ki, kd (lower bound 0).")
    ] = GAIN_BOUND,
    heading_noise: Annotated[
        float, option("σ of the heading measurement noise \\[rad] (0: noise-free).")
    ] = HEADING_NOISE,
    speed_noise: Annotated[
        float, option("σ of the speed measurement noise \\[m/s] (0: noise-free).")
    ] = SPEED_NOISE,
    refine: Annotated[bool, option("Polish with a compass search.")] = True,
    out: OutFolder = Path("runs/tune"),
    force: Force = False,
) -> None:
    """Tune a two-loop PID or FOPID on the paper's circle; write gains, history and figures."""
    from agvtrack import _validate as check
    from agvtrack.io import RunFolder
    from agvtrack.tuning import (
        KINDS,
        SearchOptions,
        TuningProblem,
        default_bounds,
        tune_controller,
    )

    # every option is checked here (the problem and the search check theirs when built),
    # before the output folder exists
    if controller not in KINDS:
        raise ConfigError("--controller", controller, f"one of {list(KINDS)}")
    check.positive("--max-gain", max_gain)
    check.nonnegative("--heading-noise", heading_noise, "rad")
    check.nonnegative("--speed-noise", speed_noise, "m/s")
    check.integer("--seed", seed, minimum=0)
    check.nonnegative("--effort-weight", effort_weight, "1/(V² s)")
    check.nonnegative("--position-weight", position_weight)
    check.positive("--voltage-cap", voltage_cap, "V")
    if duration is not None:
        check.positive("--duration", duration, "s")
    noise = (0.0, 0.0, float(heading_noise), float(speed_noise), 0.0)
    bounds = default_bounds(controller)
    bounds[bounds[:, 1] == GAIN_BOUND, 1] = max_gain
    problem = TuningProblem(
        kind=controller,
        topology=topology,
        cost=cost,
        effort_weight=effort_weight,
        position_weight=position_weight,
        voltage_cap=voltage_cap,
        duration=duration,
        measurement_noise=noise,
    )
    search = SearchOptions(
        method=method,
        popsize=popsize,
        generations=generations,
        seed=seed,
        bounds=bounds,
        refine=refine,
    )
    from agvtrack.progress import progress_bar

    bar = progress_bar("best_cost", console=console, transient=True)
    task = bar.add_task(f"tuning {controller} ({topology})", total=1, best_cost="-")

    def progress(step: int, total: int, best: float) -> None:
        bar.update(task, completed=step, total=total, best_cost=f"{best:.6g}")

    command = command_line() if sys.argv[1:2] == ["tune"] else None
    if command is None:
        command = (
            f"agvtrack tune --controller {controller} --topology {topology} --cost {cost} "
            f"--method {method} --popsize {popsize} --generations {generations} --seed {seed}"
        )
    from agvtrack.report.tuning_plots import label, write_tuning_run

    with RunFolder(out, force=force, command="tune") as folder:
        with bar:
            result = tune_controller(problem, search, progress=progress)
        if not math.isfinite(result.cost):
            raise ConfigError(
                "--generations",
                generations,
                f"a longer search (more --generations or --popsize than {popsize}): every "
                f"candidate of this {controller} search diverged or was non-finite",
            )
        write_tuning_run(folder, result, command)
    others = ", ".join(
        f"{label(k, result.kind)} {v:.6g}" for k, v in result.comparison.items() if k != "tuned"
    )
    stdout.print(
        f"[bold]{result.kind}[/] ({result.topology}): cost {result.cost:.6g} "
        f"({result.settings['cost']}; {others}); {result.nfev} simulations in "
        f"{result.wall_time:.0f} s  →  {out}/  "
        f"(run it: agvtrack simulate --config {out}/controller.toml)"
    )
