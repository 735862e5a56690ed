"""The vectorised environment equals N single environments, and simulate for a batch."""

from __future__ import annotations

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.vector import AutoresetMode, SyncVectorEnv

import agvtrack.env  # noqa: F401  (registers the environment)
from agvtrack.control.base import Observation
from agvtrack.control.kanayama import KanayamaController
from agvtrack.env import TrackingEnv, TrackingVectorEnv
from agvtrack.env.core import REFERENCE_FIELDS, reference_sample
from agvtrack.errors import ConfigError
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle

# Short episodes and a narrow corridor, so that members terminate and truncate (and are reset)
# at different steps during the comparison.
SETTINGS = {
    "reference": "random",
    "duration": 1.5,
    "corridor_width": 0.06,
    "measurement_noise": [0.001, 0.001, 0.002, 0.002, 0.001],
    "parameter_variations": {"mass": 0.2, "friction_linear": 0.2, "torque_constant": 0.1},
    "initial_pose_std": [0.02, 0.02, 0.05],
}
# The batched derivative rounds in another order than Vehicle's scalar fast path that a
# single vehicle takes, so a member differs from its single environment by round-off only.
TOLERANCE = 1e-12


def assert_close(a, b, where=""):
    if isinstance(a, dict):
        assert sorted(a) == sorted(b), where
        for key in a:
            assert_close(a[key], b[key], f"{where}.{key}")
        return
    if isinstance(a, tuple):
        assert isinstance(b, tuple) and len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_close(x, y, f"{where}[{k}]")
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype, where
    if a.dtype.kind in "bi":
        assert np.array_equal(a, b), where
    else:
        assert np.abs(a - b).max(initial=0.0) <= TOLERANCE, where


def test_vector_equals_sync_vector_of_single_envs_through_autoresets():
    n = 5
    vec = TrackingVectorEnv(n, **SETTINGS)
    sync = SyncVectorEnv([lambda: TrackingEnv(**SETTINGS) for _ in range(n)])
    assert sync.metadata["autoreset_mode"] == vec.metadata["autoreset_mode"]
    assert vec.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    first = vec.reset(seed=3)
    assert_close(first, sync.reset(seed=3), "reset")
    info = first[1]
    # a tracking controller plus disturbances of growing size: some members stay in the
    # corridor to the end of the episode, others leave it
    controller = KanayamaController()
    controller.reset(n)
    disturbance = np.array([0.0, 0.0, 3.0, 24.0, 48.0])[:, None]
    rng = np.random.default_rng(0)
    ended = {"terminated": 0, "truncated": 0}
    for k in range(400):
        ref = reference_sample({key: info["reference"][key] for key in REFERENCE_FIELDS})
        feedback = controller.step(Observation(0.0, info["measured_state"], ref))
        actions = feedback + disturbance * rng.uniform(-1.0, 1.0, (n, 2))
        mine, theirs = vec.step(actions), sync.step(actions)
        for name, a, b in zip(
            ("obs", "reward", "terminated", "truncated", "info"), mine, theirs, strict=True
        ):
            assert_close(a, b, f"step {k} {name}")
        info = mine[4]
        ended["terminated"] += int(mine[2].sum())
        ended["truncated"] += int(mine[3].sum())
    # both kinds of episode end, and the autoresets after them, were compared
    assert ended["terminated"] >= 5 and ended["truncated"] >= 5
    # a reset with a list of seeds as well
    seeds = [10, 20, 30, 40, 50]
    assert_close(vec.reset(seed=seeds), sync.reset(seed=seeds), "reset with seeds")


def test_next_step_autoreset_ignores_the_action_and_starts_a_new_episode():
    vec = TrackingVectorEnv(2, reference=Circle(duration=0.05), corridor_width=10.0)
    vec.reset(seed=0)
    for _ in range(4):
        *_, terminated, truncated, info = vec.step(np.ones((2, 2)))
        assert not truncated.any()
    obs, rewards, terminated, truncated, info = vec.step(np.ones((2, 2)))
    assert truncated.all() and not terminated.any() and np.all(info["t"] == 0.05)
    first, _ = TrackingEnv(reference=Circle(duration=0.05)).reset(seed=0)
    # the reset step: actions ignored, reward 0, no end flags, the new episode's first sample
    obs_a, rewards_a, term_a, trunc_a, info_a = vec.step(np.array([[24.0, -24.0], [-5.0, 7.0]]))
    assert rewards_a.tolist() == [0.0, 0.0]
    assert not term_a.any() and not trunc_a.any()
    assert np.all(info_a["t"] == 0.0) and np.all(info_a["voltages"] == 0.0)
    assert np.array_equal(obs_a[0], first) and np.array_equal(obs_a[1], first)


def test_reset_options_other_than_the_initial_state_are_refused_by_name():
    vec = TrackingVectorEnv(2)
    with pytest.raises(ConfigError, match=r"reset options: got \['speed'\]"):
        vec.reset(seed=0, options={"speed": 1.0, "initial_state": np.zeros((2, 5))})
    with pytest.raises(ConfigError, match="reset options initial_state"):
        vec.reset(seed=0, options={"initial_state": np.zeros((3, 5))})


@pytest.mark.slow
def test_vector_with_a_batched_controller_reproduces_simulate_for_the_batch_bit_for_bit():
    n = 4
    rng = np.random.default_rng(1)
    start = np.zeros((n, 5))
    start[:, :3] = rng.normal(0.0, 0.03, (n, 3))
    reference = Circle(duration=5.0)
    vec = TrackingVectorEnv(n, reference=reference, corridor_width=10.0)
    controller = KanayamaController()
    obs, info = vec.reset(seed=0, options={"initial_state": start})
    controller.reset(n)
    states = [info["state"]]
    for _ in range(500):
        ref = reference_sample(
            {k: info["reference"][k][0] for k in info["reference"] if k[0] != "_"}
        )
        voltages = np.clip(
            controller.step(Observation(info["t"][0], info["measured_state"], ref)), -24, 24
        )
        obs, _, terminated, truncated, info = vec.step(voltages)
        states.append(info["state"])
    assert truncated.all() and not terminated.any()
    result = simulate(
        Vehicle(), KanayamaController(), reference, initial_state=start, voltage_limit=24.0
    )
    assert np.array_equal(np.stack(states, axis=1), result.state)


def test_make_vec_uses_the_vector_entry_point():
    vec = gymnasium.make_vec(
        "agvtrack/Tracking-v0",
        num_envs=3,
        vectorization_mode="vector_entry_point",
        voltage_limit=10.0,
    )
    assert isinstance(vec.unwrapped, TrackingVectorEnv)
    obs, info = vec.reset(seed=0)
    assert obs.shape == (3, 8) and vec.action_space.shape == (3, 2)
    assert vec.action_space.high.max() == 10.0
    assert obs in vec.observation_space


def test_vector_bad_input():
    with pytest.raises(ConfigError, match="num_envs"):
        TrackingVectorEnv(0)
    vec = TrackingVectorEnv(2)
    with pytest.raises(RuntimeError, match="reset"):
        vec.step(np.zeros((2, 2)))
    with pytest.raises(ConfigError, match="seed"):
        vec.reset(seed=[1, 2, 3])
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros(2))
