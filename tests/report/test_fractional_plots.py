"""The Bode plot, now in agvtrack.report, draws the numbers of agvtrack.fractional.frequency."""

from __future__ import annotations

import numpy as np
import pytest

from agvtrack.fractional import (
    approximation_error,
    approximation_response,
    discretize,
    fractional_power_response,
    oustaloup,
    zpk_frequency_response,
)
from agvtrack.report.fractional_plots import bode_plot


def test_bode_plot_draws_the_error_of_each_approximation() -> None:
    w = np.logspace(-3, 3, 200)
    zpk = oustaloup(0.5)
    digital = discretize(zpk, 0.01)
    fig = bode_plot(
        w,
        fractional_power_response(0.5, w),
        {"oustaloup": zpk, "tustin 10 ms": digital},
        band=(1e-3, 1e3),
    )
    axes = fig.get_axes()
    assert len(axes) == 4
    expected, _ = approximation_error(
        zpk_frequency_response(zpk, w), fractional_power_response(0.5, w)
    )
    np.testing.assert_allclose(axes[1].get_lines()[0].get_ydata(), expected)
    # the digital filter is drawn below its Nyquist frequency only (NaN above)
    digital_mag = axes[0].get_lines()[2].get_ydata()
    nyquist = np.pi / 0.01
    assert np.all(np.isnan(digital_mag[w >= nyquist]))
    assert np.all(np.isfinite(digital_mag[w < nyquist]))


def test_approximation_response_checks_shapes_and_frequencies() -> None:
    w = np.logspace(-1, 1, 5)
    with pytest.raises(ValueError, match="shape"):
        approximation_response(np.ones(4, dtype=complex), w)
    with pytest.raises(ValueError, match="> 0"):
        approximation_response(oustaloup(0.5), np.array([0.0, 1.0]))


def test_the_plot_lives_in_report_only() -> None:
    # agvtrack.fractional is core: reaching up into report for the plot would close a cycle
    import agvtrack.fractional as fractional

    assert not hasattr(fractional, "bode_plot")
    assert bode_plot.__module__ == "agvtrack.report.fractional_plots"
