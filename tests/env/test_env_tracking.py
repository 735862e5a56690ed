"""The single tracking environment: Gymnasium's checker, closed forms, seeding, bad input."""

from __future__ import annotations

import math
import subprocess
import sys
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env

import agvtrack.env
from agvtrack.env import (
    DEFAULT_WEIGHTS,
    OBSERVATION_LABELS,
    TrackingConfig,
    TrackingEnv,
    observation,
    random_reference,
    tracking_reward,
)
from agvtrack.env.core import REFERENCE_FIELDS, plant_step
from agvtrack.errors import ConfigError
from agvtrack.trajectory import Circle, Lemniscate, Line, Sinusoid
from agvtrack.vehicle import Vehicle

# The checker's advice that does not apply here: the action is a voltage in ±voltage_limit by
# design (RescaleAction gives [-1, 1]), and the errors and speeds are unbounded quantities.
ADVISORY = (
    "For Box action spaces, we recommend using a symmetric and normalized space",
    "A Box observation space minimum value is -infinity",
    "A Box observation space maximum value is infinity",
)


def row_of(sample) -> np.ndarray:
    return np.array([float(getattr(sample, name)) for name in REFERENCE_FIELDS])


def run_episode(env, seed, action=(0.0, 0.0), options=None):
    obs, info = env.reset(seed=seed, options=options)
    out = [(obs, 0.0, False, False, info)]
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(np.asarray(action, float))
        out.append((obs, reward, terminated, truncated, info))
        done = terminated or truncated
    return out


# ------------------------------------------------------------------------------ registration
def test_make_registers_the_documented_id():
    env = gymnasium.make("agvtrack/Tracking-v0", voltage_limit=12.0)
    assert isinstance(env.unwrapped, TrackingEnv)
    assert env.spec.id == agvtrack.env.ENV_ID == "agvtrack/Tracking-v0"
    assert env.action_space.high.tolist() == [12.0, 12.0]
    assert env.observation_space.shape == (len(OBSERVATION_LABELS),)
    assert env.observation_space.dtype == np.float64


@pytest.mark.parametrize(
    "settings_",
    [
        {},
        {
            "reference": "random",
            "measurement_noise": [0.001, 0.001, 0.002, 0.002, 0.001],
            "parameter_variations": {"mass": 0.2, "torque_constant": 0.2},
            "initial_pose_std": [0.05, 0.05, 0.05],
        },
    ],
    ids=["paper-circle", "random-noisy-perturbed"],
)
def test_check_env_passes_with_only_advisory_warnings(settings_):
    env = gymnasium.make("agvtrack/Tracking-v0", **settings_).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    messages = [str(w.message) for w in caught]
    unexpected = [m for m in messages if not any(a in m for a in ADVISORY)]
    assert unexpected == []


