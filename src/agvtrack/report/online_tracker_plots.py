"""Figure of the online-adaptation experiment (:mod:`agvtrack.experiments.online_tracker`).

:func:`plot_adaptation` draws the position error against time with and without adaptation, one
panel per reference and plant: the median over the noise realisations (line) and the band
between their 10th and 90th percentiles, on a logarithmic axis, a dashed line at the plant
change. Save it with
:func:`agvtrack.report.figures.save_figure`; :func:`save_online_tracker_figures` writes it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from agvtrack.experiments.online_tracker import OnlineTrackerResult
from agvtrack.report.figures import new_figure, save_figure

__all__ = ["plot_adaptation", "save_online_tracker_figures"]

_STYLE = {"fixed": ("tracker, fixed", "tab:blue"), "adaptive": ("tracker + online LM", "tab:red")}


def plot_adaptation(result: OnlineTrackerResult) -> Figure:
    """Position error [mm] against time [s]: median and 10–90 % band over the realisations."""
    references = list(result.position_error)
    plants = list(result.position_error[references[0]])
    fig = new_figure((6.0 * len(plants), 3.4 * len(references)), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(references), len(plants), squeeze=False))
    t = result.t
    for row, name in enumerate(references):
        for col, plant in enumerate(plants):
            ax = axes[row, col]
            for kind, (label, color) in _STYLE.items():
                e = 1e3 * result.position_error[name][plant][kind]
                low, mid, high = np.percentile(e, [10, 50, 90], axis=0)
                ax.fill_between(t, low, high, color=color, alpha=0.2, linewidth=0)
                ax.plot(t, mid, color=color, label=label, linewidth=1.2)
            if plant != "nominal":
                ax.axvline(result.settings.change_time, color="0.3", linestyle="--", linewidth=1)
            ax.set_title(f"{name}, {plant} plant")
            ax.set_xlabel("time [s]")
            ax.set_ylabel("position error [mm]")
            ax.set_xlim(t[0], t[-1])
            ax.set_yscale("log")  # millimetres after the change beside centimetres at the start
            ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="upper right")
    fig.suptitle(f"{result.settings.tracker}, {result.settings.seeds} noise realisations")
    return fig


def save_online_tracker_figures(result: OnlineTrackerResult, out_dir: str | Path) -> list[Path]:
    """Write ``online_adaptation.png`` into ``out_dir``; returns the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [save_figure(plot_adaptation(result), out / "online_adaptation.png")]
