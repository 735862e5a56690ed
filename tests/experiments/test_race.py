"""The optimiser race: budgets counted by hand, learning, the RL wrapper against simulate."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cma")

from agvtrack.control.nn_tracker import OUTPUT_SCALE, load_shipped
from agvtrack.errors import ConfigError
from agvtrack.experiments import race
from agvtrack.experiments.suites import TRAINING_SUITE

#: tiny_race (tests/experiments/conftest.py): the race's settings of seconds, not minutes
TinyRace = Callable[..., race.RaceSettings]


def weak_start(policy: race.NNTrackerPolicy) -> np.ndarray:
    """The shipped network with its output layer times 0.3: tracks, and leaves room to learn
    (a scratch network runs away on most held-out runs, where no score improves)."""
    w1, b1, w2, b2 = policy.layers(load_shipped()[0].get_params())
    return policy.from_layers(w1, b1, 0.3 * w2, 0.3 * b2)


@pytest.fixture(scope="module")
def policy() -> race.NNTrackerPolicy:
    return race.NNTrackerPolicy()


def test_counting_by_hand(policy: race.NNTrackerPolicy) -> None:
    circle = replace(TRAINING_SUITE[0], duration=1.0)
    objective = race.ClosedLoopObjective(policy, [circle], runs=2, budget=700)
    # 2 runs × 100 controller samples per weight vector
    assert objective.steps_per_vector() == 200
    thetas = np.stack([policy.initial_weights(s) for s in range(3)])
    r = objective.residuals(thetas)
    assert r.shape[0] == 3 and objective.steps == 600
    with pytest.raises(race.BudgetExhausted):
        objective.residuals(thetas[:1])  # 600 + 200 > 700: refused before simulating
    assert objective.steps == 600


def test_policy_layers_round_trip(policy: race.NNTrackerPolicy) -> None:
    theta = policy.initial_weights(3)
    w1, b1, w2, b2 = policy.layers(theta)
    assert w1.shape == (8, 8) and w2.shape == (2, 8)
    assert np.array_equal(policy.from_layers(w1, b1, w2, b2), theta)


@pytest.mark.parametrize("name", ["lm", "cma", "adam"])
def test_budget_is_kept(name: str, policy: race.NNTrackerPolicy, tiny_race: TinyRace) -> None:
    settings = tiny_race(budget=120_000)
    log, used = race.train_one(name, policy, policy.initial_weights(0), 0, settings)
    assert 0 < used <= settings.budget
    assert all(steps <= settings.budget for steps, _, _ in log.entries)
    assert len(log.entries) >= 2


@pytest.mark.parametrize("name", ["lm", "cma"])
def test_learning_improves_the_held_out_score(
    name: str, policy: race.NNTrackerPolicy, tiny_race: TinyRace
) -> None:
    settings = tiny_race(budget=250_000)
    theta0 = weak_start(policy)
    log, _ = race.train_one(name, policy, theta0, 0, settings)
    holdout = race.ClosedLoopObjective(
        policy, settings.holdout_suite(), settings.holdout_runs, extra_draws=False
    )
    start, end = np.median(holdout.position_rmse(np.stack([theta0, log.entries[-1][2]])), axis=1)
    assert end < 0.9 * start


def test_settings_refuse_bad_values() -> None:
    with pytest.raises(ConfigError, match="race.optimizers"):
        replace(race.RaceSettings(), optimizers=("lm", "bfgs")).check()
    with pytest.raises(ConfigError, match="race.seeds"):
        replace(race.RaceSettings(), seeds=0).check()
    with pytest.raises(ConfigError, match="race.training_scenarios"):
        replace(race.RaceSettings(), training_scenarios=("nowhere",)).check()
    race.RaceSettings().check()
    race.RaceSettings.quick().check()
    assert race.RaceSettings().budget_checkpoints()[-1] == race.RaceSettings().budget


@pytest.mark.parametrize("name", ["ppo", pytest.param("sac", marks=pytest.mark.slow)])
def test_rl_keeps_its_budget(name: str, policy: race.NNTrackerPolicy, tiny_race: TinyRace) -> None:
    pytest.importorskip("stable_baselines3")
    settings = tiny_race(budget=1_500)
    log, used = race.train_one(name, policy, policy.initial_weights(0), 0, settings)
    # 2 scenarios × 2 members = 4 vehicle-steps per env step: stops at the last whole step
    assert used == 1_500 - 1_500 % 4
    assert log.entries[-1][0] == used


def test_wrapper_env_agrees_with_simulate(policy: race.NNTrackerPolicy) -> None:
    """The policy form's env, driven by the network on its observations, is simulate's run."""
    pytest.importorskip("stable_baselines3")
    from agvtrack.env.core import TrackingConfig
    from agvtrack.env.tracker_policy import PolicyFormVecEnv
    from agvtrack.sim import simulate
    from agvtrack.trajectory import Lemniscate
    from agvtrack.vehicle import Vehicle

    net, _ = load_shipped()
    controller = policy.controller(net.get_params()[None, :])
    reference = Lemniscate(duration=3.0)
    expected = simulate(Vehicle(), controller, reference, voltage_limit=24.0)
    config = TrackingConfig(reference=reference, voltage_limit=24.0, corridor_width=1e6)
    env = PolicyFormVecEnv(policy, [config], members=1)
    env.reset()
    controller.reset(1)
    states = []
    for _ in range(config.n_samples - 1):
        outputs = controller.feedback(env.last_features) / OUTPUT_SCALE
        env.step_async(outputs)
        obs, rewards, dones, _ = env.step_wait()
        states.append(env._infos[0]["state"][0].copy())
        assert np.all(rewards <= 0) and not dones.any()
    np.testing.assert_allclose(
        np.array(states), expected.state[0, 1 : config.n_samples], rtol=0, atol=1e-9
    )


def test_reward_is_minus_the_objective_per_step(policy: race.NNTrackerPolicy) -> None:
    """One vehicle, one episode: minus the summed rewards is the run's cost ½‖r‖²·samples."""
    pytest.importorskip("stable_baselines3")
    from agvtrack.env.core import TrackingConfig
    from agvtrack.env.tracker_policy import PolicyFormVecEnv
    from agvtrack.sim import simulate
    from agvtrack.trajectory import Circle
    from agvtrack.vehicle import Vehicle

    net, _ = load_shipped()
    controller = policy.controller(net.get_params()[None, :])
    reference = Circle(duration=1.0)
    config = TrackingConfig(reference=reference, voltage_limit=24.0, corridor_width=1e6)
    env = PolicyFormVecEnv(policy, [config], members=1)
    env.reset()
    controller.reset(1)
    total = 0.0
    for _ in range(config.n_samples):
        env.step_async(controller.feedback(env.last_features) / OUTPUT_SCALE)
        _, rewards, dones, _ = env.step_wait()
        total -= float(rewards[0])
    assert dones.all()
    result = simulate(Vehicle(), controller, reference, voltage_limit=24.0)
    r = policy.residuals(result, 1)[0] * np.sqrt(result.state.shape[1])
    # the residuals also count the initial sample's errors (zero here: started on the path)
    assert total == pytest.approx(0.5 * float(r @ r), rel=1e-3)