@pytest.mark.slow
def test_gymnasium_is_imported_only_by_agvtrack_env():
    code = (
        "import sys, agvtrack, agvtrack.sim, agvtrack.control.kanayama, agvtrack.metrics;"
        "print('gymnasium' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_missing_gymnasium_gives_a_clear_error():
    code = "import sys; sys.modules['gymnasium'] = None; import agvtrack.env"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode != 0
    assert "agvtrack[env]" in out.stderr and "ImportError" in out.stderr


# ------------------------------------------------------------------------------ closed forms
def test_zero_voltage_from_rest_stays_at_rest_while_the_reference_leaves():
    speed = 0.25
    env = TrackingEnv(reference=Line(speed=speed, duration=2.0), corridor_width=10.0)
    steps = run_episode(env, seed=0)
    assert len(steps) == 201 and steps[-1][3] and not steps[-1][2]
    for obs, _, _, _, info in steps:
        assert np.array_equal(info["state"], np.zeros(5))
        # reference ahead on +x: along-track error v_d t, nothing else
        assert obs[0] == pytest.approx(speed * info["t"], rel=1e-15, abs=0.0)
        assert obs[1:].tolist() == [0.0, 0.0, 1.0, speed, 0.0, 0.0, 0.0]


@settings(max_examples=60, deadline=None)
@given(
    t=st.floats(0.0, 200.0),
    which=st.sampled_from(["circle", "lemniscate", "sinusoid"]),
    v=st.floats(-2.0, 2.0),
    w=st.floats(-2.0, 2.0),
    along=st.floats(-1.0, 1.0),
    cross=st.floats(-1.0, 1.0),
)
def test_observation_closed_forms(t, which, v, w, along, cross):
    reference = {"circle": Circle(), "lemniscate": Lemniscate(), "sinusoid": Sinusoid()}[which]
    row = row_of(reference.sample(t))
    x_d, y_d, th_d = row[1:4]
    on = np.array([x_d, y_d, th_d, v, w])
    # exactly on the reference: zero errors, the feed-forward and the measured speeds
    assert observation(row, on).tolist() == [0.0, 0.0, 0.0, 1.0, row[4], row[5], v, w]
    # shifted by (along, cross) in the robot frame: errors (-along, -cross), heading error 0
    c, s = math.cos(th_d), math.sin(th_d)
    off = on.copy()
    off[:2] += (c * along - s * cross, s * along + c * cross)
    obs = observation(row, off)
    assert obs[:2] == pytest.approx([-along, -cross], abs=1e-12)
    assert obs[2:4].tolist() == [0.0, 1.0]


def test_observation_heading_error_is_wrapped_difference():
    row = row_of(Circle().sample(25.0))  # θ_d below -π: the wrap matters
    state = np.array([row[1], row[2], row[3] + 2 * math.pi - 0.3, 0.0, 0.0])
    obs = observation(row, state)
    assert obs[2] == pytest.approx(math.sin(0.3), abs=1e-12)
    assert obs[3] == pytest.approx(math.cos(0.3), abs=1e-12)


def test_reward_is_zero_for_perfect_tracking_with_zero_effort_and_weighted_otherwise():
    row = row_of(Circle().sample(7.0))
    on = np.array([*row[1:4], row[4], row[5]])
    assert tracking_reward(row, on, np.zeros(2), DEFAULT_WEIGHTS) == 0.0
    weights = {"along_track": 2.0, "cross_track": 3.0, "heading": 5.0, "speed": 7.0, "effort": 11.0}
    off = on + np.array([0.1, -0.2, -0.05, -0.3, 0.0])  # moved, turned right, slower
    th = off[2]
    dx, dy = row[1] - off[0], row[2] - off[1]
    e1 = math.cos(th) * dx + math.sin(th) * dy  # Kanayama's robot-frame errors
    e2 = -math.sin(th) * dx + math.cos(th) * dy
    expected = -(
        2.0 * e1**2 + 3.0 * e2**2 + 5.0 * 0.05**2 + 7.0 * 0.3**2 + 11.0 * (1.0**2 + 2.0**2)
    )
    assert tracking_reward(row, off, np.array([1.0, 2.0]), weights) == pytest.approx(
        expected, rel=1e-13
    )


def test_steady_line_tracking_with_no_effort_weight_earns_zero_reward():
    speed = 0.3
    voltages = Vehicle().steady_voltages(speed, 0.0)  # the plant's exact steady inverse
    env = TrackingEnv(reference=Line(speed=speed, duration=5.0), weights={"effort": 0.0})
    steps = run_episode(env, 1, voltages, options={"initial_state": [0.0, 0.0, 0.0, speed, 0.0]})
    assert steps[-1][3] and not any(s[2] for s in steps)
    assert max(abs(s[1]) for s in steps) < 1e-24
    assert max(s[4]["position_error"] for s in steps) < 1e-12


def test_reward_of_a_vehicle_at_rest_beside_a_line_is_the_weighted_squares():
    speed, offset = 0.25, 0.1
    env = TrackingEnv(
        reference=Line(speed=speed, duration=1.0),
        weights={"along_track": 2.0, "cross_track": 3.0, "heading": 5.0, "speed": 7.0},
    )
    _, info = env.reset(seed=0, options={"initial_state": [0.0, -offset, 0.0, 0.0, 0.0]})
    _, reward, _, _, info = env.step(np.zeros(2))
    t = info["t"]
    assert reward == pytest.approx(-(2.0 * (speed * t) ** 2 + 3.0 * offset**2 + 7.0 * speed**2))


def test_action_is_clipped_to_the_voltage_limit():
    env = TrackingEnv(voltage_limit=5.0)
    env.reset(seed=0)
    *_, info = env.step(np.array([100.0, -7.0]))
    assert info["voltages"].tolist() == [5.0, -5.0]
    assert env.action_space.contains(info["voltages"])


# ------------------------------------------------------------------------------ episode ends
def test_leaving_the_corridor_terminates_at_the_first_sample_beyond_it():
    # at rest while the reference leaves at 0.25 m/s: distance 0.25 t exceeds 0.101 m at t = 0.41
    env = TrackingEnv(reference=Line(speed=0.25, duration=2.0), corridor_width=0.101)
    steps = run_episode(env, seed=0)
    assert len(steps) == 42
    assert steps[-1][2] and not steps[-1][3]
    assert steps[-1][4]["t"] == pytest.approx(0.41)
    assert steps[-1][4]["position_error"] > 0.101 >= steps[-2][4]["position_error"]


def test_divergence_terminates_and_freezes_the_last_good_state():
    env = TrackingEnv(voltage_limit=1000.0, state_bound=2.0, corridor_width=100.0)
    steps = run_episode(env, seed=0, action=(1000.0, 1000.0))
    obs, _, terminated, truncated, info = steps[-1]
    assert terminated and info["diverged"] and not truncated
    assert np.all(np.abs(info["state"]) <= 2.0) and np.all(np.isfinite(obs))
    assert env.observation_space.contains(obs)
    assert not any(s[4]["diverged"] for s in steps[:-1])


def test_plant_step_freezes_members_whose_state_turns_non_finite():
    def derivative(state, voltages, load):
        out = np.ones_like(state)
        out[0] = np.nan  # member 0 blows up, member 1 moves on
        return out

    state = np.zeros((2, 5))
    new, diverged = plant_step(derivative, state, np.zeros((2, 2)), 0.1, 3, 1e4)
    assert diverged.tolist() == [True, False]
    assert np.array_equal(new[0], state[0])
    assert new[1] == pytest.approx(np.full(5, 0.3))


def test_truncation_at_the_end_of_the_duration():
    env = TrackingEnv(reference=Circle(duration=40.0), duration=0.5, sample_time=0.05, dt=0.01)
    steps = run_episode(env, seed=0, action=(3.0, 3.0))
    assert len(steps) == 11 and steps[-1][3] and not steps[-1][2]
    assert steps[-1][4]["t"] == 0.5
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))


