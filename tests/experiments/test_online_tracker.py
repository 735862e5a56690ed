"""The payload-step experiment of online adaptation (agvtrack.experiments.online_tracker)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agvtrack.errors import ConfigError
from agvtrack.experiments.online_tracker import (
    OnlineTrackerSettings,
    payload_params,
    run_online_tracker,
)
from agvtrack.stats import mean_ci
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


def test_runs_are_paired_and_the_windows_measure_the_series(small):
    e = small.position_error["circle"]
    before = small.t < 15.0 - 1e-9
    # the payload arrives at 15 s: until then the payload and nominal runs are the same runs
    np.testing.assert_array_equal(
        e["payload"]["fixed"][:, before], e["nominal"]["fixed"][:, before]
    )
    np.testing.assert_array_equal(
        e["payload"]["adaptive"][:, before], e["nominal"]["adaptive"][:, before]
    )
    assert not np.array_equal(e["payload"]["fixed"], e["nominal"]["fixed"])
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
    assert small.update_ms["circle"] > 0
    document = small.to_dict()
    assert document["settings"]["references"] == ["circle"]
    assert len(document["rmse"]["circle"]["payload"]["adaptive"]["after"]) == 3


@pytest.mark.parametrize(
    ("changes", "field"),
    [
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
