"""The plant-change experiment of online adaptation (agvtrack.experiments.online_tracker)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agvtrack.errors import ConfigError
from agvtrack.experiments.online_tracker import (
    DEFAULT_ERROR_GAINS,
    OnlineTrackerSettings,
    payload_params,
    resistance_params,
    run_online_tracker,
)
from agvtrack.stats import mean_ci, paired_win_rate, wilcoxon_signed_rank
from agvtrack.vehicle import VehicleParams

# slow: online-trained tracker runs
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def small():
    return run_online_tracker(
        OnlineTrackerSettings(references=("circle",), seeds=3, duration=30.0, change_time=15.0)
    )


def test_payload_adds_the_box_inertia_about_the_unchanged_centre_of_mass():
    p = payload_params(mass=20.0, length=0.8, width=0.6)
    base = VehicleParams()
    assert p.mass == base.mass + 20.0
    assert p.inertia == pytest.approx(base.inertia + 20.0 * (0.64 + 0.36) / 12.0, rel=1e-15)
    assert p.com_offset == base.com_offset


@settings(max_examples=30, deadline=None)
@given(st.floats(-1e3, 1e3), st.floats(0.0, 2.0), st.floats(0.0, 2.0))
def test_payload_params_accept_what_is_physical_and_name_the_rest(mass, length, width):
    if mass < 0:
        with pytest.raises(ConfigError, match="payload.mass"):
            payload_params(mass=mass, length=length, width=width)
    else:
        p = payload_params(mass=mass, length=length, width=width)
        assert p.inertia >= VehicleParams().inertia


def test_resistance_change_scales_only_the_armature_resistance():
    p = resistance_params(factor=1.3)
    base = VehicleParams()
    assert p.armature_resistance == base.armature_resistance * 1.3
    assert p.replace(armature_resistance=base.armature_resistance) == base
    with pytest.raises(ConfigError, match="resistance.factor"):
        resistance_params(factor=0.0)


def test_runs_are_paired_and_the_windows_measure_the_series(small):
    assert small.settings.tracker == "nn_preview"
    assert small.settings.online_lm.error_gain == DEFAULT_ERROR_GAINS["nn_preview"]
    e = small.position_error["circle"]
    assert list(e) == ["payload", "resistance", "nominal"]
    before = small.t < 15.0 - 1e-9
    # the plant changes at 15 s: until then the changed and nominal runs are the same runs
    for plant in ("payload", "resistance"):
        for kind in ("fixed", "adaptive"):
            np.testing.assert_array_equal(e[plant][kind][:, before], e["nominal"][kind][:, before])
        assert not np.array_equal(e[plant]["fixed"], e["nominal"]["fixed"])
    after = ~before
    for kind in ("fixed", "adaptive"):
        rmse = small.rmse["circle"]["payload"][kind]
        np.testing.assert_allclose(
            rmse["after"], np.sqrt(np.mean(e["payload"][kind][:, after] ** 2, axis=1)), rtol=1e-14
        )
        last = small.t >= 20.0 - 1e-9
        np.testing.assert_allclose(
            rmse["last_10s"], np.sqrt(np.mean(e["payload"][kind][:, last] ** 2, axis=1))
        )
    summary = small.summary["circle"]["payload"]["after"]
    difference = (
        small.rmse["circle"]["payload"]["adaptive"]["after"]
        - small.rmse["circle"]["payload"]["fixed"]["after"]
    )
    assert summary["difference"] == mean_ci(difference)
    assert summary["adaptive_better"] == np.mean(difference < 0) + 0.5 * np.mean(difference == 0)
    assert small.summary["circle"]["payload"]["after"]["wilcoxon"]["n"] <= 3
    assert summary["wilcoxon"] == wilcoxon_signed_rank(
        small.rmse["circle"]["payload"]["adaptive"]["after"],
        small.rmse["circle"]["payload"]["fixed"]["after"],
    )
    assert small.update_ms["circle"] > 0
    document = small.to_dict()
    assert document["settings"]["references"] == ["circle"]
    assert len(document["rmse"]["circle"]["payload"]["adaptive"]["after"]) == 3


def test_difference_in_differences_is_the_changes_benefit_beyond_the_nominal_one(small):
    rmse = small.rmse["circle"]
    for plant in ("payload", "resistance"):
        for window in ("before", "after", "last_10s"):
            under_change = rmse[plant]["adaptive"][window] - rmse[plant]["fixed"][window]
            without = rmse["nominal"]["adaptive"][window] - rmse["nominal"]["fixed"][window]
            entry = small.summary["circle"][plant][window]
            assert entry["difference_in_differences"] == mean_ci(under_change - without)
            assert entry["did_negative"] == paired_win_rate(under_change, without)
            assert entry["did_wilcoxon"] == wilcoxon_signed_rank(under_change, without)
        # the windows before the change are the same runs: no difference at all
        assert small.summary["circle"][plant]["before"]["difference_in_differences"]["mean"] == 0
    assert "difference_in_differences" not in small.summary["circle"]["nominal"]["after"]


def test_the_tracker_given_must_be_the_kind_the_settings_name():
    from agvtrack.control.nn_tracker import NNTrackerController

    with pytest.raises(ConfigError, match="PreviewTrackerController"):
        run_online_tracker(OnlineTrackerSettings(), tracker=NNTrackerController.from_file())


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"tracker": "nn"}, "tracker"),
        ({"plant_changes": ("wind",)}, "plant_changes"),
        ({"plant_changes": ()}, "plant_changes"),
        ({"plant_changes": ("payload", "payload")}, "plant_changes"),
        ({"resistance_factor": -1.3}, "resistance_factor"),
        ({"references": ("figure9",)}, "references"),
        ({"seeds": 1}, "seeds"),
        ({"duration": 20.0}, "duration"),
        ({"change_time": 55.0}, "change_time"),
        ({"payload_mass": -1.0}, "payload_mass"),
        ({"voltage_limit": 0.0}, "voltage_limit"),
        ({"online": {"window": 5}}, "online"),
    ],
)
def test_bad_settings_name_the_field(changes, field):
    with pytest.raises(ConfigError, match=f"online_tracker.{field}"):
        OnlineTrackerSettings(**changes)
