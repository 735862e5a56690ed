"""Figures and files of a tuning run: convergence, comparison, gains, controller TOML.

:func:`write_tuning_run` writes the run folder of ``agvtrack tune``: ``gains.json`` (the
result, no wall-clock time, so identical runs give identical files), ``timings.json``,
``history.json``, ``controller.toml`` (runnable with ``agvtrack simulate --config``) and the
figures ``convergence.png`` and ``comparison.png``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agvtrack.io import atomic_write_text, write_json

if TYPE_CHECKING:
    from agvtrack.tuning import TuneResult

__all__ = [
    "comparison_figure",
    "controller_toml",
    "convergence_figure",
    "label",
    "write_tuning_run",
]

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


def label(key: str, kind: str) -> str:
    """Legend text of a comparison entry (``tuned``, ``default``, ``pid``)."""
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
            text = f"{label(key, result.kind)} ({value:.6g})"
            ax.axhline(value, color=f"C{i + 1}", linestyle="--", linewidth=1, label=text)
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
        text = f"{label(key, result.kind)} (cost {cost:.4g})"
        ax_path.plot(run.state[0, :, 0], run.state[0, :, 1], label=text)
        ax_heading.plot(run.t, run.heading_error[0], label=text)
        ax_speed.plot(run.t, run.speed_error[0], label=text)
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


def write_tuning_run(folder: Path, result: TuneResult, command: str) -> None:
    """Write the files and figures of a tuning run into ``folder`` (see the module notes)."""
    from agvtrack.report.figures import save_figure

    record = result.to_dict() | {"command": command}
    wall_time = record.pop("wall_time", None)
    write_json(folder / "gains.json", record, kind="tuned_gains")
    write_json(
        folder / "timings.json", {"wall_time": wall_time, "nfev": result.nfev}, kind="timings"
    )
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
    save_figure(convergence_figure(result), folder / "convergence.png")
    save_figure(comparison_figure(result), folder / "comparison.png")
