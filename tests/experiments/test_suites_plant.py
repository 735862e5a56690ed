"""Scenario plant fields: fixed factors, a wider spread, a change during the run; old draws kept."""

import hashlib
from dataclasses import replace

import numpy as np
import pytest

from agvtrack.control.kanayama import KanayamaController
from agvtrack.errors import ConfigError
from agvtrack.experiments.suites import (
    EVALUATION_SUITE,
    HOLDOUT_SUITE,
    PERTURBED_FIELDS,
    TRAINING_SUITE,
    VALIDATION_SUITE,
    Scenario,
    draw_run,
    noise_array,
    run_params,
    simulate_runs,
)
from agvtrack.sim import simulate
from agvtrack.vehicle import Vehicle, VehicleParams

#: SHA-256 of every draw of the suites as they were before scenarios had plant fields
#: (computed on commit 3e9f986): their descriptions, factors, start offsets, per-run plants and
#: the first 50 samples of their sensor noise.
SUITE_DIGESTS = {
    "training": "60cb5da1478c8a65bcf7ea224013d6c1f858ef217a7f0709a16218fd8331c018",
    "validation": "2ed95958f9bfb4a906624acc402456e723bbb9d33653648e72c153a0ce08768e",
    "evaluation": "c996afe5191b0ef9b68cb80c3ffbdd8cdb8955cffdb6fefcd034986e4428d253",
    "holdout": "5caffec77a7e59a28a9d240381d53c2ced47d5079a94794ed8ce56f17e16cb9f",
}
DIGEST_FIELDS = (
    "mass",
    "inertia",
    "friction_linear",
    "friction_angular",
    "armature_resistance",
    "wheel_radius",
)


def _digest(suite) -> str:
    h = hashlib.sha256()
    for s in suite:
        draws = [draw_run(s, i) for i in range(s.seeds)]
        h.update(repr(s.to_dict()).encode())
        h.update(repr(s.build_reference().to_dict()).encode())
        for d in draws:
            h.update(np.array([d.factors[f] for f in PERTURBED_FIELDS]).tobytes())
            h.update(np.asarray(d.pose_offset, dtype=np.float64).tobytes())
        p = run_params(VehicleParams(), draws)
        for f in DIGEST_FIELDS:
            value = np.asarray(getattr(p, f), dtype=np.float64)
            h.update(np.broadcast_to(value, (len(draws),)).tobytes())
        noise = noise_array(draws, 50, 5)
        h.update(b"none" if noise is None else noise.tobytes())
    return h.hexdigest()


def test_the_suites_that_were_keep_their_draws_bit_for_bit():
    suites = {
        "training": TRAINING_SUITE,
        "validation": VALIDATION_SUITE,
        "evaluation": EVALUATION_SUITE[:8],
        "holdout": HOLDOUT_SUITE,
    }
    assert {name: _digest(suite) for name, suite in suites.items()} == SUITE_DIGESTS
    d = draw_run(EVALUATION_SUITE[0], 3)
    assert d.factors == {
        "mass": 1.0984577059608698,
        "inertia": 1.2666610608949556,
        "friction_linear": 0.7580032925721052,
        "friction_angular": 1.1261028537202593,
    }
    assert d.pose_offset.tolist() == [
        0.05945447235578283,
        -0.00029983980818329057,
        -0.0591026425988137,
    ]


def test_fields_appended_to_the_spread_leave_the_old_draws_alone():
    base = EVALUATION_SUITE[0]
    wide = replace(base, spread_fields=(*PERTURBED_FIELDS, "armature_resistance", "wheel_radius"))
    for i in range(base.seeds):
        old, new = draw_run(base, i), draw_run(wide, i)
        assert {f: new.factors[f] for f in PERTURBED_FIELDS} == old.factors
        assert np.array_equal(new.pose_offset, old.pose_offset)
        for f in ("armature_resistance", "wheel_radius"):
            assert abs(new.factors[f] - 1.0) <= base.perturbation
    extra = np.array([[draw_run(wide, i).factors[f] for f in DIGEST_FIELDS[4:]] for i in range(10)])
    assert np.std(extra) > 0.05 * base.perturbation
    params = run_params(VehicleParams(), [draw_run(wide, i) for i in range(3)])
    assert np.shape(params.armature_resistance) == (3,)
    np.testing.assert_array_equal(
        params.wheel_radius, [0.1 * draw_run(wide, i).factors["wheel_radius"] for i in range(3)]
    )


