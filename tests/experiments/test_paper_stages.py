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


def test_the_training_samples_train_the_same_bits_from_a_quarter_of_the_memory() -> None:
    from agvtrack.experiments.paper import (
        ExperimentConfig,
        ExperimentSetup,
        teacher_data,
        train_network,
        training_samples,
    )

    config = ExperimentConfig.model_validate(
        {
            "duration": 2.0,
            "seed": 3,
            "data": {"duration": 2.0, "members_per_reference": 2, "stride": 4},
            "training": {"epochs": 3},
        }
    )
    data = teacher_data(ExperimentSetup.of(config))
    samples = training_samples(data, config.data.stride)
    for loop in ("heading", "speed"):
        assert samples.features[loop].nbytes * 4 == data.features[loop].nbytes
        full = train_network(data, loop, config, seed=7)
        part = train_network(samples, loop, config, seed=7, stride=1)
        assert np.array_equal(part.X, full.X) and np.array_equal(part.Y, full.Y)
        assert np.array_equal(part.net.params, full.net.params)
        assert part.stats == full.stats
    assert samples.errors == {}
    assert np.array_equal(samples.t, data.t[::4])
