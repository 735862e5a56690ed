"""Training figures in the style of MATLAB's ``nntraintool`` plots.

* :func:`plot_performance` — training, validation and test MSE per epoch (``plotperform``);
* :func:`plot_training_state` — gradient, μ and validation failures per epoch
  (``plottrainstate``);
* :func:`plot_regression` — outputs against targets with the least-squares fit line and R
  (``plotregression``);
* :func:`plot_error_histogram` — histogram of ``targets − outputs`` per split (``ploterrhist``);
* :func:`save_training_figures` — all four for a trained network, as PNG files.

Every ``plot_*`` function returns a :class:`matplotlib.figure.Figure` on its own Agg canvas (no
pyplot). The MSE is in the record's :attr:`~agvtrack.nn.TrainingRecord.performance_units`
(original target units by default); targets, outputs and errors are in the units they are given in.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.figure import Figure

from agvtrack.report.figures import new_figure, readable_log_ticks, readable_number, save_figure

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from agvtrack.nn import MLP, TrainingRecord

__all__ = [
    "SPLIT_COLORS",
    "TRAINING_FIGURES",
    "plot_closed_loop_history",
    "plot_error_histogram",
    "plot_performance",
    "plot_regression",
    "plot_training_state",
    "regression_stats",
    "save_training_figures",
]

#: MATLAB's colours: training blue, validation green, test red, all black.
SPLIT_COLORS = {
    "Training": "#1f4fd6",
    "Validation": "#1a9c1a",
    "Test": "#d62020",
    "All": "#000000",
}
#: The error histogram's bins span the central 99 % of the errors when that is less than this
#: fraction of their whole span (a few outliers would otherwise put every error in one bar).
OUTLIER_SPAN = 1 / 3
#: File stems written by :func:`save_training_figures`.
TRAINING_FIGURES = ("performance", "training_state", "regression", "error_histogram")

Splits = Mapping[str, tuple[Any, Any]]


def _num2str(x: float) -> str:
    """A number as MATLAB's ``num2str`` prints a scalar (five significant digits)."""
    if not math.isfinite(x):
        return "NaN" if math.isnan(x) else ("Inf" if x > 0 else "-Inf")
    return f"{x:.5g}"


def _color(name: str, index: int) -> str:
    return SPLIT_COLORS.get(name, f"C{index}")


def _finite_any(values: np.ndarray) -> bool:
    return bool(np.any(np.isfinite(values)))


def _legend_in_one_row(fig: Figure, ax: Axes) -> None:
    """The panel's legend in one row below it, off the curves and bars it labels."""
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=len(labels))


