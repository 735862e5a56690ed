"""The training and evaluation suites are apart, and every run's draws are its own."""

import numpy as np
import pytest

from agvtrack.control.kanayama import KanayamaController
from agvtrack.errors import ConfigError
from agvtrack.experiments.suites import (
    EVALUATION_SUITE,
    HOLDOUT_SUITE,
    TRAINING_SUITE,
    VALIDATION_SUITE,
    draw_run,
    simulate_runs,
)


def _reference_key(scenario):
    return repr(sorted(scenario.build_reference().to_dict().items()))


def test_no_evaluation_reference_is_a_training_reference():
    training = {_reference_key(s) for s in TRAINING_SUITE + VALIDATION_SUITE}
    for scenario in EVALUATION_SUITE:
        assert _reference_key(scenario) not in training, scenario.name
    # and the reference objects differ even ignoring the run length
    strip = lambda s: repr(sorted((k, v) for k, v in s.reference.items()))  # noqa: E731
    assert not {strip(s) for s in EVALUATION_SUITE} & {strip(s) for s in TRAINING_SUITE}


def test_evaluation_runs_share_no_draws_with_training_runs():
    names = {s.name for s in TRAINING_SUITE} | {s.name for s in VALIDATION_SUITE}
    assert not names & {s.name for s in EVALUATION_SUITE}
    assert {s.stream for s in EVALUATION_SUITE}.isdisjoint({s.stream for s in TRAINING_SUITE})
    train_offsets = {
        tuple(draw_run(s, i).pose_offset) for s in TRAINING_SUITE for i in range(s.seeds)
    }
    for s in EVALUATION_SUITE:
        for i in range(s.seeds):
            if s.stochastic:
                assert tuple(draw_run(s, i).pose_offset) not in train_offsets


def test_validation_runs_are_not_training_runs():
    for train, val in zip(TRAINING_SUITE, VALIDATION_SUITE, strict=True):
        a = {tuple(draw_run(train, i).pose_offset) for i in range(train.seeds)}
        b = {tuple(draw_run(val, i).pose_offset) for i in range(val.seeds)}
        assert not a & b


def test_stochastic_evaluation_scenarios_have_ten_seeds_or_more():
    for s in EVALUATION_SUITE:
        assert s.seeds >= 10 or not s.stochastic


def test_draws_spread_as_configured():
    s = EVALUATION_SUITE[0]
    factors = np.array([list(draw_run(s, i).factors.values()) for i in range(s.seeds)])
    assert np.all(np.abs(factors - 1.0) <= s.perturbation)
    assert np.std(factors) > 0.05 * s.perturbation
    with pytest.raises(ConfigError, match="run index"):
        draw_run(s, s.seeds)


def test_a_run_does_not_depend_on_its_batch():
    s = EVALUATION_SUITE[2]
    short = type(s)(**{**s.__dict__, "duration": 3.0})
    draws = [draw_run(short, i) for i in range(4)]
    together = simulate_runs(KanayamaController(voltage_limit=24.0), short, draws)
    alone = simulate_runs(KanayamaController(voltage_limit=24.0), short, draws[2:3])
    np.testing.assert_array_equal(together.state[2], alone.state[0])
    np.testing.assert_array_equal(together.voltages[2], alone.voltages[0])


def test_the_holdout_suite_shares_no_reference_stream_or_draw_with_the_others():
    others = TRAINING_SUITE + VALIDATION_SUITE + EVALUATION_SUITE
    keys = {_reference_key(s) for s in others}
    strip = lambda s: repr(sorted((k, v) for k, v in s.reference.items()))  # noqa: E731
    stripped = {strip(s) for s in others}
    for scenario in HOLDOUT_SUITE:
        assert _reference_key(scenario) not in keys, scenario.name
        assert strip(scenario) not in stripped, scenario.name
    assert not {s.name for s in HOLDOUT_SUITE} & {s.name for s in others}
    assert {s.stream for s in HOLDOUT_SUITE}.isdisjoint({s.stream for s in others})
    offsets = {tuple(draw_run(s, i).pose_offset) for s in others for i in range(s.seeds)}
    factors = {tuple(draw_run(s, i).factors.values()) for s in others for i in range(s.seeds)}
    for s in HOLDOUT_SUITE:
        for i in range(s.seeds):
            assert tuple(draw_run(s, i).pose_offset) not in offsets
            assert tuple(draw_run(s, i).factors.values()) not in factors


def test_the_holdout_suite_has_the_evaluation_spread_and_length():
    spread = {(s.perturbation, s.pose_offset_std, s.noise, s.duration) for s in HOLDOUT_SUITE}
    stochastic = [s for s in EVALUATION_SUITE if s.stochastic]
    assert spread == {(s.perturbation, s.pose_offset_std, s.noise, s.duration) for s in stochastic}
    # its splines are other random walks than the evaluation's
    points = [s.reference["points"] for s in HOLDOUT_SUITE if s.reference["name"] == "waypoints"]
    evaluation = [s.reference["points"] for s in EVALUATION_SUITE if "points" in s.reference]
    assert len(points) == 2 and not any(p in evaluation for p in points)
