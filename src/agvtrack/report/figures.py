"""Figures of closed-loop runs: paths, errors, coordinates against time, voltages.

Every function takes a mapping ``label -> SimResult`` so that one figure compares controllers
(the paper's Figures 11–13 overlay FOPID and NN), plots batch member ``member`` of each, and
returns a :class:`matplotlib.figure.Figure`. :func:`save_figure` writes a PNG atomically.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from agvtrack.io import atomic_write_bytes  # noqa: E402
from agvtrack.sim import SimResult  # noqa: E402

Results = Mapping[str, SimResult]
REFERENCE_STYLE = {"color": "black", "linestyle": "--", "linewidth": 1.2, "label": "desired"}


def save_figure(fig: Figure, path: str | Path, dpi: int = 120) -> Path:
    """Save ``fig`` as PNG to ``path`` atomically and close it."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return atomic_write_bytes(path, buffer.getvalue())


def _first(results: Results) -> SimResult:
    if not results:
        raise ValueError("results: expected at least one labelled SimResult")
    return next(iter(results.values()))


def plot_path(results: Results, member: int = 0, title: str = "Desired and actual paths") -> Figure:
    """x–y path of each run against the reference (the paper's Figure 11)."""
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    ref = _first(results).reference
    ax.plot(ref.x, ref.y, **REFERENCE_STYLE)
    for label, result in results.items():
        ax.plot(result.state[member, :, 0], result.state[member, :, 1], label=label)
    ax.plot(ref.x[0], ref.y[0], "ko", markersize=4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend()
    return fig


def plot_errors(results: Results, member: int = 0) -> Figure:
    """Speed and heading errors against time (the paper's Figures 12a and 12b)."""
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 6.0), sharex=True)
    for label, result in results.items():
        axes[0].plot(result.t, result.speed_error[member], label=label)
        axes[1].plot(result.t, result.heading_error[member], label=label)
    axes[0].set_ylabel("speed error $e_v$ [m/s]")
    axes[0].set_title("(a) velocity tracking error")
    axes[1].set_ylabel(r"heading error $e_\theta$ [rad]")
    axes[1].set_title("(b) orientation tracking error")
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend()
    return fig


def plot_coordinates(results: Results, member: int = 0) -> Figure:
    """X and Y against time, desired and actual (the paper's Figures 13a and 13b)."""
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 6.0), sharex=True)
    first = _first(results)
    for ax, index, name in ((axes[0], 0, "x"), (axes[1], 1, "y")):
        ax.plot(first.t, getattr(first.reference, name), **REFERENCE_STYLE)
        for label, result in results.items():
            ax.plot(result.t, result.state[member, :, index], label=label)
        ax.set_ylabel(f"{name} [m]")
        ax.grid(True, alpha=0.3)
        ax.legend()
    axes[0].set_title("(a) X-axis tracking")
    axes[1].set_title("(b) Y-axis tracking")
    axes[1].set_xlabel("time [s]")
    return fig


def plot_position_error(results: Results, member: int = 0) -> Figure:
    """Distance to the reference point and signed cross-track error against time."""
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 5.5), sharex=True)
    for label, result in results.items():
        axes[0].plot(result.t, 100 * result.position_error[member], label=label)
        axes[1].plot(result.t, 100 * result.cross_track[member], label=label)
    axes[0].set_ylabel("position error [cm]")
    axes[1].set_ylabel("cross-track error [cm]")
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend()
    return fig


def plot_voltages(results: Results, member: int = 0) -> Figure:
    """Right and left motor voltages against time."""
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 5.5), sharex=True)
    for label, result in results.items():
        axes[0].plot(result.t, result.voltages[member, :, 0], label=label)
        axes[1].plot(result.t, result.voltages[member, :, 1], label=label)
    axes[0].set_ylabel("$E_R$ [V]")
    axes[1].set_ylabel("$E_L$ [V]")
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend()
    return fig


RUN_FIGURES = {
    "path.png": plot_path,
    "errors.png": plot_errors,
    "coordinates.png": plot_coordinates,
    "position_error.png": plot_position_error,
    "voltages.png": plot_voltages,
}


def save_run_figures(results: Results, out_dir: str | Path, member: int = 0) -> list[Path]:
    """Write every figure of :data:`RUN_FIGURES` for ``results`` into ``out_dir``."""
    out_dir = Path(out_dir)
    return [
        save_figure(make(results, member), out_dir / name) for name, make in RUN_FIGURES.items()
    ]
