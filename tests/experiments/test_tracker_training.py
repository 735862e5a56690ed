"""Training the tracker: stage 2's batched residuals, the validation stop, saved weights."""

from dataclasses import replace

import numpy as np
import pytest

from agvtrack.control.nn_tracker import NNTrackerController, load_weights, make_network
from agvtrack.errors import ConfigError
from agvtrack.experiments.suites import TRAINING_SUITE, VALIDATION_SUITE, draw_run, simulate_runs
from agvtrack.experiments.tracker import (
    RESIDUAL_SCALES,
    TrackerRunsProblem,
    TrackerTrainingSettings,
    closed_loop_residuals,
    holdout_scores,
    imitation_data,
    save_weights,
    scale_teacher_gains,
    train_tracker,
)

SHORT = (replace(TRAINING_SUITE[1], duration=2.0, seeds=2),)


def test_batched_residuals_equal_one_simulation_per_weight_vector():
    net = make_network(3, seed=2)
    problem = TrackerRunsProblem(net, SHORT, seeds=2, voltage_limit=24.0)
    thetas = np.stack([net.get_params(), net.get_params() * 0.7, net.get_params() + 0.01])
    batched = problem.residuals(thetas)
    draws = [draw_run(SHORT[0], i) for i in range(2)]
    for k in (0, 2):
        # two copies of the same weights keep the plant on its batched path
        result = simulate_runs(
            NNTrackerController(net, theta=np.repeat(thetas[[k]], 4, axis=0)),
            SHORT[0],
            draws,
            repeat=2,
        )
        alone = closed_loop_residuals(result, 24.0, 2)[:2].reshape(-1)
        np.testing.assert_array_equal(batched[k], alone)


def test_imitation_targets_are_the_teacher_minus_the_feedforward():
    x, y = imitation_data(SHORT, stride=50)
    assert x.shape[1] == 8 and y.shape == (x.shape[0], 2)
    assert x.shape[0] == 2 * len(range(0, 201, 50))
    # at rest on the start pose the teacher asks for more than the feed-forward: y ≠ 0
    assert np.all(np.isfinite(y)) and np.max(np.abs(y)) > 0.01


def test_training_keeps_the_best_validation_weights_and_saves_them(tmp_path):
    settings = TrackerTrainingSettings(
        hidden=3,
        imitation_epochs=5,
        closed_loop_iterations=1,
        closed_loop_seeds=1,
        closed_loop_duration=2.0,
        validation_seeds=1,
        stride=20,
        training_suite=SHORT,
        validation_suite=(replace(VALIDATION_SUITE[1], duration=2.0, seeds=1),),
    )
    result = train_tracker(settings)
    closed = result.closed_loop
    assert closed["best_validation_cost"] <= closed["start_validation_cost"]
    path = save_weights(tmp_path / "w.json", result, "agvtrack train-tracker --out x")
    net, provenance = load_weights(path)
    np.testing.assert_array_equal(net.get_params(), result.net.get_params())
    assert provenance["seed"] == 0 and provenance["command"].endswith("--out x")


@pytest.mark.parametrize("validation_duration", [None, 3.0])
def test_validation_runs_have_their_own_length(validation_duration):
    validation = (replace(VALIDATION_SUITE[0], duration=3.0, seeds=1),)
    settings = TrackerTrainingSettings(
        hidden=3,
        imitation_epochs=2,
        closed_loop_duration=1.0,
        validation_seeds=1,
        validation_duration=validation_duration,
        stride=20,
        training_suite=SHORT,
        validation_suite=validation,
    )
    result = train_tracker(settings)
    length = 1.0 if validation_duration is None else validation_duration
    problem = TrackerRunsProblem(
        result.net, (replace(validation[0], duration=length),), 1, voltage_limit=24.0
    )
    cost = problem.cost(result.net.get_params())
    assert result.closed_loop["start_validation_cost"] == cost


