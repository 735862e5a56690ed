"""The run folder of ``agvtrack reproduce``: data files, figures and ``report.html``.

:func:`write_outputs` takes an :class:`agvtrack.experiments.paper.ExperimentResult` and writes
metrics, networks, time series (CSV and :meth:`SimResult.save` NPZ), teacher data, the paper's
Figures 7–13 for our system and the HTML report. Units in the report: position errors in cm,
coordinates in m, heading in rad, speed in m/s, voltages in V, training MSE in V².
"""

from __future__ import annotations

import platform
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.figure import Figure

from agvtrack.report.figures import Beside, new_figure, readable_log_ticks, start_beside

if TYPE_CHECKING:
    from agvtrack.experiments.paper import ExperimentResult, TrainedNetwork

__all__ = [
    "METRIC_COLUMNS",
    "OVERLAY",
    "metric_table",
    "plot_closed_loop_cost",
    "plot_online",
    "write_outputs",
]

#: Controllers overlaid in the closed-loop figures.
OVERLAY = ("fopid", "nn", "nn_online", "nn_closed_loop", "kanayama")
#: The position-aware trackers reproduce may add (agvtrack.experiments.paper.BASELINES).
BASELINES = ("nn_tracker", "lqr", "pure_pursuit", "nmpc")
#: metric key -> (column header with unit, factor from the stored SI value to that unit).
METRIC_COLUMNS: dict[str, tuple[str, float]] = {
    "heading_rmse": ("heading RMSE [rad]", 1.0),
    "heading_iae": ("heading IAE [rad·s]", 1.0),
    "speed_rmse": ("speed RMSE [m/s]", 1.0),
    "speed_iae": ("speed IAE [m]", 1.0),
    "position_rmse": ("position RMSE [cm]", 100.0),
    "position_final": ("final position error [cm]", 100.0),
    "control_energy": ("control effort ∫E² [V²·s]", 1.0),
    "peak_voltage": ("peak |E| [V]", 1.0),
}


def plot_online(log: dict[str, np.ndarray]) -> Figure:
    """Online LM: the window MSE [V²] before and after each update, per loop, against time."""
    fig = new_figure((7.5, 5.5), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    for ax, loop in zip(axes, ("heading", "speed"), strict=True):
        ax.semilogy(log["t"], log[f"{loop}_mse_before"][:, 0], "-", label="before update")
        ax.semilogy(log["t"], log[f"{loop}_mse_after"][:, 0], "--", label="after update")
        readable_log_ticks(ax)
        ax.set_ylabel(f"{loop} window MSE [V²]")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=2)
    return fig


def plot_closed_loop_cost(cost: list[float]) -> Figure:
    """Closed-loop LM: the cost ``½‖r‖²`` (dimensionless, weighted residuals) per iteration."""
    fig = new_figure((6.0, 4.0), layout="constrained")
    ax = fig.subplots()
    ax.semilogy(np.arange(len(cost)), cost, "o-")
    readable_log_ticks(ax)
    ax.set_xlabel("LM iteration")
    ax.set_ylabel("½‖r‖² (weighted residuals)")
    ax.set_xticks(np.arange(len(cost)))
    ax.set_title("Closed-loop LM on the tracking residuals")
    ax.grid(True, alpha=0.3)
    return fig


def metric_table(rows: dict[str, dict[str, Any]], first: str, caption: str):  # noqa: ANN201
    """A :class:`~agvtrack.report.html.Table` of tracking metrics in the units of
    :data:`METRIC_COLUMNS`, one row per ``name -> metrics`` entry."""
    from agvtrack.report.html import Table

    body = [
        [
            name,
            *(values[key] * scale for key, (_, scale) in METRIC_COLUMNS.items()),
            "yes" if values["diverged"] else "no",
        ]
        for name, values in rows.items()
    ]
    header = [first, *(label for label, _ in METRIC_COLUMNS.values()), "diverged"]
    return Table(header, body, caption)


