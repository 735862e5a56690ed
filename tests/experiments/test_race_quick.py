"""The quick race's budget: one number for every optimiser, and room for LM's first step and
Adam's two with every policy class (the budget's arithmetic, on a cheap stand-in objective)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("cma")

from agvtrack.experiments import race


class _LinearObjective(race.ClosedLoopObjective):
    """The training objective's counting (its runs, steps per vector and budget), residuals of
    a random linear least-squares problem instead of simulations: seconds, not minutes."""

    def __init__(self, policy: race.PolicyClass, settings: race.RaceSettings) -> None:
        super().__init__(
            policy, settings.training_suite(), settings.training_runs, budget=settings.budget
        )
        rng = np.random.default_rng(0)
        n = policy.n_params
        self.matrix = rng.standard_normal((2 * n, n)) / np.sqrt(n)
        self.target = rng.standard_normal(n)

    def residuals(self, thetas: np.ndarray) -> np.ndarray:
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        self.charge(thetas.shape[0])
        return (thetas - self.target) @ self.matrix.T


def test_the_quick_budgets() -> None:
    # nn_tracker's quick race keeps its budget (and every number docs/race.md reports of it)
    assert race.RaceSettings.quick().budget == race.QUICK_BUDGET == 250_000
    preview = race.RaceSettings.quick("nn_preview")
    assert preview.policy == "nn_preview"
    # 389 vectors × 750 vehicle-steps per Jacobian: two, and LM's base point and five trials
    assert race.jacobian_steps(race.make_policy(preview), preview) == 389 * 750
    assert preview.budget == (2 * 389 + 6) * 750 == 588_000
    for name in race.POLICIES:
        settings = race.RaceSettings.quick(name)
        settings.check()
        policy = race.make_policy(settings)
        assert settings.budget >= race.QUICK_JACOBIANS * race.jacobian_steps(policy, settings)
        assert settings.budget_checkpoints()[-1] == settings.budget


@pytest.mark.parametrize("policy_name", race.POLICIES)
def test_every_optimiser_gets_the_same_quick_budget(
    policy_name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    settings = race.RaceSettings.quick(policy_name)
    policy = race.make_policy(settings)
    given: dict[str, int | None] = {}

    def recorder(name: str) -> race.Optimizer:
        def run(run: race.OptimizerRun) -> None:
            given[name] = run.objective.budget

        return run

    monkeypatch.setattr(race, "_OPTIMIZER_RUNS", {n: recorder(n) for n in race.OPTIMIZERS})
    for name in race.OPTIMIZERS:
        race.train_one(name, policy, policy.initial_weights(0), 0, settings)
    assert set(given) == set(race.OPTIMIZERS)
    assert set(given.values()) == {settings.budget}


@pytest.mark.parametrize("policy_name", race.POLICIES)
@pytest.mark.parametrize("optimizer, steps", [("lm", 1), ("adam", race.QUICK_JACOBIANS)])
def test_lm_and_adam_step_within_the_quick_budget(
    policy_name: str, optimizer: str, steps: int
) -> None:
    """LM logs a step once the Jacobian at its new point is in: its base point, two
    Jacobians and one trial; Adam steps once per Jacobian."""
    settings = race.RaceSettings.quick(policy_name)
    policy = race.make_policy(settings)
    objective = _LinearObjective(policy, settings)
    theta0 = policy.initial_weights(0)
    log = race.WeightLog()
    log.record(0, theta0)
    race._OPTIMIZER_RUNS[optimizer](
        race.OptimizerRun(policy, objective, theta0.copy(), 0, settings, log)
    )
    updates = len(log.entries) - 1
    assert updates >= steps, f"{optimizer} took {updates} steps in {settings.budget}"
    assert 0 < objective.steps <= settings.budget
    assert all(entry[0] <= settings.budget for entry in log.entries)
    assert not np.array_equal(log.entries[-1][2], theta0)