@pytest.mark.slow
def test_an_lqr_teacher_gives_its_own_voltages_at_the_states_it_visited():
    from agvtrack.control import make_controller
    from agvtrack.control.base import Observation
    from agvtrack.control.nn_tracker import OUTPUT_SCALE, feedforward_voltages
    from agvtrack.trajectory import ReferenceSample
    from agvtrack.vehicle import Vehicle, VehicleParams

    teacher = {"name": "lqr", "q_cross": 5000.0}
    x, y = imitation_data(SHORT, stride=50, teacher=teacher)
    x_k, y_k = imitation_data(SHORT, stride=50)
    assert not np.allclose(y, y_k)  # another teacher, other targets
    sc = SHORT[0]
    draws = [draw_run(sc, i) for i in range(sc.seeds)]
    lqr = make_controller({**teacher, "voltage_limit": 24.0}, VehicleParams())
    result = simulate_runs(lqr, sc, draws)
    states = result.state[:, ::50].reshape(-1, result.state.shape[-1])
    ref = ReferenceSample(
        **{
            k: np.tile(getattr(result.reference, k)[::50], sc.seeds)
            for k in ReferenceSample.__dataclass_fields__
        }
    )
    fresh = make_controller({**teacher, "voltage_limit": 24.0}, VehicleParams())
    fresh.reset(states.shape[0])
    u = fresh.step(Observation(0.0, states, ref)) - feedforward_voltages(
        Vehicle(), ref, states.shape[0]
    )
    mixed = np.stack((0.5 * (u[:, 0] + u[:, 1]), 0.5 * (u[:, 0] - u[:, 1])), -1) / OUTPUT_SCALE
    np.testing.assert_allclose(y, mixed, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    "change",
    [
        {"seed": -1},
        {"seed": 1.5},
        {"hidden": 0},
        {"closed_loop_iterations": -1},
        {"fd_step": 0.0},
        {"validation_duration": 0.0},
        {"teacher": {"name": "pid"}},
        {"residual_scales": {"bogus": 1.0}},
        {"residual_scales": {"along": 0.0}},
        {"residual_scales": {"heading": True}},
        {"validation_metric": "rmse"},
        {"start_weights": 3},
        {"equal_runs": 1},
    ],
)
def test_bad_settings_are_named(change):
    with pytest.raises(ConfigError, match=f"tracker.{next(iter(change))}"):
        replace(TrackerTrainingSettings(), **change).check()


def test_teacher_gains_are_scaled_from_the_table_or_the_default():
    from agvtrack.control.lqr import LQRController

    table = {"name": "lqr", "q_along": 10.0, "q_heading": 3.0}
    scaled = scale_teacher_gains(table, {"q_along": 30, "q_cross": 2.0})
    assert scaled == {
        "name": "lqr",
        "q_along": 300.0,
        "q_heading": 3.0,
        "q_cross": 2.0 * LQRController.DEFAULTS["q_cross"],
    }
    assert table == {"name": "lqr", "q_along": 10.0, "q_heading": 3.0}  # not changed
    assert scale_teacher_gains({"name": "kanayama"}, {"ky": 0.5})["ky"] == 8.0  # 0.5 × 16
    with pytest.raises(ConfigError, match="tracker.teacher_gain"):
        scale_teacher_gains({"name": "kanayama"}, {"q_along": 2.0})
    with pytest.raises(ConfigError, match="tracker.teacher_gain.kx"):
        scale_teacher_gains({"name": "kanayama"}, {"kx": 0.0})


