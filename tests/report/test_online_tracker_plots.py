"""The figure of the online-adaptation experiment."""

from __future__ import annotations

import numpy as np
import pytest

from agvtrack.experiments.online_tracker import OnlineTrackerResult, OnlineTrackerSettings
from agvtrack.report.online_tracker_plots import plot_adaptation, save_online_tracker_figures


def _result():
    t = np.linspace(0.0, 30.0, 301)
    rng = np.random.default_rng(0)
    errors = {
        name: {
            plant: {kind: rng.uniform(0, 0.01, (4, t.size)) for kind in ("fixed", "adaptive")}
            for plant in ("payload", "nominal")
        }
        for name in ("circle", "lemniscate_bernoulli")
    }
    settings = OnlineTrackerSettings(seeds=4, duration=30.0, change_time=15.0)
    return OnlineTrackerResult(settings, t, errors, {}, {}, {}, 0.0)


@pytest.mark.slow
def test_panels_show_the_median_in_mm_with_the_change_marked(tmp_path):
    result = _result()
    fig = plot_adaptation(result)
    axes = fig.axes
    assert len(axes) == 4
    ax = axes[0]  # circle, payload
    medians = [
        line
        for line in ax.get_lines()
        if line.get_label() in ("tracker, fixed", "tracker + online LM")
    ]
    np.testing.assert_allclose(
        medians[1].get_ydata(),
        1e3 * np.median(result.position_error["circle"]["payload"]["adaptive"], axis=0),
    )
    assert [x for line in ax.get_lines() for x in np.atleast_1d(line.get_xdata())[:1]].count(
        15.0
    ) == 1
    assert not any(
        np.atleast_1d(line.get_xdata())[0] == 15.0 and len(line.get_xdata()) == 2
        for line in axes[1].get_lines()
    )
    paths = save_online_tracker_figures(result, tmp_path / "figs")
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
