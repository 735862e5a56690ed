"""Pieces of the experiment's stages that the end-to-end tests do not isolate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agvtrack.experiments.paper import _correlation
from agvtrack.report.training_plots import regression_stats


def test_training_r_is_the_r_the_regression_figures_print() -> None:
    rng = np.random.default_rng(3)
    t = rng.standard_normal(200)
    y = 0.8 * t + 0.1 * rng.standard_normal(200)
    assert _correlation(t, y) == regression_stats(t, y)[0]  # the same bits
    assert math.isnan(_correlation(t, np.full_like(t, 0.5)))
    assert math.isnan(regression_stats(t, np.full_like(t, 0.5))[0])
    assert math.isnan(_correlation(np.ones(5), t[:5]))
    with pytest.raises(ValueError, match="no values"):
        _correlation(np.array([]), np.array([]))