def test_holdout_scores_pool_every_run_of_the_suite():
    from agvtrack.control import make_controller
    from agvtrack.vehicle import VehicleParams

    suite = (
        replace(SHORT[0], name="a", seeds=2),
        replace(SHORT[0], name="b", seeds=3, reference={"name": "circle"}),
    )
    table = {"name": "kanayama", "ky": 30.0}
    scores = holdout_scores({"k": table}, suite)["k"]
    rmse = []
    for scenario in suite:
        draws = [draw_run(scenario, i) for i in range(scenario.seeds)]
        controller = make_controller({**table, "voltage_limit": 24.0}, VehicleParams())
        rmse.append(simulate_runs(controller, scenario, draws).metrics()["position_rmse"])
    rmse = np.concatenate(rmse)
    assert rmse.size == 5
    np.testing.assert_allclose(scores["median_position_rmse"], np.median(rmse), rtol=1e-12)
    np.testing.assert_allclose(scores["max_position_rmse"], np.max(rmse), rtol=1e-12)
    assert scores["diverged"] == 0 and scores["mean_voltage_tv_per_s"] > 0


def test_residual_scales_divide_their_own_terms_only():
    net = make_network(3, seed=2)
    sc = SHORT[0]
    draws = [draw_run(sc, i) for i in range(2)]
    result = simulate_runs(NNTrackerController(net), sc, draws)
    base = closed_loop_residuals(result, 24.0, 2)
    np.testing.assert_array_equal(base, closed_loop_residuals(result, 24.0, 2, RESIDUAL_SCALES))
    doubled = {name: 2.0 * value for name, value in RESIDUAL_SCALES.items()}
    np.testing.assert_allclose(
        closed_loop_residuals(result, 24.0, 2, doubled), base / 2, rtol=1e-15
    )
    samples = result.state.shape[1]
    heading = slice(2 * samples, 3 * samples)  # along, cross, heading, ... per member
    wide = closed_loop_residuals(result, 24.0, 2, {**RESIDUAL_SCALES, "heading": 0.5})
    np.testing.assert_allclose(wide[:, heading], base[:, heading] / 10, rtol=1e-14)
    keep = np.ones(base.shape[1], bool)
    keep[heading] = False
    np.testing.assert_array_equal(wide[:, keep], base[:, keep])
    settings = TrackerTrainingSettings(residual_scales={"heading": 0.5})
    assert settings.scales() == {**RESIDUAL_SCALES, "heading": 0.5}
    assert RESIDUAL_SCALES["heading"] == 0.05  # the defaults are not changed


def test_stage_two_may_draw_more_runs_than_the_scenario_has_seeds():
    net = make_network(3, seed=2)
    capped = TrackerRunsProblem(net, SHORT, seeds=3, voltage_limit=24.0)
    extra = TrackerRunsProblem(net, SHORT, seeds=3, voltage_limit=24.0, extra_draws=True)
    assert capped.runs == 2 and extra.runs == 3
    draws = extra.groups[0][1]
    assert [d.pose_offset.tolist() for d in draws] == [
        draw_run(replace(SHORT[0], seeds=3), i).pose_offset.tolist() for i in range(3)
    ]
    assert draws[2].pose_offset.tolist() != draws[0].pose_offset.tolist()


def test_stage_two_from_a_weights_file_with_the_median_position_rmse_stop(tmp_path):
    start = make_network(8, seed=4)
    first = TrackerTrainingSettings(
        hidden=8, imitation_epochs=1, stride=50, training_suite=SHORT, validation_suite=SHORT
    )
    seeded = train_tracker(first)
    seeded.net.set_params(start.get_params())
    path = save_weights(tmp_path / "start.json", seeded, "agvtrack train-tracker --out s")
    validation = (replace(VALIDATION_SUITE[0], duration=3.0, seeds=2),)
    settings = TrackerTrainingSettings(
        closed_loop_iterations=0,
        closed_loop_seeds=3,
        closed_loop_duration=1.5,
        validation_seeds=2,
        validation_duration=3.0,
        validation_metric="median_position_rmse",
        start_weights=str(path),
        residual_scales={"increment": 30.0},
        training_suite=SHORT,
        validation_suite=validation,
    )
    result = train_tracker(settings)
    np.testing.assert_array_equal(result.net.get_params(), start.get_params())
    assert result.imitation["start_weights"] == str(path)
    assert result.imitation["provenance"]["command"].endswith("--out s")
    closed = result.closed_loop
    assert closed["runs"] == 3  # beyond SHORT's 2 seeds
    assert closed["validation_metric"] == "median_position_rmse"
    assert closed["residual_scales"]["increment"] == 30.0
    draws = [draw_run(validation[0], i) for i in range(2)]
    tracker = NNTrackerController(start, voltage_limit=24.0)
    rmse = simulate_runs(tracker, validation[0], draws).metrics()
    assert closed["start_validation_cost"] == pytest.approx(
        np.median(rmse["position_rmse"]), rel=1e-12
    )


