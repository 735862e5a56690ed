"""Figures and HTML report of ``agvtrack race`` (matplotlib's object API, no pyplot).

- learning curves: held-out median position RMSE against simulated vehicle-steps, the median
  over seeds and the band between the lowest and highest seed, one panel per start;
- the same against CPU seconds on a symmetric-log axis (every seed's curve, and the median's);
- the leaderboard of the final policies on the evaluation suite and the vehicle-steps each
  optimiser takes to reach every optimiser's final held-out level.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from agvtrack.report.figures import _legend_below, new_figure, readable_log_ticks, save_figure

__all__ = ["plot_curves", "write_race_report"]


def _save(fig: Figure, path: Path) -> Path:
    """``fig`` as PNG with its smallest text recorded (the browser test reads it)."""
    return save_figure(fig, path, dpi=110)


def plot_curves(payload: dict[str, Any], axis: str) -> Figure:
    """Held-out RMSE against ``axis`` (``"sim_steps"`` or ``"cpu_s"``), one panel per start."""
    from matplotlib import colormaps

    conditions = list(payload["conditions"])
    fig = new_figure((5.2 * len(conditions), 3.8), layout="constrained")
    palette = colormaps["tab10"].colors
    for c, condition in enumerate(conditions):
        ax = fig.add_subplot(1, len(conditions), c + 1)
        optimizers = payload["conditions"][condition]["optimizers"]
        for k, (name, entry) in enumerate(optimizers.items()):
            colour = palette[k % len(palette)]
            x = np.array([run[axis] for run in entry["runs"]], dtype=float)
            y = np.array(
                [[float(v) for v in run["holdout_rmse"]] for run in entry["runs"]], dtype=float
            )
            y = np.where(np.isfinite(y), y, np.nan)
            if axis == "cpu_s":
                for xs, ys in zip(x, y, strict=True):
                    ax.plot(xs, ys, color=colour, alpha=0.3, lw=0.8)
                ax.plot(np.median(x, axis=0), np.nanmedian(y, axis=0), color=colour, label=name)
            else:
                ax.plot(x[0], np.nanmedian(y, axis=0), color=colour, label=name, marker=".")
                ax.fill_between(
                    x[0], np.nanmin(y, axis=0), np.nanmax(y, axis=0), color=colour, alpha=0.2
                )
        if axis == "cpu_s":  # gradient-free and LM runs take seconds, RL runs minutes
            ax.set_xscale("symlog", linthresh=0.1)
            readable_log_ticks(ax, "x")
        ax.set_title(f"start: {condition}")
        ax.set_xlabel("simulated vehicle-steps" if axis == "sim_steps" else "CPU time [s]")
        ax.set_ylabel("held-out median position RMSE [m]")
        ax.grid(alpha=0.3)
    _legend_below(fig, ax)  # the same optimisers in every panel: one legend, off the data
    return fig


def write_race_report(folder: Path, payload: dict[str, Any]) -> Path:
    """Write ``curves_steps.png``, ``curves_cpu.png`` and ``report.html`` into ``folder``."""
    from agvtrack.experiments.race import LEADERBOARD_HEADER, leaderboard_rows, reach_levels
    from agvtrack.report.html import Section, Table, write_report

    folder = Path(folder)
    _save(plot_curves(payload, "sim_steps"), folder / "curves_steps.png")
    _save(plot_curves(payload, "cpu_s"), folder / "curves_cpu.png")
    settings = payload["settings"]
    sections = [
        Section(
            "Learning curves",
            [
                "Held-out score (median over the held-out runs of the position RMSE) of the "
                "weights each optimiser held at every budget checkpoint; line: median over "
                "seeds, band: lowest to highest seed.",
            ],
            figures=[
                ("curves_steps.png", "held-out RMSE against simulated vehicle-steps"),
                ("curves_cpu.png", "held-out RMSE against CPU seconds (thin: each seed)"),
            ],
        )
    ]
    for condition in payload["conditions"]:
        reach = reach_levels(payload, condition)
        names = list(reach["levels"])
        rows = []
        for name in names:
            cells: list[object] = [name]
            for level in names:
                steps, cpu = reach["steps"][name][level], reach["cpu_s"][name][level]
                cells.append("—" if steps is None else f"{steps:.3g} steps, {cpu:.1f} s")
            rows.append(cells)
        header = ["optimiser"] + [f"to {n}'s {reach['levels'][n]:.5f} m" for n in names]
        final = payload["final_evaluation"][condition]
        sections.append(
            Section(
                f"Start: {condition}",
                [
                    f"Final policies on the evaluation suite: {final['runs_per_policy']} runs "
                    "per policy, pooled over seeds; median with a bootstrap 95 % interval; "
                    "paired Wilcoxon signed-rank test against lm (same seed, same run).",
                ],
                tables=[
                    Table(LEADERBOARD_HEADER, leaderboard_rows(payload, condition), "leaderboard"),
                    Table(header, rows, "median over seeds to reach each level (—: not reached)"),
                ],
            )
        )
    meta = {
        "budget": f"{settings['budget']} vehicle-steps",
        "seeds": str(settings["seeds"]),
        "date": payload.get("info", {}).get("date", ""),
        "command": payload.get("info", {}).get("command", ""),
    }
    return write_report(folder / "report.html", "Optimiser race (closed loop)", sections, meta)
