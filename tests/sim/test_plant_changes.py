"""A plant that changes during the run (``simulate(..., plant_changes=...)``)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agvtrack.control.fopid import FOPIDController
from agvtrack.control.open_loop import OpenLoopController
from agvtrack.errors import ConfigError
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle, VehicleParams

NOMINAL = Vehicle()
HEAVY = Vehicle(VehicleParams(mass=40.0, inertia=5.7, armature_resistance=9.0))


def test_a_change_equals_two_separate_runs_of_the_segments():
    reference = Circle(duration=3.0)
    controller = OpenLoopController([6.0, 4.0])
    changed = simulate(NOMINAL, controller, reference, duration=3.0, plant_changes=[(1.0, HEAVY)])
    first = simulate(NOMINAL, controller, reference, duration=1.0)
    second = simulate(HEAVY, controller, reference, duration=2.0, initial_state=first.state[:, -1])
    np.testing.assert_array_equal(changed.state[:, :101], first.state)
    np.testing.assert_array_equal(changed.state[:, 100:], second.state)
    # currents of each segment from its own plant (the resistance changes too)
    np.testing.assert_array_equal(changed.currents[:, :100], first.currents[:, :100])
    np.testing.assert_array_equal(changed.currents[:, 100:], second.currents)
    assert changed.info["kernel"] == "numpy"
    assert changed.info["plant_changes"][0]["t"] == 1.0
    assert changed.info["plant_changes"][0]["params"]["mass"] == 40.0


def test_per_member_plants_and_several_changes():
    reference = Circle(duration=2.0)
    controller = OpenLoopController(np.array([[6.0, 4.0], [3.0, 5.0]]))
    lighter = Vehicle(VehicleParams(mass=np.array([15.0, 25.0]), inertia=np.array([3.0, 4.5])))
    changed = simulate(
        NOMINAL,
        controller,
        reference,
        duration=2.0,
        batch_size=2,
        plant_changes=[(0.5, HEAVY), (1.25, lighter)],
    )
    a = simulate(NOMINAL, controller, reference, duration=0.5, batch_size=2)
    b = simulate(HEAVY, controller, reference, duration=0.75, initial_state=a.state[:, -1])
    c = simulate(lighter, controller, reference, duration=0.75, initial_state=b.state[:, -1])
    np.testing.assert_array_equal(changed.state[:, 50:126], b.state)
    np.testing.assert_array_equal(changed.state[:, 125:], c.state)


def test_a_change_at_an_off_grid_time_starts_at_the_next_step():
    reference = Circle(duration=1.0)
    controller = OpenLoopController([6.0, 4.0])
    off_grid = simulate(
        NOMINAL, controller, reference, duration=1.0, plant_changes=[(0.305, HEAVY)]
    )
    on_grid = simulate(NOMINAL, controller, reference, duration=1.0, plant_changes=[(0.31, HEAVY)])
    np.testing.assert_array_equal(off_grid.state, on_grid.state)


def test_a_compiled_controller_falls_back_to_the_numpy_loop_with_the_same_answer():
    reference = Circle(duration=2.0)
    controller = FOPIDController.default("paper")
    auto = simulate(NOMINAL, controller, reference, plant_changes=[(1.0, HEAVY)])
    numpy_loop = simulate(
        NOMINAL, controller, reference, plant_changes=[(1.0, HEAVY)], kernel="numpy"
    )
    assert auto.info["kernel"] == "numpy"
    np.testing.assert_array_equal(auto.state, numpy_loop.state)
    unchanged = simulate(NOMINAL, controller, reference, kernel="numpy")
    assert np.abs(auto.state[:, -1] - unchanged.state[:, -1]).max() > 1e-6


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ("heavy", "sequence of"),
        ([(1.0, VehicleParams())], "Vehicle"),
        ([(0.0, HEAVY)], "time in"),
        ([(2.0, HEAVY)], "time in"),
        ([(1.0, HEAVY), (0.5, HEAVY)], "increasing"),
        ([(float("nan"), HEAVY)], "time in"),
        ([(1.0,)], "pair"),
    ],
)
def test_bad_plant_changes_name_the_field(changes, message):
    with pytest.raises(ConfigError, match=message) as err:
        simulate(
            NOMINAL, OpenLoopController([1.0, 1.0]), Circle(duration=2.0), plant_changes=changes
        )
    assert "plant_changes" in str(err.value)


@settings(max_examples=25, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True, width=64))
def test_any_change_time_is_accepted_inside_the_run_or_refused_with_config_error(time):
    duration = 0.2
    try:
        result = simulate(
            NOMINAL,
            OpenLoopController([1.0, 1.0]),
            Circle(duration=duration),
            duration=duration,
            plant_changes=[(time, HEAVY)],
        )
    except ConfigError as err:
        assert not (0.0 < time < duration)
        assert "plant_changes[0]" in str(err)
    else:
        assert 0.0 < time < duration
        assert np.all(np.isfinite(result.state))