# ------------------------------------------------------------------------------ seeding
RANDOM = {
    "reference": "random",
    "duration": 3.0,
    "measurement_noise": [0.001, 0.001, 0.002, 0.002, 0.001],
    "parameter_variations": {"mass": 0.2, "inertia": 0.2, "torque_constant": 0.1},
    "initial_pose_std": [0.05, 0.05, 0.05],
}


def episode_arrays(env, seed, rng_seed):
    rng = np.random.default_rng(rng_seed)
    obs, info = env.reset(seed=seed)
    out = [obs, info["state"], np.array(list(info["parameters"].values()))]
    for _ in range(100):
        obs, reward, *_, info = env.step(rng.uniform(-24, 24, 2))
        out += [obs, np.array([reward]), info["state"]]
    return np.concatenate([a.ravel() for a in out])


def test_same_seed_same_bits_and_the_next_episode_too():
    a, b = TrackingEnv(**RANDOM), TrackingEnv(**RANDOM)
    assert np.array_equal(episode_arrays(a, 5, 0), episode_arrays(b, 5, 0))
    assert np.array_equal(episode_arrays(a, None, 1), episode_arrays(b, None, 1))
    assert a.reference.to_dict() == b.reference.to_dict()
    assert not np.array_equal(episode_arrays(a, 6, 0), episode_arrays(b, 5, 0))


def test_noise_stream_is_numpy_default_rng_of_the_seed():
    env = TrackingEnv(measurement_noise=[0.1, 0.2, 0.3, 0.4, 0.5], initial_pose_std=[1, 1, 1])
    _, info = env.reset(seed=42)
    noise = (info["measured_state"] - info["state"]) / np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    assert noise == pytest.approx(np.random.default_rng(42).standard_normal(5), abs=1e-14)


