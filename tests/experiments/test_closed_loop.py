"""The closed-loop LM outcome: its counters come from the problem, its summary from its fields."""

from __future__ import annotations

import numpy as np

from agvtrack.control.neural import NeuralController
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
