"""Writers of the run folders of ``simulate``, ``train`` and ``robustness``.

Each ``write_*_run`` fills a folder (the one a :class:`agvtrack.io.RunFolder` hands out) with
the run's data (versioned JSON/NPZ/CSV), figures and, where there is one, the HTML report.
Wall-clock times go to ``timings.json`` only, so two identical runs give identical result files.
"""

from __future__ import annotations

import platform
from pathlib import Path
from typing import Any

import numpy as np

from agvtrack.io import write_json

__all__ = [
    "SUMMARY_COLUMNS",
    "metrics_to_json",
    "save_tracker_training_figures",
    "training_split_summary",
    "write_robustness_run",
    "write_simulation_run",
    "write_training_run",
]

SUMMARY_COLUMNS = ("position_rmse", "heading_rmse", "speed_rmse")


def metrics_to_json(metrics: dict[str, np.ndarray]) -> dict[str, Any]:
    """Per-member metric arrays as JSON values: a number for one member, else a list."""
    return {k: (v.item() if v.size == 1 else v.tolist()) for k, v in metrics.items()}


def write_simulation_run(folder: Path, result: Any, config: dict[str, Any], label: str) -> None:
    """``timeseries.csv``, ``metrics.json``, ``config.json`` and the run figures."""
    from agvtrack.report.figures import save_run_figures

    result.to_csv(folder / "timeseries.csv")
    metrics = metrics_to_json(result.metrics())
    write_json(folder / "metrics.json", {"metrics": metrics}, kind="metrics")
    write_json(folder / "config.json", {"config": config}, kind="run_config")
    save_run_figures({label: result}, folder)


def training_split_summary(net: Any, record: Any, X: np.ndarray, Y: np.ndarray) -> dict[str, Any]:
    """Samples, MSE (original target units²) and R of the returned network per split."""
    outputs = np.asarray(net(X), dtype=float).reshape(Y.shape)
    out: dict[str, Any] = {}
    for name, idx in (
        ("training", record.train_ind),
        ("validation", record.val_ind),
        ("test", record.test_ind),
    ):
        idx = np.asarray(idx, dtype=int)
        if idx.size == 0:
            continue
        err = Y[idx] - outputs[idx]
        from agvtrack.report.training_plots import regression_stats  # matplotlib

        r, _, _ = regression_stats(Y[idx], outputs[idx])
        out[name] = {"samples": int(idx.size), "mse": float(np.mean(err * err)), "R": r}
    return out


def write_training_run(
    folder: Path,
    net: Any,
    record: Any,
    X: np.ndarray,
    Y: np.ndarray,
    summary: dict[str, Any],
) -> None:
    """``network.json`` and ``record.json`` (no times), ``timings.json``, ``summary.json``, figures.

    The per-epoch times of the record [s since the start] go to ``timings.json``.
    """
    from agvtrack.report.training_plots import save_training_figures

    # the record (with its per-epoch times) goes to record.json and timings.json, not here
    net.save(folder / "network.json", include_record=False)
    document = record.to_dict()
    epoch_time = document.pop("time", None)
    write_json(folder / "record.json", {"record": document}, kind="training_record")
    write_json(folder / "timings.json", {"epoch_time": epoch_time}, kind="timings")
    write_json(folder / "summary.json", summary, kind="training_summary")
    save_training_figures(net, record, X, Y, folder)


def save_tracker_training_figures(result: Any, folder: Path) -> list[Path]:
    """The training figures of ``train-tracker``, into ``folder``.

    Stage 1's four figures as ``train`` writes them (``imitation_performance.png``,
    ``imitation_training_state.png``, ``imitation_regression.png``,
    ``imitation_error_histogram.png``: targets in units of the network's output scale) when
    stage 1 trained the network, and ``closed_loop_lm.png`` (stage 2's costs per iteration)
    when stage 2 ran.

    Parameters
    ----------
    result : agvtrack.experiments.tracker.TrackerTrainingResult
    folder : Path
    """
    from agvtrack.control.nn_tracker import OUTPUT_SCALE
    from agvtrack.report.figures import save_figure
    from agvtrack.report.training_plots import plot_closed_loop_history, save_training_figures

    written: list[Path] = []
    if result.imitation_fit is not None:
        net, record, X, Y = result.imitation_fit
        unit = f"{OUTPUT_SCALE:g} V"
        written += save_training_figures(net, record, X, Y, folder, "imitation_", unit=unit)
    history = result.closed_loop.get("history", [])
    if len(history) > 1:
        written.append(
            save_figure(plot_closed_loop_history(history), folder / "closed_loop_lm.png")
        )
    return written


