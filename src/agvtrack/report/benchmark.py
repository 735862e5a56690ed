"""Figures and HTML report of ``agvtrack benchmark`` (matplotlib's object API, no pyplot).

- accuracy against effort: each controller's median position RMSE over every evaluation run
  against its mean voltage total variation per second;
- per-scenario bars of the mean position RMSE with 95 % t-intervals;
- path overlays: the reference and seed 0 of every controller, one panel per scenario;
- error bands: position error against time, mean and min–max over the seeds.

A position-selected baseline (``lqr_pos``, …) has its baseline's colour, drawn dashed, hatched
or hollow, so eleven controllers stay apart with ten colours.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from agvtrack.io import atomic_write_bytes
from agvtrack.report.figures import _legend_below

__all__ = [
    "plot_accuracy_effort",
    "plot_error_bands",
    "plot_paths",
    "plot_scenario_bars",
    "write_benchmark_report",
]


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    return atomic_write_bytes(path, buffer.getvalue())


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


def plot_accuracy_effort(result: Any) -> Figure:
    """Median position RMSE (all runs) against mean voltage total variation per second."""
    fig = Figure(figsize=(5.5, 4.0))
    ax = fig.add_subplot(1, 1, 1)
    styles = _styles(result.controllers)
    for label in result.controllers:
        rmse = np.concatenate(
            [result.metrics[s.name][label]["position_rmse"] for s in result.suite]
        )
        tv = np.concatenate(
            [result.metrics[s.name][label]["voltage_tv_per_s"] for s in result.suite]
        )
        # a legend, not annotations: controllers of similar accuracy and effort overlap
        color, variant = styles[label]["color"], styles[label]["variant"]
        ax.scatter(
            [np.mean(tv)],
            [np.median(rmse)],
            s=40,
            label=label,
            facecolors="none" if variant else color,
            edgecolors=color,
            linewidths=1.5,
        )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.set_xlabel("voltage total variation [V/s] (mean over runs)")
    ax.set_ylabel("position RMSE [m] (median over runs)")
    ax.set_title("Accuracy against effort")
    ax.grid(True, alpha=0.3)
    return fig


def plot_scenario_bars(board: Mapping[str, Any], metric: str = "position_rmse") -> Figure:
    """Mean ``metric`` per scenario and controller with 95 % t-interval error bars."""
    scenarios = list(board["scenarios"])
    labels = list(board["controllers"])
    fig = Figure(figsize=(max(6.0, 1.3 * len(scenarios)), 4.0))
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
            label=label,
            color=styles[label]["color"],
            hatch="///" if styles[label]["variant"] else None,
            edgecolor="white" if styles[label]["variant"] else None,
        )
    ax.set_xticks(x)
    ax.set_xticklabels(scenarios, rotation=30, ha="right")
    ax.set_yscale("log")
    ax.set_ylabel(f"{metric} [{board['units'][metric]}]")
    ax.set_title(f"{metric}: mean and 95 % interval per scenario")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))  # beside: hides no bar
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
        for label, s in series.items():
            ax.plot(
                s["xy"][0, :, 0],
                s["xy"][0, :, 1],
                lw=0.9,
                label=label,
                color=styles[label]["color"],
                ls="--" if styles[label]["variant"] else "-",
            )
        ax.set_title(scenario.name, fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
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
        ax.set_xlabel("t [s]")
    axes[0].set_ylabel("position error [m]")
    _legend_below(fig, axes[0])  # outside the panels: eleven entries would hide a path
    return fig


def write_benchmark_report(folder: Path, result: Any, board: Mapping[str, Any]) -> Path:
    """Write the four figures and ``report.html`` into ``folder``."""
    from agvtrack.report.html import Section, Table, format_number, write_report

    folder = Path(folder)
    figures = {
        "accuracy_effort.png": (plot_accuracy_effort(result), "Accuracy against effort."),
        "scenario_bars.png": (plot_scenario_bars(board), "Position RMSE per scenario."),
        "paths.png": (plot_paths(result), "Paths (seed 0) against the reference."),
        "error_bands.png": (plot_error_bands(result), "Position error: mean and min–max."),
    }
    for name, (fig, _) in figures.items():
        _save(fig, folder / name)
    labels = list(board["controllers"])
    headline = ["position_rmse", "heading_rmse", "voltage_tv_per_s", "compute_us", "diverged"]
    tables = []
    for scenario, entry in board["scenarios"].items():
        rows = []
        for label in labels:
            cells: list[object] = [label]
            for m in headline:
                st = entry["metrics"][label][m]
                half = st["half_width"]
                text = format_number(st["mean"])
                cells.append(text if half is None else f"{text} ± {format_number(half, 2)}")
            rows.append(cells)
        tables.append(
            Table(["controller", *(f"{m} [{board['units'][m]}]" for m in headline)], rows, scenario)
        )
    target_lines = [
        f"{key}: {'holds' if value['holds'] else 'MISSED'}"
        for key, value in board.get("targets", {}).items()
    ]
    sections = [
        Section(
            "Leaderboard",
            paragraphs=[
                "Mean ± 95 % t-interval half-width over the seeds of each evaluation scenario; "
                "leaderboard.md has every metric and the paired comparisons.",
                *target_lines,
            ],
            tables=tables,
        ),
        Section("Figures", figures=[(name, caption) for name, (_, caption) in figures.items()]),
    ]
    meta = {k: str(v) for k, v in board["info"].items() if k in ("command", "date", "machine")}
    return write_report(folder / "report.html", "Benchmark of trackers", sections, meta)