def plot_performance(record: TrainingRecord, goal: float | None = None, unit: str = "") -> Figure:
    """Training, validation and test MSE per epoch on a log axis (MATLAB ``plotperform``).

    Parameters
    ----------
    record : TrainingRecord
        Training history (MSE in ``record.performance_units``).
    goal : float, optional
        Performance goal drawn as a dashed line; default ``record.goal`` (no line when it is 0).
    unit : str
        Unit of the targets (``"V"``): the MSE axis reads ``[V²]``; none when empty or when
        the record's MSE is on normalised targets.

    Returns
    -------
    Figure
        One axes; the best epoch is marked by a circle (label ``"Best"``) with dotted lines
        through it. The title reads ``"Best Validation Performance is X at epoch N"``
        (``"Best Training Performance ..."`` without a validation set).
    """
    goal = float(record.goal if goal is None else goal)
    fig = new_figure((7.0, 5.0), layout="constrained")
    ax = fig.subplots()
    epochs = np.asarray(record.epoch, dtype=float)
    # the three curves often lie on top of each other: distinct dashes keep each one visible
    curves = (
        ("Train", record.perf, "Training", "-"),
        ("Validation", record.vperf, "Validation", "--"),
    )
    curves += (("Test", record.tperf, "Test", "-."),)
    for label, values, key, dashes in curves:
        values = np.asarray(values, dtype=float)
        if _finite_any(values):
            ax.plot(
                epochs,
                values,
                color=SPLIT_COLORS[key],
                linewidth=1.8,
                linestyle=dashes,
                label=label,
            )
    has_val = _finite_any(np.asarray(record.vperf, dtype=float))
    best_name = "Validation" if has_val else "Training"
    best_value = float(record.best_vperf if has_val else record.best_perf)
    best_epoch = int(record.best_epoch)
    if goal > 0:
        ax.axhline(goal, color="black", linestyle="--", linewidth=1.0, label="Goal")
    if math.isfinite(best_value):
        ax.axvline(best_epoch, color="0.3", linestyle=":", linewidth=1.0)
        ax.axhline(best_value, color="0.3", linestyle=":", linewidth=1.0)
        ax.plot(
            [best_epoch],
            [best_value],
            "o",
            markersize=11,
            markerfacecolor="none",
            markeredgecolor=SPLIT_COLORS[best_name],
            markeredgewidth=1.8,
            label="Best",
        )
    ax.set_yscale("log")
    readable_log_ticks(ax)
    ax.set_xlim(0, max(1.0, float(epochs[-1]) if epochs.size else 1.0))
    ax.set_ylabel(f"Mean Squared Error {_mse_unit(record, unit)}")
    n = int(record.num_epochs)
    ax.set_xlabel(f"{n} Epoch{'s' if n != 1 else ''}")
    ax.set_title(f"Best {best_name} Performance is {_num2str(best_value)} at epoch {best_epoch}")
    ax.grid(True, which="both", alpha=0.25)
    _legend_in_one_row(fig, ax)
    return fig


def _mse_unit(record: TrainingRecord, unit: str) -> str:
    """The MSE axis' unit: ``[V²]`` for targets in V, else what the record's MSE is on."""
    if record.performance_units != "original":
        return "[on normalised targets]"
    if not unit:
        return "[target units²]"
    return f"[({unit})²]" if " " in unit else f"[{unit}²]"


