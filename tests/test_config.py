"""agvtrack.config: one place for every command's schema, and what it builds."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agvtrack import config as cfg
from agvtrack.control.neural import OnlineLMSettings
from agvtrack.errors import ConfigError


def test_the_online_table_defaults_are_the_online_lm_defaults() -> None:
    lm = OnlineLMSettings()
    table = cfg.OnlineSettings()
    shared = [
        f.name
        for f in dataclasses.fields(OnlineLMSettings)
        if f.name in cfg.OnlineSettings.model_fields
    ]
    assert len(shared) == 8
    assert {name: getattr(table, name) for name in shared} == {
        name: getattr(lm, name) for name in shared
    }


def test_the_reproduce_schema_is_one_class_under_both_import_paths() -> None:
    from agvtrack.experiments import paper

    for name in ("ExperimentConfig", "DataSettings", "TrainingSettings", "OnlineSettings"):
        assert getattr(paper, name) is getattr(cfg, name)
    assert paper.ClosedLoopSettings is cfg.ClosedLoopSettings
    assert paper.QUICK_PRESET is cfg.QUICK_PRESET


def test_the_study_loader_lives_here_and_under_its_old_path(tmp_path) -> None:
    from agvtrack.experiments import robustness

    assert robustness.load_study_config is cfg.load_study_config
    path = tmp_path / "s.toml"
    path.write_text("samples = 3\n[vehicle]\nmass = 20.0\n", encoding="utf-8")
    options = cfg.load_study_config(path)
    assert options["samples"] == 3 and options["nominal"].mass == 20.0
    path.write_text("sample = 3\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"^sample: got 3; expected a key among"):
        cfg.load_study_config(path)


def test_an_experiment_file_is_merged_over_the_quick_preset(tmp_path) -> None:
    path = tmp_path / "e.toml"
    path.write_text("seed = 4\n[data]\nmembers_per_reference = 2\n", encoding="utf-8")
    config = cfg.ExperimentConfig.load(path, quick=True)
    assert (config.seed, config.duration) == (4, 10.0)
    assert (config.data.members_per_reference, config.data.stride) == (2, 1)
    assert config.data.duration == 10.0
    with pytest.raises(ConfigError, match=r"^data\.stride: got 0"):
        path.write_text("[data]\nstride = 0\n", encoding="utf-8")
        cfg.ExperimentConfig.load(path)


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("pose_offset", [0.1, 0.2], "expected 3 numbers [dx, dy, dtheta]"),
        ("load_torque", [0.1, 0.2, 0.3], "expected 2 numbers [T_R, T_L]"),
    ],
)
def test_vector_fields_of_sim_need_their_length(field, value, expected) -> None:
    with pytest.raises(ConfigError) as error:
        cfg.load_config(None, {"sim": {field: value}})
    assert error.value.field == f"sim.{field}"
    assert expected.lower() in str(error.value)  # messages are lower-cased


def test_a_run_config_builds_the_scenario_that_from_config_builds() -> None:
    tables = {
        "controller": {"name": "kanayama"},
        "reference": {"name": "lemniscate"},
        "sim": {"duration": 2.0, "measurement_noise": [0, 0, 1e-3, 1e-3, 0], "seed": 3},
    }
    from_file = cfg.load_config(None, tables).to_scenario()
    direct = cfg.scenario_from_config(tables)
    assert from_file.settings.keys() == direct.settings.keys()
    a, b = from_file.run(), direct.run()
    np.testing.assert_array_equal(a.state, b.state)
    assert a.state.shape == (1, 201, 5)


def test_a_run_too_large_for_memory_is_refused_by_to_scenario(monkeypatch) -> None:
    monkeypatch.setenv("AGVTRACK_MEMORY_LIMIT", "1M")
    run = cfg.load_config(None, {"sim": {"duration": 1e4}})
    with pytest.raises(ConfigError, match=r"^sim\.duration: got 10000"):
        run.to_scenario()


def test_the_teacher_options_are_record_teachers_keywords_from_the_config() -> None:
    import inspect

    from agvtrack.experiments.dataset import record_teacher

    config = cfg.ExperimentConfig.load(quick=True, seed=7)
    options = config.teacher_options()
    assert set(options) <= set(inspect.signature(record_teacher).parameters)
    assert options == {
        "features": "fopid",
        "duration": 10.0,
        "members_per_reference": 3,
        "test_per_reference": 1,
        "offset_scale": [0.1, 0.1, 0.3],
        "measurement_noise": list(config.data.measurement_noise),
        "seed": 7,
        "dt": 0.01,
    }