@pytest.mark.parametrize("name", ["cma", pytest.param("ppo", marks=pytest.mark.slow)])
def test_same_seed_same_bits(name: str, policy: race.NNTrackerPolicy, tiny_race: TinyRace) -> None:
    if name == "ppo":
        pytest.importorskip("stable_baselines3")
    # one reference, one member: PPO's rollout is 2048 steps, so 2100 steps hold one update
    settings = tiny_race(
        budget=2_100 if name == "ppo" else 30_000,
        training_scenarios=("train_circle",),
        rl_members=1,
    )
    theta0 = weak_start(policy)
    first, used = race.train_one(name, policy, theta0, 1, settings)
    second, again = race.train_one(name, policy, theta0, 1, settings)
    assert used == again and len(first.entries) == len(second.entries) >= 2
    for (s1, _, t1), (s2, _, t2) in zip(first.entries, second.entries, strict=True):
        assert s1 == s2 and np.array_equal(t1, t2)
    assert not np.array_equal(first.entries[-1][2], theta0)  # it did learn something


@pytest.mark.slow
def test_two_processes_give_the_same_bits(
    policy: race.NNTrackerPolicy, tiny_race: TinyRace
) -> None:
    """RL runs in a worker beside the main process: the same race.json numbers."""
    pytest.importorskip("stable_baselines3")
    settings = tiny_race(
        optimizers=("lm", "ppo"),
        seeds=2,
        initialisations=("scratch",),
        budget=5_000,
        checkpoints=2,
        training_scenarios=("train_circle",),
        holdout_duration=2.0,
        evaluation_duration=2.0,
    )
    one = race.run_race(settings, jobs=1)
    two = race.run_race(settings, jobs=2)
    for name in ("lm", "ppo"):
        for a, b in zip(
            one["optimizers"][name]["runs"], two["optimizers"][name]["runs"], strict=True
        ):
            assert a["holdout_rmse"] == b["holdout_rmse"] and a["total_steps"] == b["total_steps"]
    assert (
        one["final_evaluation"]["scratch"]["optimizers"]["ppo"]["position_rmse"].tolist()
        == two["final_evaluation"]["scratch"]["optimizers"]["ppo"]["position_rmse"].tolist()
    )


