"""Episode starts in a batch: the same bits as one start per member, and cheaper."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gymnasium")

from gymnasium.utils import seeding

from agvtrack.env import TrackingVectorEnv
from agvtrack.env.core import REFERENCE_FIELDS, episode_rng, random_reference
from agvtrack.sim.plant import member_row
from agvtrack.trajectory import make_reference
from agvtrack.vehicle import Vehicle

# every kind of draw an episode start makes: a random reference, six perturbed plant fields
# (torque_constant with backemf_constant), start offsets and noise
SETTINGS = {
    "reference": "random",
    "duration": 0.05,
    "corridor_width": 1e6,
    "measurement_noise": [0.001, 0.001, 0.002, 0.002, 0.001],
    "parameter_variations": {
        "mass": 0.2,
        "inertia": 0.2,
        "friction_linear": 0.2,
        "friction_angular": 0.2,
        "armature_resistance": 0.2,
        "torque_constant": 0.1,
    },
    "initial_pose_std": [0.02, 0.02, 0.05],
}


def _one_by_one(vec: TrackingVectorEnv, rngs: list[np.random.Generator]) -> dict[str, list]:
    """What each member's start was before starts were batched: its own draw_episode, its own
    VehicleParams and Vehicle, its own plant row (the batch association)."""
    cfg = vec.config
    out: dict[str, list] = {"plant": [], "values": [], "state": [], "table": []}
    for rng in rngs:
        reference, params, state = cfg.draw_episode(rng)
        out["plant"].append(member_row(Vehicle(params), single=False))
        out["values"].append([float(getattr(params, name)) for name in vec._buffers.varied])
        out["state"].append(state)
        out["table"].append(cfg.reference_table(reference))
    return out


def _assert_started_as(vec: TrackingVectorEnv, expected: dict[str, list]) -> None:
    b = vec._buffers
    assert np.array_equal(b.plant, np.array(expected["plant"]))
    assert np.array_equal(b.parameter_values, np.array(expected["values"]))
    assert np.array_equal(b.tables, np.array(expected["table"]))
    assert np.array_equal(b.sample, np.zeros(vec.num_envs, dtype=np.int64))


def test_a_batch_of_starts_is_each_members_own_start_bit_for_bit() -> None:
    n, seed = 6, 11
    vec = TrackingVectorEnv(n, **SETTINGS)
    vec.reset(seed=seed)
    rngs = [episode_rng(seeding.np_random(seed + i)[0]) for i in range(n)]
    expected = _one_by_one(vec, rngs)
    _assert_started_as(vec, expected)
    assert np.array_equal(vec._buffers.state, np.array(expected["state"]))
    # the episode ends together for all; the autoreset step starts the next ones in a batch,
    # each member drawing on from its own stream
    zero = np.zeros((n, 2))
    for _ in range(vec.config.n_samples):
        vec.step(zero)
    vec.step(zero)
    _assert_started_as(vec, _one_by_one(vec, rngs))
    assert len({row.tobytes() for row in vec._buffers.plant}) == n  # every plant its own


def test_random_references_are_make_references() -> None:
    for seed in range(12):
        rng, again = np.random.default_rng(seed), np.random.default_rng(seed)
        reference = random_reference(rng, duration=20.0)
        spec = reference.to_dict()
        assert type(reference) is type(make_reference(**spec))
        t = np.linspace(0.0, 20.0, 41)
        a, b = reference.sample(t), make_reference(**spec).sample(t)
        assert all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("x", "y", "theta", "v"))
        assert random_reference(again, duration=20.0).to_dict() == spec


def test_a_random_start_samples_each_members_reference_once(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Sampling a random reference at an episode's 4001 samples is most of a start's cost:
    the batched start samples each member's once (its initial pose and its table)."""
    from agvtrack.trajectory import Reference

    n = 5
    vec = TrackingVectorEnv(n, reference="random", duration=40.0, corridor_width=1e6)
    vec.reset(seed=3)
    calls: list[Reference] = []
    sample = Reference.sample

    def counted(self: Reference, t):  # noqa: ANN001
        calls.append(self)
        return sample(self, t)

    monkeypatch.setattr(Reference, "sample", counted)
    vec.reset()
    assert len(calls) == n and len({id(r) for r in calls}) == n
    times = vec.config.sample_times
    for i, reference in enumerate(vec._references):
        s = sample(reference, times)
        expected = np.stack([getattr(s, name) for name in REFERENCE_FIELDS], axis=-1)
        assert np.array_equal(vec._buffers.tables[i], expected)
