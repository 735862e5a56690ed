"""The benchmark pipeline's steps without a race: the suite, the controller tables, the checks."""

from __future__ import annotations

from pathlib import Path

import pytest

from agvtrack.app.benchmark import BenchmarkSettings, benchmark_suite, controller_tables
from agvtrack.errors import ConfigError
from agvtrack.experiments.benchmark import DEFAULT_CONTROLLERS, POSITION_SELECTED
from agvtrack.experiments.suites import EVALUATION_SUITE
from agvtrack.experiments.tune_baselines import (
    baseline_tables,
    load_baseline_gains,
    load_position_gains,
    position_selected_tables,
)


def test_the_suite_takes_the_seed_count_and_the_duration_cap() -> None:
    suite = benchmark_suite(BenchmarkSettings(names=["pid"], seeds=3, duration=2.5))
    assert len(suite) == len(EVALUATION_SUITE)
    for capped, original in zip(suite, EVALUATION_SUITE, strict=True):
        assert capped.seeds == (3 if original.stochastic else original.seeds)
        assert capped.duration == min(original.duration, 2.5)
    with pytest.raises(ConfigError) as info:
        benchmark_suite(BenchmarkSettings(names=["pid"], duration=0.0))
    assert info.value.field == "--duration"


def test_tables_carry_the_tuned_and_position_selected_gains() -> None:
    names = ["pid", "lqr", "lqr_pos", "nn_tracker"]
    tables, selected = controller_tables(
        BenchmarkSettings(names=names, tracker_weights=Path("weights.json"))
    )
    assert list(tables) == names and selected == ["lqr_pos"]
    assert tables["lqr"] == baseline_tables(load_baseline_gains(None))["lqr"]
    assert tables["lqr_pos"] == position_selected_tables(load_position_gains(None))["lqr_pos"]
    assert tables["nn_tracker"]["path"] == str(Path("weights.json").resolve())


def test_untuned_races_the_defaults_and_drops_the_position_selected_rows() -> None:
    tables, selected = controller_tables(
        BenchmarkSettings(names=list(DEFAULT_CONTROLLERS), untuned=True)
    )
    assert selected == []
    assert set(tables) == set(DEFAULT_CONTROLLERS) - set(POSITION_SELECTED)
    assert all(table == {"name": name} for name, table in tables.items())
    with pytest.raises(ConfigError) as info:
        controller_tables(BenchmarkSettings(names=["lqr_pos"], names_given=True, untuned=True))
    assert info.value.field == "--untuned"


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"seeds": 1}, "--seeds"),
        ({"chunk_size": 7}, "--chunk-size"),
        ({"tracker_weights": Path("no/such/weights.json")}, "--tracker-weights"),
    ],
)
def test_bad_race_options_are_refused_naming_the_option(options: dict, field: str) -> None:
    with pytest.raises(ConfigError) as info:
        BenchmarkSettings(names=["pid"], **options).check_race()
    assert info.value.field == field


def test_bad_gains_options_are_refused_naming_the_option(tmp_path: Path) -> None:
    gains = tmp_path / "gains.json"
    gains.write_text("{}")
    cases = [
        ({"baseline_gains": tmp_path / "missing.json"}, "--baseline-gains"),
        ({"untuned": True, "baseline_gains": gains}, "--untuned"),
        ({"untuned": True, "position_gains": gains}, "--untuned"),
        ({"position_gains": tmp_path / "missing.json"}, "--position-gains"),
    ]
    for options, field in cases:
        with pytest.raises(ConfigError) as info:
            BenchmarkSettings(names=["pid"], **options).check_gains()
        assert info.value.field == field, options