def test_fixed_plant_factors_scale_every_seed_on_top_of_its_spread():
    base = EVALUATION_SUITE[0]
    hot = replace(base, name=base.name, plant_factors={"armature_resistance": 1.3, "mass": 2.0})
    nominal = VehicleParams()
    for i in range(3):
        d, plain = draw_run(hot, i), draw_run(base, i)
        assert d.factors["armature_resistance"] == 1.3
        assert d.factors["mass"] == plain.factors["mass"] * 2.0
        assert d.factors["inertia"] == plain.factors["inertia"]
    params = run_params(nominal, [draw_run(hot, i) for i in range(3)])
    np.testing.assert_array_equal(params.armature_resistance, [8.0 * 1.3] * 3)
    assert hot.plant().armature_resistance == pytest.approx(10.4)
    assert hot.plant().mass == 40.0 and hot.changed_plant() is None
    # a deterministic scenario on a fixed plant
    quiet = Scenario("quiet", {"name": "circle"}, 5.0, 1, plant_factors={"wheel_radius": 0.9})
    assert draw_run(quiet, 0).factors["wheel_radius"] == 0.9
    assert run_params(nominal, [draw_run(quiet, 0)]).wheel_radius.tolist() == [0.1 * 0.9]
    assert not quiet.stochastic


def test_the_description_names_plant_fields_only_when_set():
    assert set(EVALUATION_SUITE[0].to_dict()) == {
        "name",
        "reference",
        "duration",
        "seeds",
        "perturbation",
        "pose_offset_std",
        "noise",
        "stream",
    }
    s = Scenario(
        "s",
        {"name": "circle"},
        30.0,
        2,
        plant_factors={"wheel_radius": 0.9},
        spread_fields=("mass", "armature_resistance"),
        plant_change=(20.0, {"mass": 1.5}),
    )
    d = s.to_dict()
    assert d["plant_factors"] == {"wheel_radius": 0.9}
    assert d["spread_fields"] == ["mass", "armature_resistance"]
    assert d["plant_change"] == [20.0, {"mass": 1.5}]


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"plant_factors": {"colour": 1.1}}, "plant_factors.colour"),
        ({"plant_factors": {"mass": 0.0}}, "plant_factors.mass"),
        ({"plant_factors": {"mass": float("inf")}}, "plant_factors.mass"),
        ({"plant_factors": {"mass": True}}, "plant_factors.mass"),
        ({"plant_factors": [("mass", 1.2)]}, "plant_factors"),
        ({"spread_fields": ("mass", "mass")}, "spread_fields"),
        ({"spread_fields": ("mass", "track_reading")}, "spread_fields"),
        ({"spread_fields": "mass"}, "spread_fields"),
        ({"plant_change": (0.0, {"mass": 1.5})}, "plant_change"),
        ({"plant_change": (float("nan"), {"mass": 1.5})}, "plant_change"),
        ({"plant_change": (10.0,)}, "plant_change"),
        ({"plant_change": (10.0, {})}, "plant_change factors"),
        ({"plant_change": (10.0, {"mass": -1.0})}, "plant_change factors.mass"),
    ],
)
def test_bad_plant_fields_are_refused_naming_the_field(options, field):
    with pytest.raises(ConfigError) as info:
        Scenario("bad", {"name": "circle"}, 30.0, 2, **options)
    assert info.value.field == f"scenario 'bad' {field}"


def test_a_plant_change_reaches_the_simulation():
    scenario = Scenario(
        "payload",
        {"name": "circle", "speed": 0.4},
        2.0,
        2,
        perturbation=0.2,
        noise=True,
        plant_change=(1.0, {"mass": 1.5, "inertia": 1.5}),
    )
    controller = KanayamaController(voltage_limit=24.0)
    draws = [draw_run(scenario, i) for i in range(2)]
    result = simulate_runs(controller, scenario, draws)
    # the same as simulating the change by hand: each run's own plant, scaled
    params = run_params(VehicleParams(), draws)
    heavy = params.replace(mass=params.mass * 1.5, inertia=params.inertia * 1.5)
    by_hand = simulate(
        Vehicle(params),
        controller,
        scenario.build_reference(),
        duration=2.0,
        batch_size=2,
        pose_offset=np.array([d.pose_offset for d in draws]),
        voltage_limit=24.0,
        measurement_noise_series=noise_array(draws, 201, Vehicle(params).n_states),
        on_divergence="flag",
        plant_changes=[(1.0, Vehicle(heavy))],
    )
    np.testing.assert_array_equal(result.state, by_hand.state)
    assert "plant_changes" in result.info
    # and it changes the run after the change only
    still = simulate_runs(controller, replace(scenario, plant_change=None), draws)
    before, after = result.t < 1.0, result.t > 1.05
    np.testing.assert_array_equal(result.state[:, before], still.state[:, before])
    assert not np.allclose(result.state[:, after], still.state[:, after], rtol=0, atol=1e-9)
    # a run cut before the change has none
    cut = replace(scenario, duration=0.8)
    short = simulate_runs(controller, cut, [draw_run(cut, i) for i in range(2)])
    assert "plant_changes" not in short.info
    assert scenario.changed_plant().mass == 30.0