def test_wrapper_refuses_a_member_that_ends_early(policy: race.NNTrackerPolicy) -> None:
    """A member leaving a narrow corridor would restart alone, out of step: refused."""
    pytest.importorskip("stable_baselines3")
    from agvtrack.env.core import TrackingConfig
    from agvtrack.env.tracker_policy import PolicyFormVecEnv
    from agvtrack.trajectory import Circle

    config = TrackingConfig(
        reference=Circle(duration=2.0), corridor_width=1e-3, initial_pose_std=(0.05, 0.05, 0.0)
    )
    env = PolicyFormVecEnv(policy, [config], members=2)
    env.reset()
    with pytest.raises(RuntimeError, match="terminated before the episode's end"):
        for _ in range(config.n_samples):
            env.step_async(np.zeros((2, 2)))
            env.step_wait()


def test_a_race_writes_nothing_in_the_temporary_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, tiny_race: TinyRace
) -> None:
    """stable-baselines3's default logger makes an SB3-<date> folder in the temporary
    directory on every learn(): the race gives it a logger without a folder."""
    pytest.importorskip("stable_baselines3")
    import tempfile

    # torch makes its own cache folder (torchinductor_<user>) in the temporary directory once
    # per process, when torch._dynamo is first imported (torch.optim imports it): imported
    # before the temporary directory moves, so that what is left to see is the race's own
    import torch._dynamo  # noqa: F401

    from agvtrack.app.race import run_race_pipeline

    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setenv("TMPDIR", str(scratch))
    monkeypatch.setattr(tempfile, "tempdir", None)
    assert tempfile.gettempdir() == str(scratch)
    settings = tiny_race(
        optimizers=("lm", "ppo"),
        initialisations=("scratch",),
        budget=600,
        checkpoints=1,
        training_scenarios=("train_circle",),
        holdout_duration=1.0,
        evaluation_duration=1.0,
    )
    run_race_pipeline(settings, tmp_path / "race", progress=False, log=lambda line: None)
    assert (tmp_path / "race" / "race.json").is_file()
    assert sorted(p.name for p in scratch.iterdir()) == []
