"""``agvtrack tune``: tune the two-loop PID or FOPID on a reference; write gains and figures."""

from __future__ import annotations

import math
import shlex
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from agvtrack.cli.app import app, console, friendly_errors
from agvtrack.errors import ConfigError
from agvtrack.io import RunFolder, atomic_write_text, write_json
from agvtrack.tuning import (
    GAIN_BOUND,
    KINDS,
    SENSOR_NOISE,
    TuneResult,
    default_bounds,
    tune_controller,
)

LABELS = {
    "tuned": "tuned {kind}",
    "default": "current default {kind}",
    "pid": "default PID",
}


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        if not math.isfinite(value):
            raise ValueError(f"cannot write the non-finite value {value!r} to TOML")
        return repr(float(value))
    return '"' + str(value).replace("\\", "\\\\").replace('"', '\\"') + '"'


def controller_toml(result: TuneResult, command: str) -> str:
    """A run configuration with the tuned gains as its ``[controller]`` table.

    ``agvtrack simulate --config controller.toml`` runs the tuned controller on the paper's
    circle (the other tables take their defaults).
    """
    table = result.controller_table()
    lines = [
        f"# Gains tuned by: {command}",
        f"# cost ({result.settings['cost']}) {result.cost:.6g}",
        "[controller]",
    ]
    nested = {k: v for k, v in table.items() if isinstance(v, dict)}
    lines += [f"{k} = {_toml_value(v)}" for k, v in table.items() if k not in nested]
    for name, values in nested.items():
        lines += ["", f"[controller.{name}]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in values.items()]
    return "\n".join(lines) + "\n"


def _label(key: str, kind: str) -> str:
    return LABELS[key].format(kind=kind.upper())


def convergence_figure(result: TuneResult):  # noqa: ANN201 - a matplotlib Figure
    """Best cost against generation (and refinement batch), log scale."""
    from agvtrack.report.figures import plt

    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    history = result.history
    generations = result.settings["generations"]
    ax.semilogy(range(len(history)), history, marker=".", linewidth=1.2)
    if len(history) > generations + 1:
        ax.axvline(generations, color="grey", linestyle=":", label="refinement starts")
    # reference costs, when on the scale of the search (a far worse default would hide it)
    for i, (key, value) in enumerate(result.comparison.items()):
        if key != "tuned" and math.isfinite(value) and value <= 10 * max(history[-1], 1e-300):
            label = f"{_label(key, result.kind)} ({value:.6g})"
            ax.axhline(value, color=f"C{i + 1}", linestyle="--", linewidth=1, label=label)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    ax.set_xlabel("generation, then compass-search batch")
    ax.set_ylabel(f"best cost ({result.settings['cost'].upper()} sum + penalties)")
    ax.set_title(f"{result.kind.upper()} ({result.topology}): convergence")
    ax.grid(True, which="both", alpha=0.3)
    return fig


def comparison_figure(result: TuneResult):  # noqa: ANN201 - a matplotlib Figure
    """Path, heading error and speed error of the tuned controller against the defaults."""
    from agvtrack.report.figures import REFERENCE_STYLE, plt

    fig = plt.figure(figsize=(12.0, 5.8))
    grid = fig.add_gridspec(2, 2, width_ratios=(1.0, 1.3))
    ax_path = fig.add_subplot(grid[:, 0])
    ax_heading = fig.add_subplot(grid[0, 1])
    ax_speed = fig.add_subplot(grid[1, 1], sharex=ax_heading)
    first = next(iter(result.runs.values()))
    ref = first.reference
    ax_path.plot(ref.x, ref.y, **REFERENCE_STYLE)
    for key, run in result.runs.items():
        cost = result.comparison[key]
        label = f"{_label(key, result.kind)} (cost {cost:.4g})"
        ax_path.plot(run.state[0, :, 0], run.state[0, :, 1], label=label)
        ax_heading.plot(run.t, run.heading_error[0], label=label)
        ax_speed.plot(run.t, run.speed_error[0], label=label)
    ax_path.set_aspect("equal", adjustable="datalim")
    ax_path.set_xlabel("x [m]")
    ax_path.set_ylabel("y [m]")
    ax_path.set_title("paths")
    ax_path.legend(fontsize=8)
    ax_heading.set_ylabel(r"heading error $e_\theta$ [rad]")
    ax_speed.set_ylabel("speed error $e_v$ [m/s]")
    ax_speed.set_xlabel("time [s]")
    ax_heading.legend(fontsize=8)
    for ax in (ax_path, ax_heading, ax_speed):
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"{result.kind.upper()} tuned for the {result.topology} topology")
    return fig


