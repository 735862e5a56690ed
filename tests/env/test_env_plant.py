"""The environments' compiled step against the NumPy reference functions and simulate.

The environments step on :func:`agvtrack.sim.plant.plant_sample` (the simulator's compiled RK4
on its compiled derivative) and compute observation and reward in
:func:`agvtrack.sim._loops.tracking_outputs`. Here they are held to the NumPy functions of
:mod:`agvtrack.env.core` that the environments used before (``plant_step`` on
``Vehicle.derivative``, ``observation``, ``tracking_reward``, ``position_error``): the plant bit
for bit, in the single-vehicle and the batch association of the derivative, with and without
armature inductance, per-member parameters and saturation; the outputs to round-off.
"""

from __future__ import annotations

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.vector import SyncVectorEnv

from agvtrack.env import DEFAULT_WEIGHTS, TrackingEnv, TrackingVectorEnv, observation
from agvtrack.env.core import plant_step, position_error, tracking_reward
from agvtrack.sim._loops import tracking_outputs
from agvtrack.sim.kernels import plant_constants
from agvtrack.sim.plant import plant_rows, plant_sample
from agvtrack.vehicle import Vehicle, VehicleParams

LIMIT = 24.0
BOUND = 1e4


def random_states(rng, batch, n):
    state = rng.normal(0.0, 1.0, (batch, n))
    state[:, 2] *= 5.0  # headings over several turns
    return state


PLANTS = {
    "one-vehicle": (1, VehicleParams()),
    "batch": (7, VehicleParams()),
    "batch-per-member-parameters": (
        7,
        VehicleParams(mass=np.linspace(15.0, 25.0, 7), friction_linear=np.linspace(1, 2, 7)),
    ),
    "one-vehicle-inductive": (1, VehicleParams(armature_inductance=0.05)),
    "batch-inductive": (5, VehicleParams(armature_inductance=0.05)),
}


@pytest.mark.parametrize("hold", [1, 3])
@pytest.mark.parametrize("case", list(PLANTS))
def test_plant_sample_equals_the_numpy_plant_step_bit_for_bit(case, hold):
    batch, params = PLANTS[case]
    vehicle = Vehicle(params)
    rng = np.random.default_rng(hold)
    state = random_states(rng, batch, vehicle.n_states)
    actions = rng.uniform(-40.0, 40.0, (batch, 2))  # some beyond the limit: saturation
    voltages = np.clip(actions, -LIMIT, LIMIT)
    # what the environments computed before: one state (n,) for one vehicle, (B, n) otherwise
    shape = (vehicle.n_states,) if batch == 1 else (batch, vehicle.n_states)
    expected, expected_diverged = plant_step(
        vehicle.derivative,
        state.reshape(shape),
        voltages.reshape(shape[:-1] + (2,)),
        0.01,
        hold,
        BOUND,
    )
    applied = actions.copy()
    diverged = np.zeros(batch, dtype=bool)
    plant_sample(
        plant_rows(vehicle, batch),
        state,
        applied,
        LIMIT,
        np.ones(batch, dtype=bool),
        0.01,
        hold,
        BOUND,
        diverged,
    )
    assert np.array_equal(state, expected.reshape(batch, -1))
    assert np.array_equal(applied, voltages)
    assert np.array_equal(diverged, np.reshape(expected_diverged, batch))


def test_plant_sample_freezes_diverged_members_and_leaves_inactive_ones_alone():
    rng = np.random.default_rng(0)
    state = np.zeros((3, 5))
    start = state.copy()
    voltages = np.array([[24.0, 24.0], [0.01, -0.01], [5.0, 5.0]])
    active = np.array([True, True, False])
    diverged = np.zeros(3, dtype=bool)
    plant = plant_rows(Vehicle(), 3)
    # member 0 speeds past the bound of 0.05 m/s within the sample; member 1 turns slowly
    bound = 0.05
    plant_sample(plant, state, voltages, LIMIT, active, 0.01, 50, bound, diverged)
    assert diverged.tolist() == [True, False, False]
    assert np.all(np.abs(state[0]) <= bound) and np.any(state[0] != 0.0)
    assert np.array_equal(state[2], start[2]) and voltages[2].tolist() == [5.0, 5.0]
    # a diverged member stays frozen and is driven with 0 V, as in simulate
    frozen = state[0].copy()
    voltages[:] = rng.uniform(-24.0, 24.0, (3, 2))
    plant_sample(plant, state, voltages, LIMIT, active, 0.01, 5, bound, diverged)
    assert np.array_equal(state[0], frozen) and voltages[0].tolist() == [0.0, 0.0]


def test_plant_rows_of_members_equal_the_rows_of_their_batch():
    masses = np.array([15.0, 18.5, 24.0])
    batched = Vehicle(VehicleParams(mass=masses))
    members = [Vehicle(VehicleParams(mass=m)) for m in masses]
    assert np.array_equal(plant_rows(members), plant_constants(batched, 3))
    # one scalar vehicle takes the single-vehicle association, as Vehicle.derivative does
    assert plant_rows(Vehicle())[0, -1] == 1.0 and plant_rows(Vehicle(), 4)[0, -1] == 0.0