def write_robustness_run(
    folder: Path, result: Any, wall_time: float, scheduler: str | None
) -> None:
    """Write robustness.json, samples.npz, timings.json, the figures and report.html."""
    from agvtrack.io import write_json, write_npz
    from agvtrack.report.figures import save_figure
    from agvtrack.report.html import Section, Table, format_number, write_report
    from agvtrack.report.robustness_plots import (
        plot_rmse_distributions,
        plot_sensitivity,
        plot_worst_paths,
    )

    write_json(folder / "robustness.json", result.to_json(), kind="robustness")
    write_npz(folder / "samples.npz", result.sample_arrays(), kind="robustness_samples")
    write_json(
        folder / "timings.json",
        {"wall_time": wall_time, "scheduler": scheduler or "in-process"},
        kind="timings",
    )
    figures = [("robustness_rmse.png", "RMSE distributions over the samples")]
    save_figure(plot_rmse_distributions(result), folder / "robustness_rmse.png")
    sensitivity = plot_sensitivity(result)
    if sensitivity is not None:
        save_figure(sensitivity, folder / "robustness_sensitivity.png")
        figures.append(("robustness_sensitivity.png", "position RMSE against plant deviations"))
    worst = {
        label: result.simulate_sample(label, result.worst_sample[label])
        for label in result.controllers
    }
    save_figure(plot_worst_paths(worst, result), folder / "robustness_worst_paths.png")
    figures.append(("robustness_worst_paths.png", "x–y path of each controller's worst sample"))

    header = ["controller"]
    for key in SUMMARY_COLUMNS:
        header += [f"{key} median", f"{key} p05", f"{key} p95", f"{key} worst"]
    header.append("diverged")
    rows = []
    for label in result.controllers:
        s = result.summary[label]
        row: list[object] = [label]
        for key in SUMMARY_COLUMNS:
            row += [s[key][stat] for stat in ("median", "p05", "p95", "worst")]
        row.append(f"{100 * s['share_diverged']:.1f} %")
        rows.append(row)
    from agvtrack.metrics import SUMMARY_KEYS

    full_rows = [
        [
            label,
            key,
            *(result.summary[label][key][stat] for stat in ("median", "p05", "p95", "worst")),
        ]
        for label in result.controllers
        for key in SUMMARY_KEYS
    ]
    settings = result.settings
    varied = ", ".join(f"{k} ±{100 * w:g} %" for k, w in settings["variations"].items()) or "none"
    sections = [
        Section(
            "Study",
            paragraphs=[
                f"{settings['samples']} samples (seed {settings['seed']}) on "
                f"{result.reference.name}, {settings['duration']:g} s, dt {settings['dt']:g} s, "
                f"voltage limit {format_number(settings['voltage_limit'])} V.",
                f"Varied uniformly around the nominal plant: {varied}"
                + (
                    " (backemf_constant follows torque_constant)."
                    if "torque_constant" in settings["variations"]
                    else "."
                ),
                f"Initial pose offset std [m, m, rad]: {settings['pose_offset_std']}; "
                f"sensor noise std per state: {settings['measurement_noise']}.",
                "Every controller meets the same samples. Model-based controllers (kanayama) "
                "use the nominal model.",
                f"Wall time {wall_time:.1f} s ({scheduler or 'in-process'}).",
            ],
        ),
        Section(
            "Summary",
            paragraphs=["Statistics over the samples that did not diverge; units m, rad, m/s."],
            tables=[Table(header, rows)],
            figures=figures,
        ),
        Section(
            "Every metric",
            tables=[Table(["controller", "metric", "median", "p05", "p95", "worst"], full_rows)],
        ),
    ]
    meta = {"python": platform.python_version(), "machine": platform.machine()}
    write_report(folder / "report.html", "Robustness study", sections, meta)