def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("agvtrack", "numpy", "scipy", "matplotlib", "pydantic", "typer", "rich"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def _online_table(online: dict[str, Any], caption: str):  # noqa: ANN202
    from agvtrack.report.html import Table

    rows = [
        [
            loop,
            100.0 * online[loop]["accepted_fraction"],
            online[loop]["window_mse_first"],
            online[loop]["window_mse_median"],
            online[loop]["window_mse_last"],
        ]
        for loop in ("heading", "speed")
        if loop in online
    ]
    header = [
        "loop",
        "accepted steps [%]",
        "window MSE, first [V²]",
        "window MSE, median [V²]",
        "window MSE, last [V²]",
    ]
    return Table(header, rows, f"{caption}: {online.get('updates', 0)} updates")


def _closed_loop_table(closed: dict[str, Any]):  # noqa: ANN202
    from agvtrack.report.html import Table

    if not closed.get("enabled"):
        return Table(["setting", "value"], [["enabled", "no"]], "Closed-loop LM")
    cost = closed.get("cost") or [float("nan")]
    weights = closed.get("weights", {})
    rows = [
        ["LM iterations", closed.get("iterations")],
        ["residual evaluations", closed.get("nfev")],
        ["closed-loop simulations", closed.get("simulations")],
        ["simulated members (finite differences included)", closed.get("simulated_members")],
        ["diverged members", closed.get("diverged_members")],
        ["network parameters", closed.get("n_params")],
        ["cost ½‖r‖², first", cost[0]],
        ["cost ½‖r‖², last", cost[-1]],
        *([f"weight of the {k} residual", v] for k, v in weights.items()),
        ["stop", closed.get("message")],
    ]
    return Table(["closed-loop LM", "value"], rows, "Closed-loop LM on the tracking residuals")


#: Units of the configuration fields whose description gives none.
_CONFIG_UNITS = {"dt": "s", "data.offset_scale": "m, m, rad", "training.goal": "V²"}


def _setting_text(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, list | tuple):
        return ", ".join(_setting_text(v) for v in value) or "none"
    if isinstance(value, float):  # every digit of the setting, a power of ten written out
        from agvtrack.report.html import format_number

        digits = repr(value).split("e")[0].replace("-", "").replace(".", "").strip("0")
        return format_number(value, digits=max(1, len(digits)))
    return str(value)


def config_rows(model: Any, prefix: str = "") -> list[list[str]]:
    """The fields of a pydantic settings model as ``[setting, value, unit, meaning]`` rows.

    Nested models give dotted names (``data.duration``); the unit and meaning come from each
    field's description (``"simulated time per member [s]"``) or :data:`_CONFIG_UNITS`.
    """
    from pydantic import BaseModel

    rows: list[list[str]] = []
    for name, info in type(model).model_fields.items():
        value = getattr(model, name)
        key = f"{prefix}{name}"
        if isinstance(value, BaseModel):
            rows += config_rows(value, f"{key}.")
            continue
        description = info.description or ""
        unit = re.search(r"\[([^\]]+)\]", description)
        meaning = re.sub(r"\s*\[[^\]]+\]", "", description).strip()
        rows.append(
            [
                key,
                _setting_text(value),
                unit.group(1) if unit else _CONFIG_UNITS.get(key, ""),
                meaning,
            ]
        )
    return rows


def _save(make: Callable[[], Figure], path: Path) -> None:
    from agvtrack.report.figures import save_figure

    save_figure(make(), path)


def _write_data(result: ExperimentResult, folder: Path) -> None:
    """Metrics, configuration, networks, time series, teacher data and the online log."""
    from agvtrack.io import write_json, write_npz

    write_json(folder / "metrics.json", result.metrics, kind="metrics")
    write_json(folder / "config.json", {"config": result.config.model_dump()}, kind="run_config")
    nets_dir = folder / "networks"
    nets_dir.mkdir(exist_ok=True)
    for loop, tn in result.networks.items():
        tn.net.save(nets_dir / f"{tn.name}.json")
        result.paper_weights[loop].save(nets_dir / f"{tn.name}_paper.json")
    online = result.controllers["nn_online"]
    n1 = online.orientation.n_params
    final = online.member_params()[0]
    cl = result.controllers["nn_closed_loop"]
    for tag, theta in (("online", final), ("closed_loop", cl.get_params())):
        for name, net, part in (
            ("orientation", result.networks["heading"].net, theta[:n1]),
            ("velocity", result.networks["speed"].net, theta[n1:]),
        ):
            copy = net.copy()
            copy.set_params(part)
            copy.training_record = None
            copy.save(nets_dir / f"{name}_{tag}.json")
    series = folder / "timeseries"
    series.mkdir(exist_ok=True)
    for name, res in result.results.items():
        res.to_csv(series / f"{name}.csv")
        res.save(series / f"{name}.npz")
    stride = result.config.data.stride
    arrays = {}
    for loop in ("heading", "speed"):
        arrays[f"{loop}_features"] = result.data.features[loop][:, ::stride]
        arrays[f"{loop}_targets"] = result.data.targets[loop][:, ::stride]
    arrays["t"] = result.data.t[::stride]
    arrays["test_members"] = result.data.test_members
    arrays["offsets"] = result.data.offsets
    arrays["member_reference"] = result.data.member_reference
    write_npz(folder / "teacher_data.npz", arrays, kind="teacher_data")
    if result.online_log.get("t") is not None and len(result.online_log["t"]):
        write_npz(
            folder / "online_log.npz",
            {k: v for k, v in result.online_log.items() if k != "wall_ms"},
            kind="online_log",
        )


def save_network_figures(networks: dict[str, TrainedNetwork], folder: Path) -> None:
    """The training figures of every network (paper Figures 7–10), into ``folder``."""
    from agvtrack.report.training_plots import save_training_figures

    for tn in networks.values():
        save_training_figures(tn.net, tn.record, tn.X, tn.Y, folder, f"{tn.name}_", unit="V")


def start_network_figures(networks: dict[str, TrainedNetwork], folder: Path) -> Beside:
    """:func:`save_network_figures` started in a worker process
    (:func:`agvtrack.report.figures.start_beside`: ``.wait()`` for it, ``.stop()`` it)."""
    from functools import partial

    return start_beside([partial(save_network_figures, networks, folder)])


#: The run figures drawn in the second process when it already draws the training figures
#: (the costlier half, about 2 s each, measured).
_MOVED = {"fig12_errors.png", "voltages.png", "paper_weights_errors.png", "online_lm.png"}


def _figure_plan(
    result: ExperimentResult,
) -> tuple[dict[str, list[tuple[str, str]]], list[tuple[str, Callable[[], Figure]]]]:
    """The report's figures: file name and caption per section, and how to draw each run
    figure (file name, a picklable function of no arguments)."""
    from functools import partial

    from agvtrack.report.figures import (
        plot_coordinates,
        plot_errors,
        plot_path,
        plot_position_error,
        plot_voltages,
    )
    from agvtrack.report.training_plots import TRAINING_FIGURES

    figs: dict[str, list[tuple[str, str]]] = {"training": [], "runs": [], "extra": []}
    paper_fig = {"orientation": (7, 8), "velocity": (9, 10)}
    for tn in result.networks.values():
        prefix = f"{tn.name}_"
        perf, reg = paper_fig[tn.name]
        for stem in TRAINING_FIGURES:
            caption = f"{tn.name} network: {stem.replace('_', ' ')}"
            if stem == "performance":
                caption += f" (paper Figure {perf})"
            if stem == "regression":
                caption += f" (paper Figure {reg})"
            figs["training"].append((f"{prefix}{stem}.png", caption))
    overlay = {name: result.results[name] for name in OVERLAY}
    overlay |= {name: run for name, run in result.results.items() if name in BASELINES}
    pw = {"fopid": result.results["fopid"], "paper_weights": result.results["paper_weights"]}
    makers = [
        ("fig11_path.png", partial(plot_path, overlay)),
        ("fig12_errors.png", partial(plot_errors, overlay)),
        ("fig13_coordinates.png", partial(plot_coordinates, overlay)),
        ("position_error.png", partial(plot_position_error, overlay)),
        ("voltages.png", partial(plot_voltages, overlay)),
        ("paper_weights_path.png", partial(plot_path, pw, title="Paper's printed weights")),
        ("paper_weights_errors.png", partial(plot_errors, pw)),
    ]
    figs["runs"] = [
        ("fig11_path.png", "Desired and actual paths (paper Figure 11)"),
        ("fig12_errors.png", "(a) velocity and (b) orientation errors (Figure 12)"),
        ("fig13_coordinates.png", "(a) X and (b) Y against time (Figure 13)"),
        ("position_error.png", "Position and cross-track errors"),
        ("voltages.png", "Motor voltages"),
    ]
    figs["extra"] = [
        ("paper_weights_path.png", "The paper's printed weights in our loop"),
        ("paper_weights_errors.png", "Errors with the paper's printed weights"),
    ]
    if len(result.online_log.get("t", [])):
        makers.append(("online_lm.png", partial(plot_online, result.online_log)))
        figs["extra"].append(("online_lm.png", "Online LM: window MSE before and after updates"))
    if result.closed_loop.get("cost"):
        cost = result.closed_loop["cost"]
        makers.append(("closed_loop_lm.png", partial(plot_closed_loop_cost, cost)))
        figs["extra"].append(("closed_loop_lm.png", "Closed-loop LM: cost per iteration"))
    return figs, makers


def _write_data_and_figures(
    result: ExperimentResult,
    folder: Path,
    makers: list[tuple[str, Callable[[], Figure]]],
    network_figures: Beside | None,
) -> dict[str, float]:
    """The data files, then the figures, half of them in a second process; the wall times
    ``write_data`` and ``figures`` [s]."""
    from functools import partial

    from agvtrack.report.figures import run_beside

    background: list[Callable[[], object]] = []
    foreground = list(makers)
    if network_figures is None:
        background.append(partial(save_network_figures, result.networks, folder))
    else:
        background += [
            partial(_save, make, folder / name) for name, make in makers if name in _MOVED
        ]
        foreground = [(name, make) for name, make in makers if name not in _MOVED]
    timings: dict[str, float] = {}
    clock = {"start": time.perf_counter()}

    def data_and_run_figures() -> None:
        _write_data(result, folder)
        clock["figures"] = time.perf_counter()
        timings["write_data"] = clock["figures"] - clock["start"]
        for name, make in foreground:
            _save(make, folder / name)

    run_beside(background, data_and_run_figures)
    if network_figures is not None:
        network_figures.wait()
    timings["figures"] = time.perf_counter() - clock["figures"]
    return timings


def write_outputs(
    result: ExperimentResult, folder: Path, *, network_figures: Beside | None = None
) -> dict[str, float]:
    """Write metrics, networks, time series, figures and the report into ``folder``.

    Half of the figures are drawn in a second process (see
    :func:`agvtrack.report.figures.run_beside`) while this one writes the data files and draws
    the others: the training figures there, or, when ``network_figures`` is the process
    already drawing them (:func:`start_network_figures`), half of the closed-loop figures, and
    that process is waited for before the report is written. Returns the wall times of the
    writing stages (seconds): ``write_data``, ``figures`` (from the end of the data until every
    figure is written) and ``report``.
    """
    folder = Path(folder)
    figs, makers = _figure_plan(result)
    timings = _write_data_and_figures(result, folder, makers, network_figures)
    start = time.perf_counter()
    _write_report(result, folder, figs, {**result.timings, **timings})
    timings["report"] = time.perf_counter() - start
    return timings


def relative_change(value: float, reference: float) -> str:
    """``value`` against ``reference`` in % with two decimals and a sign, ``0.00 %`` (no sign)
    when it rounds to zero: ``+1.25 %``, ``-0.31 %``."""
    text = f"{100 * (value / reference - 1):+.2f}"
    return f"{'0.00' if float(text) == 0 else text} %"


def _training_table(
    training: dict[str, dict[str, Any]], stop_settings: dict[str, Any] | None = None
):  # noqa: ANN202
    """The training summary; ``stop_settings`` (epochs, goal, max_fail) give the stop
    sentences their numbers."""
    from agvtrack.nn.record import stop_sentence
    from agvtrack.report.html import Table, format_number

    rows = [
        [
            name,
            s["mse_train"],
            s["mse_val"],
            s["mse_test"],
            s["mse_test_normalized"],
            s["r_train"],
            s["r_test"],
            s["epochs"],
            stop_sentence(s["stop"], stop_settings),
        ]
        for name, s in training.items()
    ]
    header = [
        "network",
        "MSE train [V²]",
        "MSE val [V²]",
        "MSE test [V²]",
        "MSE test, normalised targets [–]",
        "R train [–]",
        "R test [–]",
        "epochs",
        "why training stopped",
    ]
    return Table(
        header,
        rows,
        "Training MSE in V² (original target units); paper: "
        f"{format_number(7.1133e-05, 5)} and {format_number(2.3545e-05, 5)}, R = 1",
    )


def _extra_tables(m: dict[str, Any]) -> list[Any]:
    """The online LM variants' metric table and their online-LM tables."""
    extras = {name: v for name, v in m.get("extras", {}).items() if isinstance(v, dict)}
    if not extras:
        return []
    tables = [
        metric_table(
            extras,
            "variant",
            "Online LM variants: from an under-trained start "
            f"({m['extras'].get('undertrained_epochs')} epochs), and with error targets",
        )
    ]
    for name, v in extras.items():
        if "online" in v and v["online"].get("updates"):
            tables.append(_online_table(v["online"], f"Online LM of {name}"))
    return tables


def _write_report(
    result: ExperimentResult,
    folder: Path,
    figs: dict[str, list[tuple[str, str]]],
    all_timings: dict[str, float],
) -> None:
    """``report.html``: summary, training, closed loop, online LM, wall times, configuration."""
    from agvtrack.report.html import Section, Table, format_number, write_report

    m = result.metrics
    duration = format_number(result.config.duration)
    table = metric_table(m["controllers"], "controller", f"Paper circle, {duration} s, member 0")
    time_rows = [[k.replace("_", " "), v] for k, v in all_timings.items()]
    online_ms = result.online_log.get("wall_ms")
    timing_notes = []
    if online_ms is not None and len(online_ms):
        timing_notes.append(
            f"One online LM update takes {float(np.median(online_ms)):.3g} ms (median over "
            f"{len(online_ms)} updates)."
        )
    fopid = m["controllers"]["fopid"]
    nnm = m["controllers"]["nn"]
    verdict = ", ".join(
        f"{METRIC_COLUMNS[k][0].split(' [')[0]} {relative_change(nnm[k], fopid[k])}"
        for k in ("heading_rmse", "speed_rmse", "position_rmse")
        if fopid[k] > 0
    )
    online_tables = []
    if m["online"].get("updates"):
        online_tables.append(_online_table(m["online"], "Online LM of nn_online"))
    sections = [
        Section(
            "Summary",
            [
                "The tuned FOPID is the teacher; the two networks are trained to reproduce it "
                "and then run in its place on the paper's circle (no position feedback in the "
                "FOPID and NN loops). Kanayama and, after the paper's printed weights, the "
                "neural tracker, LQR and pure pursuit (with their shipped gains) feed back "
                "position; their race on scenarios they were not tuned on is agvtrack benchmark.",
                f"NN against FOPID (relative change, negative is better): {verdict}.",
                "NOTE: the FOPID gains are this project's (agvtrack tune), not the paper's; the "
                "network inputs and preprocessing are our choices (see docs/experiment.md).",
            ],
            [table],
        ),
        Section(
            "Training (Figures 7–10)",
            [],
            [_training_table(m["training"], result.config.training.model_dump())],
            figs["training"],
        ),
        Section(
            "Closed loop (Figures 11–13)",
            [
                "Curves that lie on top of each other are drawn with different dashes and "
                "markers; a legend entry 'name (= other)' marks a curve within 0.1 % of the "
                "plotted range of an earlier one. Time plots whose curves settle early have a "
                "second column zoomed on the transient."
            ],
            [],
            figs["runs"],
        ),
        Section(
            "Online LM, closed-loop LM, printed weights",
            [
                "Printed weights: mapminmax settings fitted to our teacher data (the paper "
                "gives none)."
            ],
            [*online_tables, _closed_loop_table(result.closed_loop), *_extra_tables(m)],
            figs["extra"],
        ),
        Section("Wall times", timing_notes, [Table(["stage", "wall time [s]"], time_rows)]),
        Section(
            "Configuration and versions",
            ["The same settings are in config.json beside this report."],
            [
                Table(
                    ["setting", "value", "unit", "meaning"], config_rows(result.config), "Settings"
                ),
                Table(["package", "version"], [list(kv) for kv in _versions().items()], "Versions"),
            ],
        ),
    ]
    meta = {"seed": str(result.config.seed), "circle duration": f"{duration} s"}
    write_report(
        folder / "report.html", "agvtrack reproduce: the paper's experiment", sections, meta
    )
