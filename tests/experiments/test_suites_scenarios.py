"""The evaluation scenarios an engineer tries before a robot, and every scenario's feasibility."""

from dataclasses import replace

import numpy as np
import pytest

from agvtrack.experiments import suites
from agvtrack.experiments.suites import (
    COVERAGE_HOLDOUT_SUITE,
    COVERAGE_SPREAD_FIELDS,
    COVERAGE_TRAINING_SUITE,
    EVALUATION_SUITE,
    NEAR_LIMIT,
    Scenario,
    draw_run,
    required_voltage,
)
from agvtrack.vehicle import Vehicle, VehicleParams

ORIGINAL = (
    "circle_reversed",
    "circle_fast_large",
    "lemniscate_bernoulli",
    "spline_a",
    "spline_b",
    "sinusoid_tight",
    "square_clockwise",
    "circle_nominal_plant",
)
ADDED = (
    "circle_reverse",
    "spline_reverse",
    "circle_near_limit",
    "square_tight_corners",
    "staircase",
    "speed_changes",
    "motor_resistance_up",
    "wheel_radius_down",
    "payload_step",
)
LIMIT = 24.0
#: Steady margin [V] below the limit of every scenario not tagged near the limit.
MARGIN = 1.5


def _all_scenarios() -> list[Scenario]:
    names = [n for n in dir(suites) if n.endswith("_SUITE")]
    return [s for n in names for s in getattr(suites, n)]


def test_the_original_eight_come_first_and_the_new_ones_after():
    assert tuple(s.name for s in EVALUATION_SUITE) == ORIGINAL + ADDED


@pytest.mark.parametrize("name", ADDED)
def test_each_new_scenario_has_the_evaluation_spread(name):
    scenario = next(s for s in EVALUATION_SUITE if s.name == name)
    assert (scenario.seeds, scenario.duration) == (10, 40.0)
    assert scenario.perturbation == 0.3 and scenario.noise
    assert scenario.pose_offset_std == (0.05, 0.05, 0.05)
    assert scenario.stream == suites.EVALUATION_STREAM
    reference = scenario.build_reference()
    assert reference.duration == 40.0


def _by_name(name: str) -> Scenario:
    return next(s for s in EVALUATION_SUITE if s.name == name)


def test_what_each_new_scenario_is():
    for name in ("circle_reverse", "spline_reverse"):
        s = _by_name(name).build_reference().sample(np.linspace(0.0, 40.0, 401))
        assert np.all(s.v < 0)
    spline = _by_name("spline_reverse").reference
    assert spline["points"] not in [s.reference.get("points") for s in EVALUATION_SUITE[:8]]
    square = _by_name("square_tight_corners").build_reference()
    assert square.corner_radius == 0.1
    # the staircase turns by 90° at each step and runs along +x and +y in between
    stair = _by_name("staircase").build_reference()
    thirds = stair.sample(0.5 * (stair.knot_times[1:-1:4] + stair.knot_times[2:-1:4]))
    along = np.array([0.0, 0.5 * np.pi] * 4)
    np.testing.assert_allclose(thirds.theta, along, rtol=0, atol=0.1)
    speeds = np.abs(_by_name("speed_changes").build_reference().sample(np.arange(0, 40.5, 0.5)).v)
    assert speeds.min() == pytest.approx(0.05) and speeds.max() == pytest.approx(1.2)
    assert _by_name("motor_resistance_up").plant_factors == {"armature_resistance": 1.3}
    assert _by_name("wheel_radius_down").plant_factors == {"wheel_radius": 0.9}
    assert _by_name("payload_step").plant_change == (20.0, {"mass": 1.5, "inertia": 1.5})
    mismatched = draw_run(_by_name("motor_resistance_up"), 0)
    assert abs(mismatched.factors["armature_resistance"] - 1.3) < 1e-15


def test_the_near_limit_circle_has_about_one_volt_of_margin():
    scenario = _by_name("circle_near_limit")
    assert NEAR_LIMIT in scenario.tags
    margin = LIMIT - required_voltage(scenario)
    assert 0.8 <= margin <= 1.3
    # the same number as the steady voltages of its constant (v, omega) directly
    reference = scenario.build_reference()
    steady = Vehicle().steady_voltages(reference.speed, reference.omega)
    assert required_voltage(scenario) == pytest.approx(np.max(np.abs(steady)), rel=1e-12)


def test_required_voltage_sees_the_plant_factors_the_change_and_the_accelerations():
    base = Scenario("base", {"name": "circle", "speed": 0.4}, 10.0, 1)
    hot = Scenario("hot", {"name": "circle", "speed": 0.4}, 10.0, 1, plant_factors={"mass": 3.0})
    later = Scenario(
        "later", {"name": "circle", "speed": 0.4}, 10.0, 1, plant_change=(5.0, {"mass": 3.0})
    )
    assert required_voltage(hot) > required_voltage(base)
    assert required_voltage(later) == pytest.approx(required_voltage(hot), rel=1e-12)
    # constant (v, omega): the inverse dynamics are the steady voltages
    assert required_voltage(base, accelerations=True) == pytest.approx(required_voltage(base))
    ramp = Scenario(
        "ramp",
        {"name": "line", "speed": 0.1, "speed_changes": [[1.0, 1.0]], "speed_ramp": 1.0},
        10.0,
        1,
    )
    assert required_voltage(ramp, accelerations=True) > required_voltage(ramp) + 3.0
    heavy = VehicleParams(friction_linear=20.0)
    assert required_voltage(base, heavy) > required_voltage(base)


