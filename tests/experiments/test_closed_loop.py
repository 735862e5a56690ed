"""The closed-loop LM outcome: its counters come from the problem, its summary from its fields."""

from __future__ import annotations

import numpy as np
import pytest

from agvtrack.control.neural import NeuralController
from agvtrack.errors import ConfigError
from agvtrack.experiments.closed_loop import ClosedLoopProblem, optimize_closed_loop
from agvtrack.nn import MLP
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle


def test_the_outcome_counts_the_problems_simulations_and_summarises_itself() -> None:
    controller = NeuralController(
        MLP((3, 7, 1), ("tansig", "purelin"), seed=0),
        MLP((3, 10, 1), ("purelin", "tansig"), seed=1),
    )
    problem = ClosedLoopProblem(controller, Vehicle(), Circle(duration=1.0), duration=1.0)
    theta0 = controller.get_params()
    outcome = optimize_closed_loop(problem, theta0, iterations=1, max_nfev=2)
    # one start run, one batched Jacobian run of n_params members, then the trial steps
    assert outcome.n_sims == problem.n_sims >= 2
    assert outcome.n_members == problem.n_members >= 1 + theta0.size
    assert (outcome.n_diverged, outcome.sim_seconds) == (problem.n_diverged, problem.sim_seconds)
    assert outcome.sim_seconds > 0
    summary = outcome.summary()
    assert summary == {
        "cost": outcome.cost.tolist(),
        "iterations": outcome.nit,
        "nfev": outcome.nfev,
        "message": outcome.message,
        "simulations": problem.n_sims,
        "simulated_members": problem.n_members,
        "diverged_members": problem.n_diverged,
        "n_params": theta0.size,
    }
    assert np.isfinite(summary["cost"]).all() and summary["cost"][-1] <= summary["cost"][0]


def test_the_jacobian_in_parts_of_members_is_the_same_bits() -> None:
    controller = NeuralController(
        MLP((3, 7, 1), ("tansig", "purelin"), seed=0),
        MLP((3, 10, 1), ("purelin", "tansig"), seed=1),
    )
    theta = controller.get_params()
    whole = ClosedLoopProblem(controller, Vehicle(), Circle(duration=2.0), duration=2.0)
    expected = whole.jacobian(theta)
    rng = np.random.default_rng(0)
    members = theta + 0.05 * rng.normal(size=(9, theta.size))
    expected_members = whole.residuals_of(whole.run(members))
    for per_run in (2, 5, 16, 200):
        parts = ClosedLoopProblem(
            controller, Vehicle(), Circle(duration=2.0), duration=2.0, members_per_run=per_run
        )
        jac = parts.jacobian(theta)
        assert jac.tobytes() == expected.tobytes(), per_run
        # one simulation of 1 + n_params members, as counted for the whole batch
        assert (parts.n_sims, parts.n_members, parts.n_diverged) == (1, theta.size + 1, 0)
        residuals, diverged = parts.member_residuals(members)  # 9 members: never one alone
        assert residuals.tobytes() == expected_members.tobytes() and not diverged.any()
    assert np.abs(expected).max() > 0


def test_members_per_run_must_be_a_positive_integer() -> None:
    controller = NeuralController(MLP((3, 7, 1), seed=0), MLP((3, 10, 1), seed=1))
    for bad in (0, 1, -3, 2.5, True, "8"):
        with pytest.raises(ConfigError, match="closed_loop.members_per_run"):
            ClosedLoopProblem(controller, Vehicle(), Circle(duration=1.0), members_per_run=bad)