@app.command("tune")
@friendly_errors
def tune_command(
    controller: Annotated[str, typer.Option(help="Controller to tune: fopid or pid.")] = "fopid",
    topology: Annotated[str, typer.Option(help="Loop topology: paper or mixer.")] = "paper",
    cost: Annotated[str, typer.Option(help="Criterion: itae, ise, iae or itse.")] = "itae",
    method: Annotated[str, typer.Option(help="Search: de or pso.")] = "de",
    popsize: Annotated[int, typer.Option(help="Population size.")] = 40,
    generations: Annotated[int, typer.Option(help="Generations.")] = 60,
    seed: Annotated[int, typer.Option(help="Seed of the search.")] = 0,
    effort_weight: Annotated[
        float, typer.Option(help="Weight on the integral of E_R² + E_L² \\[V² s].")
    ] = 0.0,
    position_weight: Annotated[
        float, typer.Option(help="Weight on the criterion of the position error.")
    ] = 0.0,
    voltage_cap: Annotated[
        float, typer.Option(help="Peak |E| \\[V] above which 10 per volt is added.")
    ] = 24.0,
    duration: Annotated[
        float | None, typer.Option(help="Simulated time \\[s] (default: one 40 s lap).")
    ] = None,
    max_gain: Annotated[
        float, typer.Option(help="Upper bound of every kp, ki, kd (lower bound 0).")
    ] = GAIN_BOUND,
    heading_noise: Annotated[
        float,
        typer.Option(help="σ of the heading measurement noise \\[rad] (0: noise-free)."),
    ] = SENSOR_NOISE[2],
    speed_noise: Annotated[
        float,
        typer.Option(help="σ of the speed measurement noise \\[m/s] (0: noise-free)."),
    ] = SENSOR_NOISE[3],
    refine: Annotated[bool, typer.Option(help="Polish with a compass search.")] = True,
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("runs/tune"),
) -> None:
    """Tune a two-loop PID or FOPID on the paper's circle; write gains, history and figures."""
    if controller not in KINDS:
        raise ConfigError("--controller", controller, f"one of {list(KINDS)}")
    if not (math.isfinite(max_gain) and max_gain > 0):
        raise ConfigError("--max-gain", max_gain, "a finite number > 0")
    for name, value in (("--heading-noise", heading_noise), ("--speed-noise", speed_noise)):
        if not (math.isfinite(value) and value >= 0):
            raise ConfigError(name, value, "a finite number >= 0 (0: noise-free)")
    noise = (0.0, 0.0, float(heading_noise), float(speed_noise), 0.0)
    bounds = default_bounds(controller)
    bounds[bounds[:, 1] == GAIN_BOUND, 1] = max_gain
    from agvtrack.progress import progress_bar

    bar = progress_bar("best_cost", console=console, transient=True)
    task = bar.add_task(f"tuning {controller} ({topology})", total=1, best_cost="-")

    def progress(step: int, total: int, best: float) -> None:
        bar.update(task, completed=step, total=total, best_cost=f"{best:.6g}")

    with bar:
        result = tune_controller(
            controller,
            topology,
            cost=cost,
            effort_weight=effort_weight,
            position_weight=position_weight,
            voltage_cap=voltage_cap,
            method=method,
            popsize=popsize,
            generations=generations,
            seed=seed,
            bounds=bounds,
            refine=refine,
            progress=progress,
            duration=duration,
            measurement_noise=noise,
        )
    if not math.isfinite(result.cost):
        raise ConfigError(
            "--generations",
            generations,
            f"a longer search (more --generations or --popsize than {popsize}): every "
            f"candidate of this {controller} search diverged or was non-finite",
        )
    command = "agvtrack " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["tune"] else None
    if command is None:
        command = (
            f"agvtrack tune --controller {controller} --topology {topology} --cost {cost} "
            f"--method {method} --popsize {popsize} --generations {generations} --seed {seed}"
        )
    record = result.to_dict() | {"command": command}
    with RunFolder(out) as folder:
        write_json(folder / "gains.json", record, kind="tuned_gains")
        write_json(
            folder / "history.json",
            {
                "history": result.history,
                "generations": result.settings["generations"],
                "cost": result.settings["cost"],
                "nfev": result.nfev,
            },
            kind="tune_history",
        )
        atomic_write_text(folder / "controller.toml", controller_toml(result, command))
        from agvtrack.report.figures import save_figure

        save_figure(convergence_figure(result), folder / "convergence.png")
        save_figure(comparison_figure(result), folder / "comparison.png")
    others = ", ".join(
        f"{_label(k, result.kind)} {v:.6g}" for k, v in result.comparison.items() if k != "tuned"
    )
    console.print(
        f"[bold]{result.kind}[/] ({result.topology}): cost {result.cost:.6g} "
        f"({result.settings['cost']}; {others}); {result.nfev} simulations in "
        f"{result.wall_time:.0f} s  →  {out}/  "
        f"(run it: agvtrack simulate --config {out}/controller.toml)",
        highlight=False,
    )
