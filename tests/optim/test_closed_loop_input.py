"""Closed-loop LM: bad weights and diverging starts are errors, not "gradient test met"."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agvtrack.control.neural import NeuralController
from agvtrack.errors import ConfigError
from agvtrack.experiments.closed_loop import (
    DIVERGED_RESIDUAL,
    ClosedLoopProblem,
    optimize_closed_loop,
)
from agvtrack.nn import MLP
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle


def _controller():
    return NeuralController(
        MLP((3, 7, 1), ("tansig", "purelin"), seed=0),
        MLP((3, 10, 1), ("purelin", "tansig"), seed=1),
    )


def _problem(**kwargs):
    kwargs.setdefault("duration", 1.0)
    return ClosedLoopProblem(_controller(), Vehicle(), Circle(duration=1.0), **kwargs)


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("heading_weight", math.inf),
        ("speed_weight", math.nan),
        ("position_weight", -1.0),
        ("duration", 0.0),
        ("fd_step", math.inf),
        ("subsample", 0),
    ],
)
def test_bad_settings_name_the_field(name, value):
    with pytest.raises(ConfigError, match=f"^closed_loop.{name}: got") as info:
        _problem(**{name: value})
    assert info.value.field == f"closed_loop.{name}"


def test_all_weights_zero_is_refused():
    with pytest.raises(ConfigError, match="at least one residual weight"):
        _problem(heading_weight=0.0, speed_weight=0.0)


class _AlwaysDiverges(ClosedLoopProblem):
    """Every run diverges: residuals are the diverged constant and the Jacobian is zero."""

    def residuals(self, theta):
        self.n_diverged += 1
        return np.full(8, DIVERGED_RESIDUAL)

    def jacobian(self, theta):
        return np.zeros((8, np.size(theta)))


def test_diverging_start_is_an_error_not_a_converged_fit():
    problem = _AlwaysDiverges(_controller(), Vehicle(), Circle(duration=1.0), duration=1.0)
    with pytest.raises(ConfigError, match="^theta0: got 'weights whose closed loop diverges'"):
        optimize_closed_loop(problem, problem.controller.get_params())


def test_theta0_of_the_wrong_size_is_refused():
    problem = _problem()
    with pytest.raises(ConfigError, match="^theta0: got"):
        optimize_closed_loop(problem, np.zeros(3))
