"""The training and evaluation suites are apart, and every run's draws are its own."""

from dataclasses import replace

import numpy as np
import pytest

from agvtrack.control.kanayama import KanayamaController
from agvtrack.errors import ConfigError
from agvtrack.experiments.suites import (
    COVERAGE_HOLDOUT_SUITE,
    COVERAGE_TRAINING_SUITE,
    EVALUATION_SUITE,
    HOLDOUT_SUITE,
    TRAINING_SUITE,
    VALIDATION_SUITE,
    draw_run,
    draw_runs,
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


#: The suites as families that must share nothing (the validation batch is the training
#: suite's references on other seeds, so it belongs to the training family).
FAMILIES = {
    "training": TRAINING_SUITE + VALIDATION_SUITE,
    "evaluation": EVALUATION_SUITE,
    "holdout": HOLDOUT_SUITE,
    "coverage_training": COVERAGE_TRAINING_SUITE,
    "coverage_holdout": COVERAGE_HOLDOUT_SUITE,
}


def _speeds(scenario):
    """Every speed a scenario's reference is driven at [m/s] (its speed and its schedule's)."""
    table = scenario.build_reference().to_dict()
    out = {abs(change[1]) for change in table.get("speed_changes", [])}
    return out | ({table["speed"]} if table.get("speed") is not None else set())


def _family_keys(suite):
    strip = lambda s: repr(sorted((k, v) for k, v in s.reference.items()))  # noqa: E731
    runs = [(s, i) for s in suite if s.stochastic for i in range(s.seeds)]
    return {
        "names": {s.name for s in suite},
        "references": {_reference_key(s) for s in suite},
        "stripped references": {strip(s) for s in suite},
        "streams": {s.stream for s in suite},
        "offsets": {tuple(draw_run(s, i).pose_offset) for s, i in runs},
        "factors": {tuple(draw_run(s, i).factors.values()) for s, i in runs},
    }


def test_no_two_suites_share_a_name_reference_stream_or_draw():
    keys = {name: _family_keys(suite) for name, suite in FAMILIES.items()}
    names = list(FAMILIES)
    assert all(len(keys[name]["offsets"]) >= 10 for name in names)
    for a_index, a in enumerate(names):
        for b in names[a_index + 1 :]:
            for what in keys[a]:
                shared = keys[a][what] & keys[b][what]
                assert not shared, f"{a} and {b} share {what}: {sorted(shared)[:3]}"
    # within a family the names are unique too
    for name, suite in FAMILIES.items():
        assert len({s.name for s in suite}) == len(suite), name


def test_the_coverage_suites_drive_speeds_no_other_suite_drives():
    others = set().union(
        *(_speeds(s) for name, suite in FAMILIES.items() if "coverage" not in name for s in suite)
    )
    training = set().union(*(_speeds(s) for s in COVERAGE_TRAINING_SUITE))
    holdout = set().union(*(_speeds(s) for s in COVERAGE_HOLDOUT_SUITE))
    assert not training & others and not holdout & others and not training & holdout


def test_draw_runs_gives_each_scenario_its_first_runs_and_more_only_when_asked():
    few = replace(TRAINING_SUITE[0], seeds=2)
    capped = draw_runs([few, TRAINING_SUITE[1]], 3, extra_draws=False)
    assert [len(draws) for _, draws in capped] == [2, min(3, TRAINING_SUITE[1].seeds)]
    assert capped[0][0] == few
    (grown, draws), _ = draw_runs([few, TRAINING_SUITE[1]], 3, extra_draws=True)
    assert grown.seeds == 3 and len(draws) == 3
    for i, run in enumerate(draws):
        expected = draw_run(grown, i)
        assert run.factors == expected.factors
        assert np.array_equal(run.pose_offset, expected.pose_offset)
