"""Training figures: the numbers they show are the record's and the independent statistics."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from agvtrack.nn import MLP, Division, Stop, train
from agvtrack.report.training_plots import (
    plot_error_histogram,
    plot_performance,
    plot_regression,
    plot_training_state,
    regression_stats,
    save_training_figures,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _data(p: int = 120, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, (p, 3))
    return x, np.sin(x[:, 0]) + 0.5 * x[:, 1] * x[:, 2]


@pytest.fixture(scope="module")
def trained():
    x, y = _data()
    net, rec = train(
        MLP([3, 4, 1], seed=3),
        x,
        y,
        "lm",
        stop=Stop(epochs=40, goal=1e-6),
        division=Division(seed=2),
    )
    return net, rec, x, y


def _line(ax, label):
    lines = [ln for ln in ax.get_lines() if ln.get_label() == label]
    assert len(lines) == 1, [ln.get_label() for ln in ax.get_lines()]
    return lines[0]


def _axes_by_title(fig, prefix):
    found = [ax for ax in fig.axes if ax.get_title().startswith(prefix)]
    assert len(found) == 1, [ax.get_title() for ax in fig.axes]
    return found[0]


def test_regression_prints_corrcoef_and_draws_the_polyfit_line() -> None:
    rng = np.random.default_rng(5)
    t1 = rng.normal(size=80)
    y1 = 0.8 * t1 + 0.3 + 0.2 * rng.normal(size=80)
    t2 = rng.normal(size=30)
    y2 = 1.1 * t2 - 0.2 + 0.5 * rng.normal(size=30)
    fig = plot_regression({"Training": (t1, y1), "Test": (t2, y2)})
    cases = {
        "Training": (t1, y1),
        "Test": (t2, y2),
        "All": (np.concatenate([t1, t2]), np.concatenate([y1, y2])),
    }
    assert len([ax for ax in fig.axes if ax.get_visible()]) == 3
    for name, (t, y) in cases.items():
        ax = _axes_by_title(fig, f"{name}:")
        shown = re.fullmatch(rf"{name}: R=(\S+)", ax.get_title()).group(1)
        assert shown == f"{np.corrcoef(t, y)[0, 1]:.5g}"
        fit = _line(ax, "Fit")
        xs, ys = (np.asarray(v, dtype=float) for v in fit.get_data())
        slope = (ys[1] - ys[0]) / (xs[1] - xs[0])
        intercept = ys[0] - slope * xs[0]
        a, b = np.polyfit(t, y, 1)
        assert slope == pytest.approx(a, rel=1e-12)
        assert intercept == pytest.approx(b, rel=1e-9, abs=1e-12)
        ident = _line(ax, "Y = T")
        assert ident.get_linestyle() == "--"
        np.testing.assert_array_equal(ident.get_xdata(), ident.get_ydata())
        data = _line(ax, "Data")
        np.testing.assert_array_equal(data.get_xdata(), t)
        np.testing.assert_array_equal(data.get_ydata(), y)


def test_regression_stats_of_an_exact_line_and_of_constant_outputs() -> None:
    t = np.linspace(-1.0, 2.0, 11)
    r, slope, intercept = regression_stats(t, 3.0 * t - 2.0)
    assert r == pytest.approx(1.0, abs=1e-15)
    assert slope == pytest.approx(3.0, rel=1e-13)
    assert intercept == pytest.approx(-2.0, rel=1e-13)
    r, slope, intercept = regression_stats(t, np.full_like(t, 0.5))
    assert np.isnan(r) and slope == pytest.approx(0.0, abs=1e-14)
    with pytest.raises(ValueError, match=r"splits\['Test'\]: targets have 3 values and outputs 2"):
        plot_regression({"Test": ([1.0, 2.0, 3.0], [1.0, 2.0])})


def test_performance_marks_the_best_validation_epoch(trained) -> None:
    _, rec, _, _ = trained
    assert rec.val_ind.size > 0
    fig = plot_performance(rec)
    ax = fig.axes[0]
    best = _line(ax, "Best")
    assert list(best.get_xdata()) == [rec.best_epoch]
    assert list(best.get_ydata()) == [rec.best_vperf]
    assert best.get_marker() == "o"
    assert ax.get_title() == (
        f"Best Validation Performance is {rec.best_vperf:.5g} at epoch {rec.best_epoch}"
    )
    np.testing.assert_array_equal(_line(ax, "Train").get_ydata(), rec.perf)
    np.testing.assert_array_equal(_line(ax, "Validation").get_ydata(), rec.vperf)
    np.testing.assert_array_equal(_line(ax, "Test").get_ydata(), rec.tperf)
    goal = _line(ax, "Goal")
    assert goal.get_linestyle() == "--" and list(goal.get_ydata()) == [1e-6, 1e-6]
    # dotted guides through the best point
    dotted = [ln for ln in ax.get_lines() if ln.get_linestyle() == ":"]
    assert sorted(
        float(ln.get_xdata()[0]) for ln in dotted if ln.get_xdata()[0] == ln.get_xdata()[1]
    ) == [rec.best_epoch]
    assert ax.get_yscale() == "log"


def test_performance_without_validation_names_training() -> None:
    x, y = _data(60, seed=1)
    _, rec = train(
        MLP([3, 3, 1], seed=0), x, y, "lm", stop=Stop(epochs=8), division=Division(method="none")
    )
    ax = plot_performance(rec, goal=0.0).axes[0]
    assert ax.get_title() == (
        f"Best Training Performance is {rec.best_perf:.5g} at epoch {rec.best_epoch}"
    )
    assert "Goal" not in [ln.get_label() for ln in ax.get_lines()]
    assert "Validation" not in [ln.get_label() for ln in ax.get_lines()]


def test_training_state_panels_hold_gradient_mu_and_failures(trained) -> None:
    _, rec, _, _ = trained
    fig = plot_training_state(rec)
    grad_ax, mu_ax, fail_ax = fig.axes
    np.testing.assert_array_equal(grad_ax.get_lines()[0].get_ydata(), rec.gradient)
    np.testing.assert_array_equal(mu_ax.get_lines()[0].get_ydata(), rec.mu)
    np.testing.assert_array_equal(fail_ax.get_lines()[0].get_ydata(), rec.val_fail)
    assert mu_ax.get_title() == f"Mu = {rec.mu[-1]:.5g}, at epoch {rec.num_epochs}"
    assert fail_ax.get_title() == (
        f"Validation Checks = {rec.val_fail[-1]}, at epoch {rec.num_epochs}"
    )


def test_error_histogram_counts_equal_numpy_histogram() -> None:
    rng = np.random.default_rng(2)
    t1, t2 = rng.normal(size=200), rng.normal(size=50)
    y1, y2 = t1 + 0.1 * rng.normal(size=200), t2 + 0.3 * rng.normal(size=50)
    fig = plot_error_histogram({"Training": (t1, y1), "Test": (t2, y2)}, bins=12)
    ax = fig.axes[0]
    e1, e2 = t1 - y1, t2 - y2
    edges = np.linspace(min(e1.min(), e2.min()), max(e1.max(), e2.max()), 13)
    heights = np.array([p.get_height() for p in ax.patches])
    bottoms = np.array([p.get_y() for p in ax.patches])
    c1, _ = np.histogram(e1, bins=edges)
    c2, _ = np.histogram(e2, bins=edges)
    np.testing.assert_array_equal(heights, np.concatenate([c1, c2]))
    np.testing.assert_array_equal(bottoms, np.concatenate([np.zeros(12), c1]))
    assert heights.sum() == 250
    assert ax.get_title() == "Error Histogram with 12 Bins"
    with pytest.raises(ValueError, match="bins"):
        plot_error_histogram({"Training": (t1, y1)}, bins=0)


@pytest.mark.slow
def test_save_training_figures_writes_four_pngs(trained, tmp_path: Path) -> None:
    net, rec, x, y = trained
    paths = save_training_figures(net, rec, x, y, tmp_path / "figs", prefix="net1_")
    names = [p.name for p in paths]
    assert names == [
        "net1_performance.png",
        "net1_training_state.png",
        "net1_regression.png",
        "net1_error_histogram.png",
    ]
    for path in paths:
        data = path.read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 1000, path


def test_performance_curves_that_coincide_stay_distinguishable(trained) -> None:
    _, rec, _, _ = trained
    ax = plot_performance(rec).axes[0]
    styles = [_line(ax, label).get_linestyle() for label in ("Train", "Validation", "Test")]
    assert len(set(styles)) == 3, styles


def test_a_few_outliers_do_not_put_every_error_in_one_bar() -> None:
    rng = np.random.default_rng(4)
    t = rng.normal(size=2000)
    y = t + 0.01 * rng.normal(size=2000)
    y[:3] += np.array([2.0, -1.5, 3.0])  # three errors 100-300 times the others
    fig = plot_error_histogram({"Training": (t, y)}, bins=20, unit="V")
    ax = fig.axes[0]
    heights = np.array([p.get_height() for p in ax.patches])
    assert heights.sum() == 2000  # every error counted, the outliers in the end bins
    assert np.count_nonzero(heights) >= 8 and heights.max() < 0.5 * 2000
    # the bins span the central 99 %: the 1 % beyond (20 errors, the 3 outliers among them)
    # are counted in the end bins, and the axis says so
    assert "the 20 errors beyond" in ax.get_xlabel() and "[V]" in ax.get_xlabel()
    assert ax.get_title() == "Error Histogram with 20 Bins"
    # the legend is the figure's, below the axes, not over the bars
    assert ax.get_legend() is None and len(fig.legends) == 1


def test_units_reach_every_axis_and_legends_sit_off_the_data(trained) -> None:
    net, rec, x, y = trained
    splits = {"Training": (y[rec.train_ind], net(x[rec.train_ind])[:, 0])}
    perf = plot_performance(rec, unit="V")
    assert perf.axes[0].get_ylabel().endswith("[V²]")
    assert perf.axes[0].get_legend() is None and len(perf.legends) == 1
    regression = plot_regression(splits, unit="V")
    ax = regression.axes[0]
    assert ax.get_xlabel() == "Target [V]" and ax.get_ylabel().startswith("Output [V] ≈")
    assert ax.get_legend() is None and len(regression.legends) == 1
    assert "e-0" not in ax.get_ylabel()  # 6.6e-5, not 6.6e-05
    state = plot_training_state(rec)
    assert all(a.get_ylabel() for a in state.axes)


def test_closed_loop_history_rings_the_best_validation_iteration() -> None:
    from agvtrack.report.training_plots import plot_closed_loop_history

    history = [
        {"iteration": 0, "cost": None, "validation_cost": 3.0},
        {"iteration": 1, "cost": 2.0, "validation_cost": 1.5},
        {"iteration": 2, "cost": 1.0, "validation_cost": 2.5},
    ]
    fig = plot_closed_loop_history(history)
    ax = fig.axes[0]
    best = _line(ax, "best validation (iteration 1)")
    assert list(best.get_xdata()) == [1.0] and list(best.get_ydata()) == [1.5]
    np.testing.assert_array_equal(_line(ax, "validation cost").get_ydata(), [3.0, 1.5, 2.5])


def test_tracker_training_figures_are_those_train_writes(trained, tmp_path: Path) -> None:
    from types import SimpleNamespace

    from agvtrack.report.run_folders import save_tracker_training_figures

    net, rec, x, y = trained
    history = [
        {"iteration": 0, "cost": None, "validation_cost": 3.0},
        {"iteration": 1, "cost": 2.0, "validation_cost": 1.5},
    ]
    result = SimpleNamespace(imitation_fit=(net, rec, x, y), closed_loop={"history": history})
    written = save_tracker_training_figures(result, tmp_path)
    names = [p.name for p in written]
    assert names == [
        "imitation_performance.png",
        "imitation_training_state.png",
        "imitation_regression.png",
        "imitation_error_histogram.png",
        "closed_loop_lm.png",
    ]
    assert all(p.read_bytes()[:8] == PNG_MAGIC for p in written)
    # stage 1 from a weights file, stage 2 skipped: nothing to draw
    skipped = SimpleNamespace(imitation_fit=None, closed_loop={"history": history[:1]})
    assert save_tracker_training_figures(skipped, tmp_path / "none") == []
