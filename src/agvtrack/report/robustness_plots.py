"""Figures of a Monte-Carlo robustness study (:mod:`agvtrack.experiments.robustness`).

* :func:`plot_rmse_distributions`: violin and box plots of position, heading and speed RMSE per
  controller over the samples;
* :func:`plot_sensitivity`: position RMSE against the relative deviation of chosen plant
  parameters (mass, friction);
* :func:`plot_worst_paths`: the x–y path of each controller's worst sample.

Each returns a :class:`matplotlib.figure.Figure`; save it with
:func:`agvtrack.report.figures.save_figure`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from agvtrack.experiments.robustness import RobustnessResult
from agvtrack.report.figures import new_figure, plot_path
from agvtrack.sim import SimResult

__all__ = ["RMSE_PANELS", "plot_rmse_distributions", "plot_sensitivity", "plot_worst_paths"]

#: (metric, axis label, scale to the plotted unit)
RMSE_PANELS: tuple[tuple[str, str, float], ...] = (
    ("position_rmse", "position RMSE [cm]", 100.0),
    ("heading_rmse", "heading RMSE [mrad]", 1000.0),
    ("speed_rmse", "speed RMSE [mm/s]", 1000.0),
)


def plot_rmse_distributions(result: RobustnessResult) -> Figure:
    """Violin plots with box plots inside: the RMSE distributions of every controller.

    Diverged samples are left out (their share is printed under each label). An axis whose
    values span more than a factor 30 is logarithmic.
    """
    labels = list(result.controllers)
    fig = new_figure((4.2 * len(RMSE_PANELS), 4.6))
    axes = fig.subplots(1, len(RMSE_PANELS))
    ticks = [
        f"{label}\n{100 * result.summary[label]['share_diverged']:.0f} % diverged"
        if result.diverged[label].any()
        else label
        for label in labels
    ]
    for ax, (key, ylabel, scale) in zip(axes, RMSE_PANELS, strict=True):
        data = [scale * result.metrics[label][key][~result.diverged[label]] for label in labels]
        positions = [k + 1 for k, d in enumerate(data) if d.size]
        shown = [d for d in data if d.size]
        if shown:
            values = np.concatenate(shown)
            positive = values[values > 0]
            if positive.size and positive.max() > 30 * positive.min():
                ax.set_yscale("log")
            if all(d.size > 1 and np.ptp(d) > 0 for d in shown):
                parts = ax.violinplot(shown, positions=positions, showextrema=False, widths=0.8)
                for body in parts["bodies"]:
                    body.set_alpha(0.35)
            ax.boxplot(
                shown,
                positions=positions,
                widths=0.25,
                whis=(5, 95),
                showfliers=True,
                flierprops={"markersize": 3, "alpha": 0.6},
                medianprops={"color": "black"},
            )
        ax.set_xticks(range(1, len(labels) + 1), ticks)
        ax.set_ylabel(ylabel)
        ax.grid(True, axis="y", alpha=0.3, which="both")
    fig.suptitle(
        f"{result.samples} perturbed plants per controller "
        "(box: quartiles, whiskers: 5th–95th percentile)"
    )
    fig.tight_layout()
    return fig


def plot_sensitivity(
    result: RobustnessResult,
    fields: Sequence[str] = ("mass", "friction_linear"),
    metric: str = "position_rmse",
    strongest: bool = True,
) -> Figure | None:
    """Scatter of a metric against the relative deviation of plant parameters.

    Diverged samples are left out. Each legend entry gives the controller's Spearman rank
    correlation ρ with that parameter (:meth:`RobustnessResult.sensitivity`).

    Parameters
    ----------
    result : RobustnessResult
    fields : sequence of str
        Varied fields to plot against (one panel each); fields that were not varied are
        skipped.
    metric : str
        Metric on the vertical axis (position RMSE [cm] by default).
    strongest : bool
        Add a panel for the varied field with the largest ``|ρ|`` over the controllers if it
        is not among ``fields``.

    Returns
    -------
    Figure or None
        ``None`` when no field was varied.
    """
    rho = result.sensitivity(metric)
    varied = [f for f in result.factors if f != "backemf_constant"]
    chosen = [f for f in fields if f in varied]
    if strongest and varied:

        def strength(name: str) -> float:
            return max(abs(rho[label][name] or 0.0) for label in result.controllers)

        best = max(varied, key=strength)
        if best not in chosen:
            chosen.append(best)
    if not chosen:
        return None
    scale, unit = (100.0, "cm") if metric.startswith("position") else (1.0, "")
    fig = new_figure((5.2 * len(chosen), 4.4))
    axes = fig.subplots(1, len(chosen), squeeze=False)
    for ax, name in zip(axes[0], chosen, strict=True):
        deviation = 100.0 * (result.factors[name] - 1.0)
        for label in result.controllers:
            ok = ~result.diverged[label]
            r = rho[label][name]
            text = f"{label} (ρ = {r:+.2f})" if r is not None else label
            ax.scatter(deviation[ok], scale * result.metrics[label][metric][ok], s=9, label=text)
        ax.set_xlabel(f"{name} deviation from nominal [%]")
        ax.set_ylabel(f"{metric.replace('_', ' ')}" + (f" [{unit}]" if unit else ""))
        ax.grid(True, alpha=0.3, which="both")
        ax.legend(markerscale=2, fontsize="small")
    values = np.concatenate(
        [result.metrics[label][metric][~result.diverged[label]] for label in result.controllers]
    )
    positive = values[values > 0]
    if positive.size and positive.max() > 30 * positive.min():
        for ax in axes[0]:
            ax.set_yscale("log")
    fig.suptitle("Sensitivity to the plant parameters (ρ: Spearman rank correlation)")
    fig.tight_layout()
    return fig


def plot_worst_paths(runs: Mapping[str, SimResult], result: RobustnessResult) -> Figure:
    """x–y paths of each controller's worst sample against the reference.

    Parameters
    ----------
    runs : mapping of str to SimResult
        Label -> one-member rerun of its worst sample
        (:meth:`RobustnessResult.simulate_sample`).
    result : RobustnessResult
    """
    labelled = {
        f"{label} (sample {result.worst_sample[label]})": run for label, run in runs.items()
    }
    return plot_path(labelled, title="Worst sample of each controller")
