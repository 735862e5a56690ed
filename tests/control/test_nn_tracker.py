"""The nn_tracker: feed-forward, per-member weights, the shipped weights."""

from dataclasses import replace

import numpy as np
import pytest

from agvtrack.control import make_controller
from agvtrack.control.nn_tracker import (
    N_FEATURES,
    NNTrackerController,
    feedforward_voltages,
    load_shipped,
    make_network,
)
from agvtrack.errors import ConfigError
from agvtrack.experiments.suites import EVALUATION_SUITE, draw_run, simulate_runs
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle, Lemniscate
from agvtrack.vehicle import Vehicle, VehicleParams


def _zero_feedback(**options):
    net = make_network(6, seed=1)
    net.set_params(np.zeros(net.n_params))
    return NNTrackerController(net, **options)


def test_feedforward_is_the_steady_state_voltage_of_a_constant_twist():
    vehicle = Vehicle()
    ref = Circle(speed=0.4, period=30.0).sample(np.array([3.0]))
    sample = type(ref)(**{k: v[0] for k, v in ref.__dict__.items()})
    ff = feedforward_voltages(vehicle, sample, 3)
    np.testing.assert_allclose(ff, np.tile(vehicle.steady_voltages(0.4, sample.omega), (3, 1)))


def test_feedforward_alone_holds_the_nominal_circle_from_the_exact_start():
    circle = Circle(speed=0.3, period=45.0, duration=40.0)
    start = np.array([0.0, 0.0, 0.0, 0.3, circle.omega])
    result = simulate(Vehicle(), _zero_feedback(), circle, initial_state=start)
    assert np.max(result.position_error) < 1e-6
    assert np.max(np.abs(result.speed_error)) < 1e-9


def test_feedforward_adds_the_acceleration_terms_of_a_varying_reference():
    # Lemniscate: v_d and ω_d vary, so holding them needs M̄ q̇_d; without the feedback the
    # tracker must still stay within a few millimetres of the reference from the exact start.
    ref = Lemniscate(size=2.0, period=60.0, duration=20.0)
    s0 = ref.sample(np.array([0.0]))
    start = np.array([0.0, 0.0, s0.theta[0], s0.v[0], s0.omega[0]])
    result = simulate(Vehicle(), _zero_feedback(), ref, initial_state=start)
    assert np.max(result.position_error) < 5e-3


def test_per_member_weights_equal_separate_runs():
    net = make_network(4, seed=3)
    thetas = np.stack([net.get_params(), 0.5 * net.get_params()])
    ref = Circle(duration=3.0)
    batched = simulate(Vehicle(), NNTrackerController(net, theta=thetas), ref, batch_size=2)
    for k in range(2):
        # a batch of two copies of member k: the plant's batched path, member k's weights only
        same = simulate(
            Vehicle(), NNTrackerController(net, theta=thetas[[k, k]]), ref, batch_size=2
        )
        np.testing.assert_array_equal(batched.state[k], same.state[0])
    assert not np.array_equal(batched.state[0], batched.state[1])


def test_bad_weights_are_config_errors():
    net = make_network(4)
    with pytest.raises(ConfigError, match="controller.theta"):
        NNTrackerController(net, theta=np.zeros(3))
    with pytest.raises(ConfigError, match="controller.net"):
        NNTrackerController(make_network(4).__class__((3, 4, 2)))
    controller = NNTrackerController(net, theta=np.zeros((3, net.n_params)))
    with pytest.raises(ConfigError, match="one per batch member"):
        controller.reset(2)
    with pytest.raises(ConfigError, match="tracker.hidden"):
        make_network(0)


def test_shipped_weights_load_with_their_provenance():
    net, provenance = load_shipped()
    assert net.layer_sizes[0] == N_FEATURES
    assert provenance["command"].startswith("agvtrack train-tracker")
    assert isinstance(provenance["seed"], int) and provenance["date"][:2] == "20"
    controller = make_controller({"name": "nn_tracker", "voltage_limit": 24.0}, VehicleParams())
    np.testing.assert_array_equal(controller.theta[0], net.get_params())