@pytest.mark.parametrize("noise", [False, True])
def test_tracking_outputs_equal_the_numpy_observation_and_reward(noise):
    rng = np.random.default_rng(int(noise))
    batch, samples = 500, 4
    tables = rng.normal(0.0, 3.0, (batch, samples, 8))
    sample = rng.integers(0, samples, batch)
    state = rng.normal(0.0, 3.0, (batch, 5))
    voltages = rng.uniform(-LIMIT, LIMIT, (batch, 2))
    weights = dict(zip(DEFAULT_WEIGHTS, [1.0, 2.0, 3.0, 0.5, 1e-3], strict=True))
    std = np.array([0.01, 0.02, 0.03, 0.04, 0.05])
    draws = rng.standard_normal((batch, 5)) if noise else np.zeros((0, 5))
    measured, obs, rows, outcome = (np.empty((batch, k)) for k in (5, 8, 8, 2))
    tracking_outputs(
        tables,
        sample,
        state,
        voltages,
        std,
        draws,
        np.array(list(weights.values())),
        measured,
        obs,
        rows,
        outcome,
    )
    row = tables[np.arange(batch), sample]
    expected_measured = state + std * draws if noise else state
    assert np.array_equal(rows, row)
    assert np.array_equal(measured, expected_measured)
    # the same operations in the same order; the C library's sin, cos, atan2 and hypot against
    # NumPy's (equal on this project's machines, allowed to differ in the last bit elsewhere)
    tolerance = {"rtol": 1e-15, "atol": 1e-15}
    np.testing.assert_allclose(obs, observation(row, expected_measured), **tolerance)
    np.testing.assert_allclose(
        outcome[:, 0], tracking_reward(row, state, voltages, weights), **tolerance
    )
    np.testing.assert_allclose(outcome[:, 1], position_error(row, state), **tolerance)


def test_a_diverged_episode_stays_frozen_if_stepped_on():
    env = TrackingEnv(voltage_limit=1000.0, state_bound=2.0, corridor_width=100.0)
    env.reset(seed=0)
    terminated = False
    while not terminated:
        _, _, terminated, _, info = env.step(np.array([1000.0, 1000.0]))
    assert info["diverged"]
    frozen = info["state"]
    _, _, terminated, _, info = env.step(np.array([-1000.0, 1000.0]))
    assert terminated and np.array_equal(info["state"], frozen)
    assert info["voltages"].tolist() == [0.0, 0.0]


def test_vector_noise_streams_through_seeded_resets_and_block_boundaries():
    # each member's noise is drawn ahead in blocks of samples: a reset with new seeds in the
    # middle of a block, a partial reseed and crossing block boundaries keep every member's
    # numbers those of its single environment
    settings = {
        "measurement_noise": [0.001, 0.002, 0.003, 0.004, 0.005],
        "corridor_width": 100.0,
        "duration": 10.0,
    }
    n = 3
    vec = TrackingVectorEnv(n, **settings)
    sync = SyncVectorEnv([lambda: TrackingEnv(**settings) for _ in range(n)])
    actions = np.full((n, 2), 2.0)

    def same(a, b):
        # round-off apart (the batch and the single vehicle's association of the derivative);
        # a noise draw out of place would differ by about its standard deviation
        assert np.abs(a[0] - b[0]).max() <= 1e-12
        assert np.abs(a[-1]["measured_state"] - b[-1]["measured_state"]).max() <= 1e-12

    same(vec.reset(seed=1), sync.reset(seed=1))
    for _ in range(10):
        same(vec.step(actions), sync.step(actions))
    same(vec.reset(seed=7), sync.reset(seed=7))
    for _ in range(70):
        same(vec.step(actions), sync.step(actions))
    seeds = [None, 3, None]
    same(vec.reset(seed=seeds), sync.reset(seed=seeds))
    for _ in range(60):
        same(vec.step(actions), sync.step(actions))


def test_every_setting_steps_on_the_signature_compiled_at_the_first_environment():
    # one more signature would be one more compile (seconds) in every fresh process
    from agvtrack.env.core import compiled_step
    from agvtrack.sim import _loops

    compiled_step()
    before = (set(_loops.tracking_sample.signatures), set(_loops.tracking_outputs.signatures))
    learning = {
        "reference": "random",
        "measurement_noise": [0.001] * 5,
        "parameter_variations": {"mass": 0.2},
        "initial_pose_std": [0.02, 0.02, 0.05],
    }
    for settings in (
        {},
        learning,
        {"vehicle": VehicleParams(armature_inductance=0.05)},
        {"state_bound": 10000, "voltage_limit": 24, "sample_time": 0.02},
    ):
        env = TrackingEnv(**settings)
        env.reset(seed=0)
        env.step(np.ones(2))
        for count in (1, 3):
            vec = TrackingVectorEnv(count, **settings)
            vec.reset(seed=0)
            vec.step(np.ones((count, 2)))
    after = (set(_loops.tracking_sample.signatures), set(_loops.tracking_outputs.signatures))
    assert after == before