@pytest.mark.parametrize("scenario", _all_scenarios(), ids=lambda s: s.name)
def test_every_scenario_is_feasible_at_24_volts_on_its_plant(scenario):
    steady = required_voltage(scenario)
    if NEAR_LIMIT in scenario.tags:
        assert steady < LIMIT
    else:
        assert steady <= LIMIT - MARGIN


@pytest.mark.parametrize("name", ADDED)
def test_the_new_scenarios_are_feasible_with_their_accelerations(name):
    assert required_voltage(_by_name(name), accelerations=True) < LIMIT


def _driven(suite, step: float = 0.05) -> list:
    return [s.build_reference().sample(np.arange(0.0, s.duration + step / 2, step)) for s in suite]


@pytest.mark.parametrize(
    ("suite", "count", "seeds", "durations"),
    [
        (COVERAGE_TRAINING_SUITE, (12, 16), (3, 4), (20.0, 20.0)),
        (COVERAGE_HOLDOUT_SUITE, (8, 10), (3, 3), (30.0, 40.0)),
    ],
    ids=["training", "holdout"],
)
def test_the_coverage_suites_are_small_and_cover_what_the_tracker_must_hold(
    suite, count, seeds, durations
):
    assert count[0] <= len(suite) <= count[1]
    for s in suite:
        assert seeds[0] <= s.seeds <= seeds[1] and durations[0] <= s.duration <= durations[1]
        assert s.spread_fields == COVERAGE_SPREAD_FIELDS and s.perturbation == 0.15
        assert s.noise and min(s.pose_offset_std) > 0
        assert {"armature_resistance", "wheel_radius"} <= set(s.spread_fields)
    samples = _driven(suite)
    speed = np.concatenate([np.abs(x.v) for x in samples])
    assert speed.min() <= 0.06 and speed.max() >= 1.1  # 0.05-1.2 m/s
    reversing = [s for s, x in zip(suite, samples, strict=True) if np.all(x.v < 0)]
    assert len(reversing) >= 3 and all("reverse" in s.tags for s in reversing)
    assert {s.name for s in reversing} == {s.name for s in suite if "reverse" in s.tags}
    assert any(np.all(x.v < 0) and np.ptp(x.v) > 0.4 for x in samples)  # reversing, retimed
    curvature = max(float(np.max(np.abs(x.omega / x.v))) for x in samples)
    assert curvature >= 1 / 0.15  # corners of 0.15 m radius or tighter
    changing = [s for s in suite if "speed_changes" in s.tags]
    assert changing and all(s.build_reference().speed_changes for s in changing)
    assert any(NEAR_LIMIT in s.tags for s in suite)
    # the runs' plants spread by up to ±15 % in every field, armature and wheel included
    factors = np.array(
        [
            [draw_run(s, i).factors[f] for f in COVERAGE_SPREAD_FIELDS]
            for s in suite
            for i in range(s.seeds)
        ]
    )
    assert np.all(np.abs(factors - 1.0) <= 0.15) and np.all(np.ptp(factors, axis=0) > 0.15)


@pytest.mark.parametrize(
    "scenario", COVERAGE_TRAINING_SUITE + COVERAGE_HOLDOUT_SUITE, ids=lambda s: s.name
)
def test_the_coverage_scenarios_are_feasible_with_their_accelerations(scenario):
    assert required_voltage(scenario, accelerations=True) < LIMIT


def _seed_voltages(scenario: Scenario) -> np.ndarray:
    """:func:`required_voltage` on each seed's own plant (its drawn and fixed factors) [V]."""
    nominal = VehicleParams()
    fixed_taken = replace(scenario, plant_factors={})  # the run's factors include the fixed ones
    out = []
    for i in range(scenario.seeds):
        factors = draw_run(scenario, i).factors
        plant = nominal.replace(**{f: getattr(nominal, f) * k for f, k in factors.items()})
        out.append(required_voltage(fixed_taken, plant))
    return np.array(out)


@pytest.mark.parametrize(
    "scenario",
    [s for s in COVERAGE_TRAINING_SUITE + COVERAGE_HOLDOUT_SUITE if NEAR_LIMIT not in s.tags]
    + [_by_name(name) for name in ADDED if name != "circle_near_limit"],
    ids=lambda s: s.name,
)
def test_every_seed_of_the_new_scenarios_is_feasible_on_its_own_plant(scenario):
    # only the near-limit scenarios' spread may take a plant over the limit
    assert np.all(_seed_voltages(scenario) < LIMIT)


def test_the_near_limit_circle_takes_some_seeds_over_the_limit():
    volts = _seed_voltages(_by_name("circle_near_limit"))
    assert np.sum(volts > LIMIT) == 4 and 26.0 < volts.max() < 26.5