def test_the_median_position_rmse_stop_scores_as_holdout_scores_does(tmp_path):
    suite = (
        replace(SHORT[0], name="a", seeds=3, duration=3.0),
        replace(SHORT[0], name="b", seeds=2, duration=3.0, reference={"name": "circle"}),
    )
    seeded = train_tracker(
        TrackerTrainingSettings(
            hidden=8, imitation_epochs=2, stride=50, training_suite=SHORT, validation_suite=SHORT
        )
    )
    path = save_weights(tmp_path / "w.json", seeded, "agvtrack train-tracker --out w")
    problem = TrackerRunsProblem(seeded.net, suite, seeds=3, voltage_limit=24.0)
    assert problem.runs == 5
    theta = seeded.net.get_params()
    expected = holdout_scores({"n": {"name": "nn_tracker", "path": str(path)}}, suite)["n"]
    score = problem.score(theta, "median_position_rmse")
    np.testing.assert_allclose(score, expected["median_position_rmse"], rtol=1e-12)
    mean = problem.score(theta, "mean_position_rmse")
    np.testing.assert_allclose(mean, expected["mean_position_rmse"], rtol=1e-12)
    assert problem.score(theta, "cost") == problem.cost(theta)


def test_equalised_runs_scale_each_run_by_the_median_over_its_position_rmse():
    net = make_network(3, seed=2)
    suite = (replace(SHORT[0], seeds=3),)
    problem = TrackerRunsProblem(net, suite, seeds=3, voltage_limit=24.0)
    theta = net.get_params()
    plain = problem.residuals(np.stack([theta, 1.1 * theta])).reshape(2, 3, -1)
    assert [w.tolist() for w in problem.run_weights()] == [[1.0, 1.0, 1.0]]
    rmse = problem.equalise(theta)
    np.testing.assert_array_equal(rmse, problem.position_rmse(theta))
    factors = np.median(rmse) / rmse
    assert sorted(factors.tolist())[1] == 1.0 and not np.allclose(factors, 1.0)
    weighted = problem.residuals(np.stack([theta, 1.1 * theta])).reshape(2, 3, -1)
    np.testing.assert_allclose(weighted, plain * factors[None, :, None], rtol=1e-15)


def test_wide_offsets_add_a_copy_of_every_training_reference_with_its_own_stream():
    plain = TrackerTrainingSettings()
    assert plain.imitation_suite() == plain.training_suite
    wide = replace(plain, wide_offset_std=0.2)
    suite = wide.imitation_suite()
    n = len(plain.training_suite)
    assert suite[:n] == plain.training_suite and len(suite) == 2 * n
    for original, copy in zip(suite[:n], suite[n:], strict=True):
        assert copy.name == original.name + "_wide"
        assert copy.pose_offset_std == (0.2, 0.2, 0.2)
        assert copy.reference == original.reference and copy.seeds == original.seeds
        # another stream: not the original's offsets scaled up
        a, b = draw_run(original, 0).pose_offset, draw_run(copy, 0).pose_offset
        assert not np.allclose(b, a * 0.2 / 0.05)
    for bad in (-0.1, float("nan"), 2.0, True):
        with pytest.raises(ConfigError, match="wide_offset_std"):
            replace(plain, wide_offset_std=bad).check()
