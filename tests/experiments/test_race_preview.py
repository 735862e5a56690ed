"""The preview tracker (``nn_preview``) as a race policy: learning, budgets, the env's law."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from functools import partial
from importlib import resources

import numpy as np
import pytest

pytest.importorskip("cma")

from agvtrack.control.nn_tracker import OUTPUT_SCALE
from agvtrack.control.preview_tracker import (
    STAGE1_WEIGHTS,
    PreviewTrackerController,
    load_weights,
)
from agvtrack.errors import ConfigError
from agvtrack.experiments import race

#: tiny_race (tests/experiments/conftest.py): the race's settings of seconds, not minutes; here
#: with nn_preview, 400 vehicle-steps per parameter vector, so one LM Jacobian of the 388
#: parameters and the base costs 155 600
TinyRace = Callable[..., race.RaceSettings]


@pytest.fixture(scope="module")
def tiny(tiny_race: TinyRace) -> TinyRace:
    """``tiny(**changes)``: the tiny settings with ``policy = "nn_preview"``."""
    return partial(tiny_race, "nn_preview")


@pytest.fixture(scope="module")
def policy() -> race.PreviewTrackerPolicy:
    return race.PreviewTrackerPolicy()


def weak_start(policy: race.PreviewTrackerPolicy, settings: race.RaceSettings) -> np.ndarray:
    """The shipped stage-1 law with its network's output layer times 0.3 (integral gains
    kept): it tracks, worse, and leaves room to learn on a tiny budget."""
    theta = policy.imitation_start(settings, [0])[0]
    w1, b1, w2, b2 = policy.layers(theta)
    return policy.with_layers(theta, w1, b1, 0.3 * w2, 0.3 * b2)


def test_the_class_is_the_shipped_law(policy: race.PreviewTrackerPolicy, tiny: TinyRace) -> None:
    # the imitation start is stage 1 (the teacher's imitation), not the shipped stage 2
    with resources.as_file(resources.files("agvtrack") / "data" / STAGE1_WEIGHTS) as path:
        net, gains, _ = load_weights(path)
    assert policy.n_params == net.n_params + 2 == 388 and policy.n_features == 29
    starts = policy.imitation_start(tiny(), [0, 1])
    for theta in starts.values():
        assert np.array_equal(theta, np.concatenate((net.get_params(), gains)))
    w1, b1, w2, b2 = policy.layers(starts[0])
    assert w1.shape == (12, 29) and w2.shape == (2, 12)
    assert np.array_equal(policy.with_layers(starts[0], w1, b1, w2, b2), starts[0])
    scratch = policy.initial_weights(3)
    assert scratch.shape == (388,) and np.array_equal(scratch[-2:], [0.0, 0.0])
    assert not np.array_equal(scratch, policy.initial_weights(4))
    assert isinstance(race.make_policy(tiny()), race.PreviewTrackerPolicy)
    assert isinstance(race.make_policy(race.RaceSettings()), race.NNTrackerPolicy)


def test_an_unknown_policy_is_refused() -> None:
    with pytest.raises(ConfigError, match="race.policy"):
        replace(race.RaceSettings(), policy="nn_lqr").check()
    from agvtrack.cli import _choices

    assert _choices.RACE_POLICIES == race.POLICIES


@pytest.mark.parametrize("name", ["lm", "cma"])
def test_learning_improves_the_held_out_score(
    name: str, policy: race.PreviewTrackerPolicy, tiny: TinyRace
) -> None:
    # LM: two Jacobians (311 200 steps) and its trials; CMA-ES: about 49 generations of 20
    settings = tiny(budget=400_000)
    theta0 = weak_start(policy, tiny())
    log, used = race.train_one(name, policy, theta0, 0, settings)
    assert 0 < used <= settings.budget
    assert all(steps <= settings.budget for steps, _, _ in log.entries)
    holdout = race.ClosedLoopObjective(
        policy, settings.holdout_suite(), settings.holdout_runs, extra_draws=False
    )
    start, end = np.median(holdout.position_rmse(np.stack([theta0, log.entries[-1][2]])), axis=1)
    assert end < 0.9 * start


def test_lm_stops_before_a_jacobian_beyond_the_budget(
    policy: race.PreviewTrackerPolicy, tiny: TinyRace
) -> None:
    """389 vectors × 400 steps = 155 600 per Jacobian: 150 000 steps buy the base only."""
    settings = tiny(budget=150_000)
    log, used = race.train_one("lm", policy, weak_start(policy, tiny()), 0, settings)
    assert used == 400 and len(log.entries) == 1


def test_rl_keeps_its_budget_and_the_integral_gains(
    policy: race.PreviewTrackerPolicy, tiny: TinyRace
) -> None:
    pytest.importorskip("stable_baselines3")
    settings = tiny(budget=1_500)
    theta0 = weak_start(policy, tiny())
    log, used = race.train_one("ppo", policy, theta0, 0, settings)
    # 2 scenarios × 2 members = 4 vehicle-steps per env step: stops at the last whole step
    assert used == 1_500 - 1_500 % 4
    assert log.entries[-1][0] == used
    assert all(np.array_equal(theta[-2:], theta0[-2:]) for _, _, theta in log.entries)


def _drive(policy: race.PreviewTrackerPolicy, controller, config, members: int = 1):
    """Run the policy-form env, the action being ``controller``'s network on the observations
    (float64); the true states after each step and minus the summed rewards."""
    from agvtrack.env.tracker_policy import PolicyFormVecEnv

    theta = controller.theta[0]
    env = PolicyFormVecEnv(policy.rl_form(theta), [config], members=members)
    env.reset()
    controller.reset(members)
    states, total = [], 0.0
    for _ in range(config.n_samples):
        env.step_async(controller.feedback(env.last_features) / OUTPUT_SCALE)
        _, rewards, dones, _ = env.step_wait()
        total -= float(rewards[0])
        if not dones.any():
            states.append(env._infos[0]["state"][0].copy())
    return np.array(states), total, dones


def test_wrapper_env_agrees_with_simulate(
    policy: race.PreviewTrackerPolicy, tiny: TinyRace
) -> None:
    """The policy form's env, the shipped network acting on its observations, is simulate's
    run of the shipped preview tracker (integrators, preview and steering limit included) on
    a reference that reaches the voltage limit."""
    pytest.importorskip("stable_baselines3")
    from agvtrack.env.core import TrackingConfig
    from agvtrack.sim import simulate
    from agvtrack.trajectory import RoundedSquare
    from agvtrack.vehicle import Vehicle

    reference = RoundedSquare(clockwise=True, speed=0.35, duration=4.0)
    theta = policy.imitation_start(tiny(), [0])[0]
    controller = PreviewTrackerController(
        policy.net, theta=theta, reference=reference, voltage_limit=24.0
    )
    expected = simulate(Vehicle(), controller, reference, voltage_limit=24.0)
    config = TrackingConfig(
        reference=reference, voltage_limit=24.0, corridor_width=1e6, initial_pose_std=None
    )
    states, _, dones = _drive(policy, controller, config)
    assert dones.all()
    np.testing.assert_allclose(states, expected.state[0, 1 : config.n_samples], rtol=0, atol=1e-9)
    # the integrators acted: the same run without them is another run
    no_integral = PreviewTrackerController(
        policy.net, theta=np.concatenate((theta[:-2], [0.0, 0.0])), reference=reference,
        voltage_limit=24.0,
    )  # fmt: skip
    other = simulate(Vehicle(), no_integral, reference, voltage_limit=24.0)
    assert np.max(np.abs(other.state[0, 1 : config.n_samples] - states)) > 1e-6


def test_reward_is_minus_the_objective_per_step(
    policy: race.PreviewTrackerPolicy, tiny: TinyRace
) -> None:
    """One vehicle, one episode: minus the summed rewards is the run's cost ½‖r‖²·samples."""
    pytest.importorskip("stable_baselines3")
    from agvtrack.env.core import TrackingConfig
    from agvtrack.sim import simulate
    from agvtrack.trajectory import Circle
    from agvtrack.vehicle import Vehicle

    reference = Circle(duration=1.0)
    theta = policy.imitation_start(tiny(), [0])[0]
    controller = PreviewTrackerController(
        policy.net, theta=theta, reference=reference, voltage_limit=24.0
    )
    config = TrackingConfig(reference=reference, voltage_limit=24.0, corridor_width=1e6)
    _, total, dones = _drive(policy, controller, config)
    assert dones.all()
    result = simulate(Vehicle(), controller, reference, voltage_limit=24.0)
    r = policy.residuals(result, 1)[0] * np.sqrt(result.state.shape[1])
    assert total == pytest.approx(0.5 * float(r @ r), rel=1e-3)
