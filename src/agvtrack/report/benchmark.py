"""Figures and HTML report of ``agvtrack benchmark`` (matplotlib's object API, no pyplot).

- accuracy against effort: each controller's median position RMSE over every evaluation run
  against its mean voltage total variation per second, the pooled Pareto front (accuracy,
  voltage variation, compute per second) ringed;
- per-scenario bars of the mean position RMSE with 95 % t-intervals;
- path overlays: the reference and seed 0 of every controller, one panel per scenario;
- error bands: position error against time, mean and min–max over the seeds.

A position-selected baseline (``lqr_pos``, …) has its baseline's colour, drawn dashed, hatched
or hollow, so eleven controllers stay apart with ten colours.

The report's tables show lengths in mm, angles in mrad and shares in %, numbers to three
significant digits without exponents; a value below the last digit shown is written 0.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import LogFormatterSciNotation

from agvtrack.experiments.benchmark import (
    METRIC_LABELS,
    QUICK_NOTE,
    format_value,
    target_sentence,
    target_status,
)
from agvtrack.report.figures import (
    _legend_below,
    coincidence_labels,
    readable_log_ticks,
    readable_number,
    save_figure,
)

__all__ = [
    "format_statistic",
    "format_value",
    "plot_accuracy_effort",
    "plot_error_bands",
    "plot_paths",
    "plot_scenario_bars",
    "write_benchmark_report",
]


def _save(fig: Figure, path: Path) -> Path:
    return save_figure(fig, path, dpi=110)


def _grid(count: int, width: float = 3.6) -> tuple[Figure, list[Any]]:
    cols = min(4, count)
    rows = -(-count // cols)
    fig = Figure(figsize=(width * cols, 3.0 * rows), layout="constrained")
    axes = [fig.add_subplot(rows, cols, k + 1) for k in range(count)]
    return fig, axes


def _styles(labels: Any) -> dict[str, dict[str, Any]]:
    """Colour per controller (a position-selected one takes its baseline's) and a variant flag."""
    from matplotlib import colormaps

    from agvtrack.experiments.benchmark import POSITION_SELECTED

    labels = list(labels)
    bases = list(dict.fromkeys(POSITION_SELECTED.get(label, label) for label in labels))
    palette = colormaps["tab10" if len(bases) <= 10 else "tab20"].colors
    return {
        label: {
            "color": palette[bases.index(POSITION_SELECTED.get(label, label)) % len(palette)],
            "variant": label in POSITION_SELECTED,
        }
        for label in labels
    }


class _PlainLogFormatter(LogFormatterSciNotation):
    """Log-axis labels as plain numbers (``format_value``) on the ticks matplotlib labels."""

    def __call__(self, x: float, pos: int | None = None) -> str:
        return format_value(x) if super().__call__(x, pos) else ""


class _ScaledLogFormatter(LogFormatterSciNotation):
    """Log-axis labels of values in one unit written in another (``factor`` times them)."""

    def __init__(self, factor: float, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.factor = factor

    def __call__(self, x: float, pos: int | None = None) -> str:
        return readable_number(x * self.factor) if super().__call__(x, pos) else ""


def plot_accuracy_effort(result: Any) -> Figure:
    """Median position RMSE (all runs) against mean voltage total variation per second.

    The controllers on the pooled Pareto front of the leaderboard (position RMSE, voltage
    variation and compute per second, :func:`agvtrack.experiments.benchmark.pareto_front`) are
    ringed; a controller off the front is beaten on all three by one on it.
    """
    from agvtrack.experiments.benchmark import pareto_front, pooled_objectives

    fig = Figure(figsize=(6.4, 4.6))
    ax = fig.add_subplot(1, 1, 1)
    styles = _styles(result.controllers)
    points = {label: pooled_objectives(result, label) for label in result.controllers}
    front = pareto_front({label: list(p.values()) for label, p in points.items()})
    for label, point in points.items():
        # a legend, not annotations: controllers of similar accuracy and effort overlap
        color, variant = styles[label]["color"], styles[label]["variant"]
        ax.scatter(
            [point["voltage_tv_per_s"]],
            [1e3 * point["position_rmse"]],
            s=40,
            label=label,
            facecolors="none" if variant else color,
            edgecolors=color,
            linewidths=1.5,
            zorder=3,
        )
    ax.scatter(
        [points[label]["voltage_tv_per_s"] for label in front],
        [1e3 * points[label]["position_rmse"] for label in front],
        s=190,
        facecolors="none",
        edgecolors="black",
        linewidths=1.2,
        label="Pareto front (RMSE, V/s, compute/s)",
        zorder=2,
    )
    ax.set_xscale("log")
    ax.set_yscale("log")
    for axis in (ax.xaxis, ax.yaxis):  # 30, 60, 100 rather than 3 × 10¹, 6 × 10¹, 10²
        axis.set_major_formatter(_PlainLogFormatter())
        axis.set_minor_formatter(_PlainLogFormatter(labelOnlyBase=False))
    ax.tick_params(which="both", labelsize=9)
    ax.legend(fontsize=9, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    ax.set_xlabel("voltage total variation [V/s] (mean over runs)", fontsize=10)
    ax.set_ylabel("position RMSE [mm] (median over runs)", fontsize=10)
    ax.set_title("Accuracy against voltage variation", fontsize=11)
    ax.grid(True, alpha=0.3)
    return fig


def plot_scenario_bars(board: Mapping[str, Any], metric: str = "position_rmse") -> Figure:
    """Mean ``metric`` per scenario and controller with 95 % t-interval error bars."""
    scenarios = list(board["scenarios"])
    labels = list(board["controllers"])
    fig = Figure(figsize=(min(11.0, max(6.0, 0.65 * len(scenarios))), 4.0))
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / len(labels)
    x = np.arange(len(scenarios))
    styles = _styles(labels)
    for k, label in enumerate(labels):
        stats = [board["scenarios"][s]["metrics"][label][metric] for s in scenarios]
        means = np.array([st["mean"] for st in stats])
        half = np.array([st["half_width"] or 0.0 for st in stats])
        ax.bar(
            x + (k - (len(labels) - 1) / 2) * width,
            means,
            width,
            yerr=half,
            error_kw={"elinewidth": 0.6, "ecolor": "0.35"},  # thin: many bars side by side
            label=label,
            color=styles[label]["color"],
            hatch="///" if styles[label]["variant"] else None,
            edgecolor="white" if styles[label]["variant"] else None,
        )
    ax.set_xticks(x)
    ax.set_xticklabels(scenarios, rotation=30, ha="right")
    ax.set_yscale("log")
    shown, factor = _DISPLAY_UNITS.get(board["units"][metric], (board["units"][metric], 1.0))
    # the axis in the tables' unit (mm rather than m): scale the tick labels, not the bars
    ax.yaxis.set_major_formatter(_ScaledLogFormatter(factor))
    ax.yaxis.set_minor_formatter(_ScaledLogFormatter(factor, labelOnlyBase=False))
    name = _HEADERS.get(metric, METRIC_LABELS.get(metric, metric))
    ax.set_ylabel(f"{name} [{shown}]")
    ax.set_title(f"{name}: mean and 95 % interval per scenario")
    ax.legend(fontsize=9, loc="upper left", bbox_to_anchor=(1.0, 1.0))  # beside: hides no bar
    return fig


def plot_paths(result: Any) -> Figure:
    """Reference and seed-0 paths of every controller, one panel per scenario."""
    fig, axes = _grid(len(result.suite))
    for ax, scenario in zip(axes, result.suite, strict=True):
        series = result.series[scenario.name]
        first = next(iter(series.values()))
        ref = first["reference_xy"]
        ax.plot(ref[:, 0], ref[:, 1], "k:", lw=1.2, label="reference")
        styles = _styles(series)
        # a path on top of an earlier one says so in the legend ("lqr_pos (= lqr)")
        labels = coincidence_labels({k: s["xy"][0].ravel() for k, s in series.items()})
        for label, s in series.items():
            ax.plot(
                s["xy"][0, :, 0],
                s["xy"][0, :, 1],
                lw=1.2,
                label=labels[label],
                color=styles[label]["color"],
                ls="--" if styles[label]["variant"] else "-",
            )
        ax.set_title(scenario.name, fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]", fontsize=9)
        ax.set_ylabel("y [m]", fontsize=9)
        ax.grid(True, alpha=0.3)
    _legend_below(fig, axes[0])  # outside the panels: eleven entries would hide a path
    return fig


def plot_error_bands(result: Any) -> Figure:
    """Position error against time: mean (line) and min–max over seeds (band)."""
    fig, axes = _grid(len(result.suite))
    for ax, scenario in zip(axes, result.suite, strict=True):
        styles = _styles(result.series[scenario.name])
        for label, s in result.series[scenario.name].items():
            e = s["position_error"]
            color, variant = styles[label]["color"], styles[label]["variant"]
            ls = "--" if variant else "-"
            ax.plot(s["t"], e.mean(axis=0), lw=1.0, label=label, color=color, ls=ls)
            ax.fill_between(s["t"], e.min(axis=0), e.max(axis=0), alpha=0.15, color=color)
        ax.set_yscale("log")
        ax.set_title(scenario.name, fontsize=9)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("position error [m]")
        readable_log_ticks(ax)
        ax.grid(True, which="major", alpha=0.3)
    _legend_below(fig, axes[0])  # outside the panels: eleven entries would hide a path
    return fig


#: How the report's tables show a unit: the unit shown and the factor to it.
_DISPLAY_UNITS: dict[str, tuple[str, float]] = {
    "m": ("mm", 1e3),
    "rad": ("mrad", 1e3),
    "m/s": ("mm/s", 1e3),
    "1": ("%", 1e2),
    "µs/s": ("ms/s", 1e-3),
}
#: Column headers of the report's scenario tables (the leaderboard's metric names otherwise).
_HEADERS: dict[str, str] = {
    "position_rmse": "position RMSE",
    "late_position_rmse": "late RMSE",
    "max_position_error": "max error",
    "recovery_time": "recovery",
    "heading_rmse": "heading RMSE",
    "voltage_tv_per_s": "voltage variation",
    "compute_us": "compute per step",
    "compute_per_second_us": "compute per second",
    "diverged": "diverged",
}
#: The metrics of the report's scenario tables (leaderboard.md has every metric).
REPORT_METRICS: tuple[str, ...] = tuple(_HEADERS)


def format_statistic(statistic: Mapping[str, Any], unit: str) -> tuple[str, str]:
    """A leaderboard statistic as ``mean ± half-width`` in the unit the report shows.

    Parameters
    ----------
    statistic : mapping
        :func:`agvtrack.stats.mean_ci` output (``mean``, ``half_width``).
    unit : str
        The metric's unit in the leaderboard (``"m"``, ``"rad"``, ``"1"``, …).

    Returns
    -------
    text, unit : str
        The cell (the half-width left out when it shows as 0 or there is none) and the unit
        shown (``"mm"`` for ``"m"``, ``"%"`` for ``"1"``, …).
    """
    shown, factor = _DISPLAY_UNITS.get(unit, (unit, 1.0))
    text = format_value(statistic["mean"] * factor)
    half = statistic.get("half_width")
    if half is not None and format_value(half * factor) != "0":
        text += f" ± {format_value(half * factor)}"
    return text, shown


def _scenario_table(name: str, entry: Mapping[str, Any], board: Mapping[str, Any]) -> Any:
    from agvtrack.report.html import Table

    front = entry.get("pareto_front")
    metrics = [m for m in REPORT_METRICS if m in board["units"]]
    units = {m: format_statistic({"mean": 0.0}, board["units"][m])[1] for m in metrics}
    headers = []
    for m in metrics:
        header = _HEADERS[m]
        if m == "late_position_rmse" and "late_window_start" in entry:
            header += f" from {entry['late_window_start']:g} s"
        headers.append(f"{header} [{units[m]}]")
    rows = []
    for label, values in entry["metrics"].items():
        cells: list[object] = [label]
        cells += [format_statistic(values[m], board["units"][m])[0] for m in metrics]
        if front is not None:
            cells.append("●" if label in front else "")
        rows.append(cells)
    header = ["controller", *headers, *([] if front is None else ["Pareto front"])]
    best = {
        (row, 1 + column)
        for column, m in enumerate(metrics)
        for row in _best_rows(
            [values[m]["mean"] for values in entry["metrics"].values()], rows, 1 + column
        )
    }
    return Table(header, rows, name, emphasis=best)


def _best_rows(
    means: Sequence[float | None], rows: Sequence[Sequence[object]], column: int
) -> list[int]:
    """The rows holding a column's best (lowest) mean, as shown: every row whose cell shows
    the same mean as the lowest; none when every row shows the same (nothing to pick)."""
    finite = [(m, k) for k, m in enumerate(means) if m is not None and math.isfinite(m)]
    if not finite:
        return []
    lowest = min(finite)[1]

    def shown(k: int) -> str:
        return str(rows[k][column]).split(" ± ")[0]

    marked = [k for _, k in finite if shown(k) == shown(lowest)]
    return [] if len(marked) == len(rows) else marked


def _targets_table(rows: Sequence[Mapping[str, Any]], tracker: str) -> Any:
    from agvtrack.report.html import Table

    sense = {"<=": "≤", ">=": "≥"}
    cells = [
        [
            row["target"],
            format_value(row["measured"]),
            f"{sense[row['sense']]} {format_value(row['threshold'])}",
            target_status(row["holds"]),
        ]
        for row in rows
    ]
    return Table(
        ["target", "measured", "threshold", "status"],
        cells,
        f"Targets of the learned tracker ({tracker}) on this suite",
    )


def _headline_targets_table(targets: Mapping[str, Mapping[str, Any]], headline: str) -> Any:
    from agvtrack.report.html import Table

    rows = [
        [*target_sentence(key, value, headline), target_status(value["holds"])]
        for key, value in targets.items()
    ]
    return Table(["target", "measured", "status"], rows, f"Headline targets of {headline}")


def write_benchmark_report(folder: Path, result: Any, board: Mapping[str, Any]) -> Path:
    """Write the four figures and ``report.html`` into ``folder``."""
    from agvtrack.report.html import Section, write_report

    folder = Path(folder)
    figures = {
        "accuracy_effort.png": (
            plot_accuracy_effort(result),
            "Accuracy against voltage variation; ringed: the Pareto front.",
        ),
        "scenario_bars.png": (plot_scenario_bars(board), "Position RMSE per scenario."),
        "paths.png": (plot_paths(result), "Paths (seed 0) against the reference."),
        "error_bands.png": (plot_error_bands(result), "Position error: mean and min–max."),
    }
    for name, (fig, _) in figures.items():
        _save(fig, folder / name)
    tables = [_scenario_table(name, entry, board) for name, entry in board["scenarios"].items()]
    quick = bool(board["info"].get("quick"))
    quick_note = [QUICK_NOTE] if quick else []
    front = board.get("pareto_front")
    front_lines = []
    if front:
        front_lines.append(
            "Pareto front: the controllers no other beats on position RMSE, voltage variation "
            "and compute per second together (● per scenario on the means; over every run: "
            f"{', '.join(front['pooled'])})."
        )
    sections = [
        Section(
            "Leaderboard",
            paragraphs=[
                "Mean ± 95 % t-interval half-width over the seeds of each evaluation scenario; "
                "late RMSE: over the late window; recovery: the time after which the position "
                "error stays within 2 cm (the run's end if it never does); compute per second: "
                "per step at the controller's own rate. leaderboard.md has every metric and "
                "the paired comparisons. Bold: the best (lowest) mean of each column, every "
                "controller that shows it.",
                *quick_note,
                *front_lines,
            ],
            tables=tables,
        ),
        Section("Figures", figures=[(name, caption) for name, (_, caption) in figures.items()]),
    ]
    target_tables = []
    if board.get("targets"):
        target_tables.append(_headline_targets_table(board["targets"], board["headline"]))
    if board.get("tracker_targets"):
        target_tables.append(_targets_table(board["tracker_targets"], board["headline"]))
    if target_tables:
        sections.insert(
            1,
            Section(
                "Targets of the learned tracker",
                paragraphs=[
                    *quick_note,
                    "Each target measured on this run's suite and controllers; not measured: "
                    "the controllers or scenarios it compares with were not raced.",
                ],
                tables=target_tables,
            ),
        )
    meta = {k: str(v) for k, v in board["info"].items() if k in ("command", "date", "machine")}
    return write_report(folder / "report.html", "Benchmark of trackers", sections, meta)