def test_random_references_cover_the_family_within_their_ranges():
    rng = np.random.default_rng(0)
    refs = [random_reference(rng, duration=10.0) for _ in range(200)]
    assert {r.name for r in refs} == {"circle", "lemniscate", "sinusoid", "line"}
    for r in refs:
        options = r.to_dict()
        assert options["duration"] == 10.0
        if r.name in ("circle", "line", "sinusoid"):
            assert 0.15 <= options["speed"] <= 0.35
        if r.name == "lemniscate":
            assert 1.0 <= options["size"] <= 3.0 and options["kind"] in ("gerono", "bernoulli")


def test_perturbed_plant_factors_stay_within_their_widths():
    env = TrackingEnv(parameter_variations={"mass": 0.2, "torque_constant": 0.1})
    seen = []
    for seed in range(20):
        _, info = env.reset(seed=seed)
        p = info["parameters"]
        assert 16.0 <= p["mass"] <= 24.0
        assert p["torque_constant"] / 0.35 == pytest.approx(p["backemf_constant"] / 0.35)
        assert 0.9 <= p["torque_constant"] / 0.35 <= 1.1
        seen.append(p["mass"])
    assert len(set(seen)) == 20


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    ("settings_", "field"),
    [
        ({"voltage_limit": 0.0}, "env.voltage_limit"),
        ({"voltage_limit": float("nan")}, "env.voltage_limit"),
        ({"sample_time": 0.015, "dt": 0.01}, "env.sample_time"),
        ({"duration": 0.333}, "env.duration"),
        ({"corridor_width": -1.0}, "env.corridor_width"),
        ({"weights": {"position": 1.0}}, "env.weights"),
        ({"weights": {"effort": -1.0}}, "env.weights.effort"),
        ({"measurement_noise": [0.1, 0.1]}, "env.measurement_noise"),
        ({"measurement_noise": [0, 0, -1, 0, 0]}, "env.measurement_noise"),
        ({"parameter_variations": {"colour": 0.1}}, "env.parameter_variations"),
        ({"parameter_variations": {"mass": 1.5}}, "env.parameter_variations.mass"),
        ({"reference": "spiral"}, "env.reference"),
        ({"reference_kinds": ["spiral"]}, "env.reference_kinds"),
        (
            {"reference_ranges": {"circle": {"speed": (0.3, 0.1)}}},
            "env.reference_ranges.circle.speed",
        ),
        ({"initial_pose_std": [1.0]}, "env.initial_pose_std"),
    ],
)
def test_bad_settings_name_the_field(settings_, field):
    with pytest.raises(ConfigError) as excinfo:
        TrackingEnv(**settings_)
    assert excinfo.value.field == field


@settings(max_examples=50, deadline=None)
@given(
    value=st.one_of(
        st.floats(max_value=0.0),
        st.sampled_from([math.inf, -math.inf, math.nan]),
        st.text(max_size=3),
        st.none(),
        st.booleans(),
    )
)
@pytest.mark.slow
def test_any_invalid_voltage_limit_is_a_config_error(value):
    with pytest.raises(ConfigError, match="env.voltage_limit"):
        TrackingConfig(voltage_limit=value)


@settings(max_examples=40, deadline=None)
@given(
    sample_steps=st.integers(1, 5),
    dt=st.sampled_from([0.005, 0.01, 0.02]),
    samples=st.integers(1, 30),
)
def test_any_consistent_timing_is_accepted_and_gives_that_many_steps(sample_steps, dt, samples):
    sample_time = sample_steps * dt
    env = TrackingEnv(
        reference=Line(duration=100.0),
        sample_time=sample_time,
        dt=dt,
        duration=samples * sample_time,
        corridor_width=100.0,
    )
    steps = run_episode(env, 0, (1.0, 1.0))
    assert len(steps) == samples + 1 and steps[-1][3]
    assert steps[-1][4]["t"] == (samples * sample_steps) * dt


def test_bad_reset_options_and_actions():
    env = TrackingEnv()
    with pytest.raises(ConfigError, match="initial_state"):
        env.reset(options={"initial_state": [0.0, 0.0]})
    with pytest.raises(ConfigError, match="reset options"):
        env.reset(options={"pose": 1})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0]))
