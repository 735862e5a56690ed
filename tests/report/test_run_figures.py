"""Run figures: every curve stays visible, legends sit outside the data, transients are zoomed."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.figure import Figure

from agvtrack.control.fopid import FOPIDController
from agvtrack.control.kanayama import KanayamaController
from agvtrack.report.figures import (
    LIMIT_STYLE,
    coincidence_labels,
    plot_errors,
    plot_path,
    plot_position_error,
    plot_voltages,
    settling_end,
    zoom_window,
)
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle


@pytest.fixture(scope="module")
def runs():
    vehicle = Vehicle()
    reference = Circle()  # the paper's 40 s circle
    fopid = simulate(vehicle, FOPIDController.default("paper"), reference, voltage_limit=24.0)
    kanayama = simulate(vehicle, KanayamaController(vehicle.params), reference, voltage_limit=24.0)
    # "copy" is the same run under another label: its curves coincide with fopid's exactly
    return {"fopid": fopid, "copy": fopid, "kanayama": kanayama}


def _data_lines(ax):
    return [ln for ln in ax.get_lines() if not ln.get_label().startswith("_")]


def test_coincidence_labels_name_the_earlier_twin() -> None:
    t = np.linspace(0.0, 1.0, 50)
    labels = coincidence_labels({"a": t, "b": t + 0.5e-3, "c": t + 0.1, "d": t + 0.1 + 2e-3})
    # span 1.1 -> tolerance 1.1e-3: b is within it of a, d (2e-3 from c) is not
    assert labels == {"a": "a", "b": "b (= a)", "c": "c", "d": "d"}


def test_settling_end_and_zoom_window_of_a_first_order_decay() -> None:
    t = np.linspace(0.0, 40.0, 4001)
    y = np.exp(-t / 1.0)
    # |y - y_final| > 5 % of the range until t = ln(1 / 0.05) ≈ 3.0 s (y_final ≈ 0)
    end = settling_end(t, [y])
    assert end == pytest.approx(np.log(1 / (0.05 + np.exp(-40.0))), abs=0.011)
    # 1.5 x 3.0 s = 4.5 s, rounded up to the next of 1, 2, 2.5, 5 x 10^k: 5 s
    assert zoom_window(t, [y]) == pytest.approx(5.0)
    # settling at 0.6 s: 0.9 s, but at least 5 % of the 40 s horizon: 2 s
    assert zoom_window(t, [np.exp(-t / 0.2)]) == pytest.approx(2.0)
    # a curve that keeps moving to the end gets no zoom
    assert zoom_window(t, [y, np.sin(t)]) is None


def test_coinciding_curves_get_distinct_styles_and_a_legend_note(runs) -> None:
    fig = plot_errors(runs)
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    lines = {ln.get_label(): ln for ln in _data_lines(ax)}
    assert set(lines) == {"fopid", "copy (= fopid)", "kanayama"}
    same, twin = lines["fopid"], lines["copy (= fopid)"]
    np.testing.assert_array_equal(same.get_ydata(), twin.get_ydata())
    styles = {(ln.get_linestyle(), ln.get_marker()) for ln in lines.values()}
    assert len(styles) == 3
    # the markers of the twins are staggered so both stay visible
    assert same.get_markevery()[0] != twin.get_markevery()[0]


def _rendered_bboxes(fig):
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    return renderer, [ax.get_window_extent(renderer) for ax in fig.axes]


@pytest.mark.slow
@pytest.mark.parametrize("make", [plot_path, plot_errors, plot_position_error])
def test_legends_hide_no_data(runs, make) -> None:
    fig = make(runs)
    renderer, axes_boxes = _rendered_bboxes(fig)
    legends = fig.legends + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
    assert legends, "a legend is drawn"
    for legend in legends:
        box = legend.get_window_extent(renderer)
        for axes_box in axes_boxes:
            assert not box.overlaps(axes_box), (box, axes_box)


def test_early_settling_errors_get_a_zoom_column(runs) -> None:
    fig = plot_errors(runs)
    assert len(fig.axes) == 4  # (speed, heading) x (full, zoom)
    full, zoom = fig.axes[0], fig.axes[1]
    first = runs["fopid"]
    t = first.t
    assert full.get_xlim()[1] >= t[-1] - 1e-9
    window = zoom_window(
        t,
        [r.speed_error[0] for r in runs.values()] + [r.heading_error[0] for r in runs.values()],
    )
    assert zoom.get_xlim() == pytest.approx((t[0], window))
    assert window < 0.5 * t[-1]
    # the zoomed y range holds every sample shown in the window
    inside = t <= window
    lo, hi = zoom.get_ylim()
    for run in runs.values():
        shown = run.speed_error[0][inside]
        assert lo <= shown.min() and shown.max() <= hi


def test_position_error_is_in_cm(runs) -> None:
    fig = plot_position_error(runs)
    ax = fig.axes[0]
    assert ax.get_ylabel() == "position error [cm]"
    line = next(ln for ln in _data_lines(ax) if ln.get_label() == "kanayama")
    np.testing.assert_allclose(line.get_ydata(), 100 * runs["kanayama"].position_error[0])


def test_voltage_plots_draw_the_runs_voltage_limit(runs) -> None:
    fig = plot_voltages(runs)
    for ax in fig.axes:
        limits = sorted(
            float(line.get_ydata()[0])
            for line in ax.get_lines()
            if line.get_color() == LIMIT_STYLE["color"]
        )
        assert limits == [-24.0, 24.0], ax.get_ylabel()
        assert "[V]" in ax.get_ylabel() and "$" not in ax.get_ylabel()
    labels = [text.get_text() for legend in fig.legends for text in legend.get_texts()]
    assert "±24 V limit" in labels
    # an explicit limit wins over the runs' own
    explicit = plot_voltages(runs, voltage_limit=12.0).axes[0]
    drawn = {
        abs(float(ln.get_ydata()[0]))
        for ln in explicit.get_lines()
        if ln.get_color() == LIMIT_STYLE["color"]
    }
    assert drawn == {12.0}