def plot_training_state(record: TrainingRecord) -> Figure:
    """Gradient, μ and validation failures against epoch (MATLAB ``plottrainstate``).

    Parameters
    ----------
    record : TrainingRecord
        Training history; ``gradient`` is the norm of the gradient of the training objective
        (MSE units per weight unit), ``mu`` the damping factor (dimensionless; NaN for
        algorithms without μ).

    Returns
    -------
    Figure
        Three stacked axes, titled like MATLAB (``"Gradient = X, at epoch N"``, ...).
    """
    fig = new_figure((7.0, 7.5), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    epochs = np.asarray(record.epoch, dtype=float)
    last = int(record.num_epochs)
    panels = (
        (axes[0], np.asarray(record.gradient, dtype=float), "gradient norm", "Gradient", True),
        (axes[1], np.asarray(record.mu, dtype=float), "mu (damping)", "Mu", True),
        (
            axes[2],
            np.asarray(record.val_fail, dtype=float),
            "validation failures",
            "Validation Checks",
            False,
        ),
    )
    for ax, values, ylabel, title, log in panels:
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", alpha=0.25)
        if not _finite_any(values):
            ax.text(
                0.5,
                0.5,
                f"no {ylabel} for this algorithm",
                ha="center",
                va="center",
                transform=ax.transAxes,
            )
            ax.set_title(f"{title}: not used")
            continue
        ax.plot(
            epochs,
            values,
            color=SPLIT_COLORS["Training"],
            marker="." if log else "o",
            markersize=3 if log else 4,
            linewidth=1.2,
        )
        if log and np.any(values > 0):
            ax.set_yscale("log")
            readable_log_ticks(ax)
        elif not log:  # a count: whole numbers only
            ax.yaxis.get_major_locator().set_params(integer=True)
            ax.set_ylim(bottom=-0.5, top=max(1.0, float(np.nanmax(values))) + 0.5)
        shown = values[-1]
        text = str(int(shown)) if not log else _num2str(float(shown))
        ax.set_title(f"{title} = {text}, at epoch {last}")
    axes[-1].set_xlabel(f"{last} Epoch{'s' if last != 1 else ''}")
    return fig


def _pair(name: str, pair: tuple[Any, Any]) -> tuple[np.ndarray, np.ndarray]:
    try:
        targets, outputs = pair
    except (TypeError, ValueError):
        raise ValueError(f"splits[{name!r}]: expected a (targets, outputs) pair") from None
    t = np.asarray(targets, dtype=float).reshape(-1)
    y = np.asarray(outputs, dtype=float).reshape(-1)
    if t.shape != y.shape:
        raise ValueError(
            f"splits[{name!r}]: targets have {t.size} values and outputs {y.size}; expected "
            "the same number"
        )
    return t, y


def _pairs(splits: Splits) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    if not splits:
        raise ValueError("splits: expected at least one name -> (targets, outputs) entry")
    pairs = {str(name): _pair(str(name), pair) for name, pair in splits.items()}
    pairs = {name: ty for name, ty in pairs.items() if ty[0].size > 0}
    if not pairs:
        raise ValueError("splits: every split is empty; expected at least one sample")
    return pairs


def regression_stats(targets: Any, outputs: Any) -> tuple[float, float, float]:
    """Correlation and least-squares line of outputs on targets.

    Parameters
    ----------
    targets, outputs : array_like
        Same number of values (flattened), any units.

    Returns
    -------
    (R, slope, intercept) : (float, float, float)
        Pearson correlation coefficient (NaN when either side is constant) and the line
        ``outputs ≈ slope·targets + intercept`` (slope dimensionless, intercept in output units).
    """
    t, y = _pair("regression", (targets, outputs))
    if t.size == 0:
        raise ValueError("targets: got no values; expected at least one")
    if t.size < 2 or np.ptp(t) == 0:
        return math.nan, 0.0, float(np.mean(y))
    slope, intercept = np.polyfit(t, y, 1)
    r = math.nan if np.ptp(y) == 0 else float(np.corrcoef(t, y)[0, 1])
    return r, float(slope), float(intercept)


def plot_regression(splits: Splits, unit: str = "") -> Figure:
    """Outputs against targets per split (MATLAB ``plotregression``).

    Parameters
    ----------
    splits : mapping of str to (targets, outputs)
        E.g. ``{"Training": (T, Y), "Validation": (...), "Test": (...)}``; arrays of any shape,
        flattened. Empty splits are skipped. With more than one split an ``"All"`` panel of
        every sample is added.
    unit : str
        Unit of targets and outputs (``"V"``), shown on the axes.

    Returns
    -------
    Figure
        One axes per split: the samples (circles), the fit line ``Y = a·T + b`` (label
        ``"Fit"``, from :func:`regression_stats`), the line ``Y = T`` (dashed) and the title
        ``"<name>: R=<R>"``.
    """
    pairs = _pairs(splits)
    if len(pairs) > 1:
        pairs["All"] = (
            np.concatenate([t for t, _ in pairs.values()]),
            np.concatenate([y for _, y in pairs.values()]),
        )
    n = len(pairs)
    cols = 1 if n == 1 else 2
    rows = math.ceil(n / cols)
    # small enough that its 10 pt text reads at 9 px or more in half a 1280 px page
    fig = new_figure((3.9 * cols, 3.6 * rows + 0.6), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    for index, (ax, (name, (t, y))) in enumerate(zip(axes.flat, pairs.items(), strict=False)):
        r, slope, intercept = regression_stats(t, y)
        color = _color(name, index)
        lo = float(min(t.min(), y.min()))
        hi = float(max(t.max(), y.max()))
        if hi == lo:
            lo, hi = lo - 1.0, hi + 1.0
        span = np.array([lo, hi])
        ax.plot(
            t, y, "o", markerfacecolor="none", markeredgecolor="black", markersize=4, label="Data"
        )
        ax.plot(span, slope * span + intercept, color=color, linewidth=2.0, label="Fit")
        ax.plot(span, span, linestyle="--", color="0.4", linewidth=1.0, label="Y = T")
        ax.set_xlim(lo, hi)
        ax.set_ylim(lo, hi)
        ax.set_aspect("equal", adjustable="box")
        suffix = f" [{unit}]" if unit else ""
        ax.set_xlabel(f"Target{suffix}")
        sign = "+" if intercept >= 0 else "−"
        offset = readable_number(float(f"{abs(intercept):.2g}"))
        ax.set_ylabel(f"Output{suffix} ≈ {slope:.2g}·Target {sign} {offset}")
        ax.set_title(f"{name}: R={_num2str(r)}")
        ax.grid(True, alpha=0.25)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    # one legend for every panel, below them: a legend inside a panel hides its samples
    handles = [axes.flat[0].get_lines()[k] for k in range(3)]
    fig.legend(
        handles,
        ["Data", "Fit (colour of the split)", "Y = T"],
        loc="outside lower center",
        ncols=3,
    )
    return fig


def plot_error_histogram(splits: Splits, bins: int = 20, unit: str = "") -> Figure:
    """Stacked histogram of the errors ``targets − outputs`` per split (MATLAB ``ploterrhist``).

    Parameters
    ----------
    splits : mapping of str to (targets, outputs)
        As for :func:`plot_regression`; empty splits are skipped.
    bins : int
        Number of equal-width bins (shared by the splits), spanning all errors; when a few
        outliers stretch that span (the central 99 % of the errors lie within a third of it)
        the bins span the central 99 % and the two end bins also count the errors beyond.
    unit : str
        Unit of targets and outputs (``"V"``), shown on the error axis.

    Returns
    -------
    Figure
        One axes: a bar per bin and split (stacked, counts of samples), and a vertical
        ``"Zero Error"`` line; title ``"Error Histogram with N Bins"``.
    """
    if isinstance(bins, bool) or not isinstance(bins, int | np.integer) or bins < 1:
        raise ValueError(f"bins: got {bins!r}; expected an integer >= 1")
    pairs = _pairs(splits)
    errors = {name: t - y for name, (t, y) in pairs.items()}
    everything = np.concatenate(list(errors.values()))
    if not np.all(np.isfinite(everything)):
        raise ValueError("splits: targets or outputs contain NaN or inf; expected finite values")
    lo, hi = float(everything.min()), float(everything.max())
    central_lo, central_hi = (float(q) for q in np.percentile(everything, [0.5, 99.5]))
    beyond = 0
    if central_hi > central_lo and central_hi - central_lo < OUTLIER_SPAN * (hi - lo):
        lo, hi = central_lo, central_hi
        beyond = int(np.count_nonzero((everything < lo) | (everything > hi)))
        errors = {name: np.clip(e, lo, hi) for name, e in errors.items()}
    if hi == lo:
        lo, hi = lo - 0.5, hi + 0.5
    edges = np.linspace(lo, hi, int(bins) + 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
    width = edges[1] - edges[0]
    fig = new_figure((7.5, 5.0), layout="constrained")
    ax = fig.subplots()
    bottom = np.zeros(int(bins))
    for index, (name, e) in enumerate(errors.items()):
        counts, _ = np.histogram(e, bins=edges)
        ax.bar(
            centres,
            counts,
            width=0.9 * width,
            bottom=bottom,
            color=_color(name, index),
            edgecolor="black",
            linewidth=0.4,
            label=name,
        )
        bottom = bottom + counts
    if lo <= 0.0 <= hi:
        ax.axvline(0.0, color="#e07b00", linewidth=1.5, label="Zero Error")
    suffix = f" [{unit}]" if unit else ""
    xlabel = f"Errors = Targets − Outputs{suffix}"
    if beyond:
        xlabel += f"\n(the end bins also count the {beyond} errors beyond them)"
    ax.set_xlabel(xlabel)
    ax.set_ylabel("Instances (samples)")
    ax.set_title(f"Error Histogram with {int(bins)} Bins")
    ax.grid(True, axis="y", alpha=0.25)
    _legend_in_one_row(fig, ax)
    return fig


def plot_closed_loop_history(history: list[Mapping[str, Any]]) -> Figure:
    """Stage 2 of ``train-tracker``: the LM cost and the validation cost per iteration.

    Parameters
    ----------
    history : list of dict
        One entry per iteration (``iteration``; ``cost``, the training objective ``½‖r‖²`` of
        the weighted residuals, ``None`` before the first step; ``validation_cost``, the
        validation metric), as in the stage's record.

    Returns
    -------
    Figure
        One log axes, the two costs (dimensionless) against the iteration, the best validation
        iteration ringed.
    """
    iterations = np.array([h["iteration"] for h in history], dtype=float)
    cost = np.array([np.nan if h["cost"] is None else h["cost"] for h in history], dtype=float)
    validation = np.array([h["validation_cost"] for h in history], dtype=float)
    fig = new_figure((7.0, 4.6), layout="constrained")
    ax = fig.subplots()
    if _finite_any(cost):
        ax.plot(iterations, cost, "o-", color=SPLIT_COLORS["Training"], label="training cost ½‖r‖²")
    ax.plot(
        iterations, validation, "s--", color=SPLIT_COLORS["Validation"], label="validation cost"
    )
    best = int(np.nanargmin(validation))
    ax.plot(
        [iterations[best]],
        [validation[best]],
        "o",
        markersize=12,
        markerfacecolor="none",
        markeredgecolor="black",
        label=f"best validation (iteration {int(iterations[best])})",
    )
    if np.nanmin(np.concatenate([cost[np.isfinite(cost)], validation])) > 0:
        ax.set_yscale("log")
        readable_log_ticks(ax)
    ax.set_xlabel("LM iteration")
    ax.set_ylabel("cost (weighted residuals, dimensionless)")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_title("Stage 2: LM on the closed-loop residuals")
    ax.grid(True, which="major", alpha=0.3)
    _legend_in_one_row(fig, ax)
    return fig


def _split_pairs(
    net: MLP, record: TrainingRecord, X: Any, Y: Any
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    if Y.ndim == 1:
        Y = Y[:, None]
    outputs = np.asarray(net(X), dtype=float).reshape(Y.shape)
    out = {}
    for name, idx in (
        ("Training", record.train_ind),
        ("Validation", record.val_ind),
        ("Test", record.test_ind),
    ):
        idx = np.asarray(idx, dtype=int)
        if idx.size:
            out[name] = (Y[idx], outputs[idx])
    return out


def save_training_figures(
    net: MLP,
    record: TrainingRecord,
    X: Any,
    Y: Any,
    out_dir: str | Path,
    prefix: str = "",
    unit: str = "",
) -> list[Path]:
    """Write the four training figures of a trained network as PNG files.

    Parameters
    ----------
    net : MLP
        Trained network (outputs in original units).
    record : TrainingRecord
        Its training record; ``train_ind``, ``val_ind`` and ``test_ind`` select the samples of
        each split.
    X : ndarray, shape (P, n_in)
        The inputs the network was trained on (original units).
    Y : ndarray, shape (P, n_out) or (P,)
        The targets (original units).
    out_dir : path-like
        Destination folder (created).
    prefix : str
        Prepended to each file name: ``<prefix>performance.png``, ``<prefix>training_state.png``,
        ``<prefix>regression.png``, ``<prefix>error_histogram.png``.
    unit : str
        Unit of the targets (``"V"``), shown on the axes.

    Returns
    -------
    list of Path
        The files written, in :data:`TRAINING_FIGURES` order.
    """
    out_dir = Path(out_dir)
    splits = _split_pairs(net, record, X, Y)
    if not splits:
        raise ValueError("record: has no train/val/test indices; expected a training record")
    figures = (
        plot_performance(record, unit=unit),
        plot_training_state(record),
        plot_regression(splits, unit=unit),
        plot_error_histogram(splits, unit=unit),
    )
    return [
        save_figure(fig, out_dir / f"{prefix}{stem}.png")
        for stem, fig in zip(TRAINING_FIGURES, figures, strict=True)
    ]