def test_the_shipped_teacher_is_the_tuned_lqr_with_thirty_times_the_position_weights():
    from agvtrack.experiments.tune_baselines import baseline_tables

    _, provenance = load_shipped()
    teacher = provenance["settings"]["teacher"]
    tuned = baseline_tables()["lqr"]
    assert teacher["name"] == tuned.pop("name") == "lqr"
    assert set(teacher) == set(tuned) | {"name"}
    for name, value in tuned.items():
        factor = 30.0 if name in ("q_along", "q_cross") else 1.0
        assert teacher[name] == pytest.approx(factor * value, rel=1e-12), name
    assert "--teacher-gain q_along=30" in provenance["command"]
    assert "--wide-offset-std 0.2" in provenance["command"]
    assert provenance["settings"]["wide_offset_std"] == 0.2


def test_the_shipped_stage_two_is_the_example_settings_file_stopped_on_the_held_out_median():
    import tomllib
    from pathlib import Path

    _, provenance = load_shipped()
    example = Path(__file__).parents[2] / "examples" / "nn_tracker_stage2.toml"
    table = tomllib.loads(example.read_text(encoding="utf-8"))["tracker"]
    settings = provenance["settings"]
    for name, value in table.items():
        assert settings[name] == value, name
    assert settings["closed_loop_iterations"] == 22 and settings["start_weights"] is None
    assert "--config examples/nn_tracker_stage2.toml" in provenance["command"]
    closed = provenance["closed_loop"]
    assert closed["validation_metric"] == "median_position_rmse"
    # stage 2 moved the weights, and only to a better held-out median than stage 1's
    assert closed["best_iteration"] > 0
    assert closed["best_validation_cost"] < closed["start_validation_cost"]


@pytest.mark.parametrize("offset", [(0.0, -0.15, 0.0), (0.0, -0.3, 0.0), (0.0, 0.3, 0.0)])
def test_shipped_tracker_recovers_from_a_start_well_off_the_path_like_its_teacher(offset):
    # trained on 5 cm start offsets only, the network ran to a wrong orbit 0.9 m away from a
    # start 10-15 cm inside the circle (and the previous weights ran away from 30 cm)
    from agvtrack.experiments.tracker import scale_teacher_gains
    from agvtrack.experiments.tune_baselines import baseline_tables

    teacher = scale_teacher_gains(baseline_tables()["lqr"], {"q_along": 30, "q_cross": 30})
    reference = Circle(speed=0.2, period=50.0, duration=30.0)
    rmse = {}
    for name, table in (("tracker", {"name": "nn_tracker"}), ("teacher", teacher)):
        controller = make_controller(table | {"voltage_limit": 24.0}, VehicleParams())
        result = simulate(
            Vehicle(), controller, reference, voltage_limit=24.0, pose_offset=list(offset)
        )
        rmse[name] = float(result.metrics()["position_rmse"][0])
        assert result.position_error[0, -1] < 0.01, name
    assert rmse["tracker"] < 1.1 * rmse["teacher"]


def test_shipped_tracker_never_diverges_on_a_quick_evaluation_scenario():
    scenario = replace(EVALUATION_SUITE[0], duration=10.0)
    draws = [draw_run(scenario, i) for i in range(4)]
    tracker = make_controller({"name": "nn_tracker", "voltage_limit": 24.0}, VehicleParams())
    fopid = make_controller({"name": "fopid", "voltage_limit": 24.0}, VehicleParams())
    ours = simulate_runs(tracker, scenario, draws)
    theirs = simulate_runs(fopid, scenario, draws)
    assert not ours.diverged.any()
    assert np.max(ours.position_error) < 0.5
    # position-aware: it ends closer to the reference than the FOPID on every run
    assert np.all(ours.position_error[:, -1] < theirs.position_error[:, -1])


def test_missing_or_foreign_weight_files_are_named(tmp_path):
    from agvtrack.errors import ModelFileError
    from agvtrack.io import write_json

    with pytest.raises(ConfigError, match="controller.path"):
        make_controller({"name": "nn_tracker", "path": str(tmp_path / "no.json")}, VehicleParams())
    other = write_json(tmp_path / "other.json", {"theta": [0.0]}, kind="something_else")
    with pytest.raises(ModelFileError, match="kind"):
        make_controller({"name": "nn_tracker", "path": str(other)}, VehicleParams())
    broken = write_json(tmp_path / "broken.json", {"hidden": 4}, kind="nn_tracker_weights")
    with pytest.raises(ModelFileError, match="not a tracker weights file"):
        make_controller({"name": "nn_tracker", "path": str(broken)}, VehicleParams())
