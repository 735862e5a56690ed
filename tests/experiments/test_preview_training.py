"""Training the preview tracker: the teacher's conversion, its labels, aggregation, the gains."""

import numpy as np
import pytest

pytest.importorskip("casadi")

from agvtrack.control import make_controller  # noqa: E402
from agvtrack.control.mpc import NMPCController  # noqa: E402
from agvtrack.control.nn_tracker import OUTPUT_SCALE, feedforward_voltages  # noqa: E402
from agvtrack.control.preview_tracker import N_FEATURES, PreviewTrackerController  # noqa: E402
from agvtrack.errors import ConfigError  # noqa: E402
from agvtrack.experiments.preview_tracker import (  # noqa: E402
    INTEGRAL_TIME,
    PreviewTrainingSettings,
    _pairs,
    initial_integral_gains,
    label_states,
    teacher_table,
)
from agvtrack.experiments.suites import Scenario  # noqa: E402
from agvtrack.experiments.tune_baselines import baseline_tables  # noqa: E402
from agvtrack.nn.network import MLP  # noqa: E402
from agvtrack.sim import simulate  # noqa: E402
from agvtrack.vehicle import Vehicle, VehicleParams  # noqa: E402


def test_the_teacher_is_the_tuned_nmpc_on_a_five_times_finer_grid():
    tuned = {**NMPCController.DEFAULTS, **baseline_tables()["nmpc"]}
    table = teacher_table(position_factor=10.0, horizon=100)
    assert table["sample_time"] == 0.01 and table["horizon"] == 100  # one second ahead
    assert table["q_position"] == pytest.approx(tuned["q_position"] * 0.2 * 10.0)
    assert table["q_heading"] == pytest.approx(tuned["q_heading"] * 0.2)
    assert table["q_speed"] == pytest.approx(tuned["q_speed"] * 0.2)
    assert table["r_increment"] == pytest.approx(tuned["r_increment"] * 5.0)
    assert table["terminal_weight"] == pytest.approx(tuned["terminal_weight"] * 5.0)


def test_labels_at_the_teachers_own_states_are_its_own_voltages():
    # Labelling the states of the teacher's own closed loop, every sample, with the voltages
    # it applied before each, repeats the same sequence of warm-started solves.
    scenario = Scenario("label_check", {"name": "circle"}, 0.3, 1)
    table = teacher_table(horizon=10)
    reference = scenario.build_reference()
    teacher = make_controller({**table, "reference": reference}, VehicleParams())
    offset = np.array([0.03, -0.02, 0.05])
    run = simulate(
        Vehicle(), teacher, reference, duration=0.3, pose_offset=offset, voltage_limit=24.0
    )
    k = np.arange(1, run.t.size - 1)
    labels = label_states(table, scenario, run.t[k], run.state[0, k], run.voltages[0, k - 1])
    # the first label is a cold start where the closed loop had a warm one: equal within
    # IPOPT's tolerance; from then on the solves start from the same guesses
    np.testing.assert_allclose(labels[0], run.voltages[0, 1], atol=1e-4)
    np.testing.assert_allclose(labels[1:], run.voltages[0, k[1:]], atol=1e-9)


def test_pairs_hold_the_teachers_correction_in_mixer_coordinates():
    scenario = Scenario("pairs_check", {"name": "circle"}, 2.0, 1)
    reference = scenario.build_reference()
    times = np.array([0.5, 1.0])
    states = np.array([[0.1, 0.0, 0.1, 0.3, -0.1], [0.2, -0.05, 0.2, 0.3, -0.2]])
    voltages = np.array([[5.0, 7.0], [-3.0, 4.0]])
    X, Y = _pairs([(scenario, times, states, voltages[::-1])], [voltages])
    assert X.shape == (2, N_FEATURES)
    ff = feedforward_voltages(Vehicle(), reference.sample(times), 2)
    correction = voltages - ff
    np.testing.assert_allclose(Y[:, 0] * OUTPUT_SCALE, 0.5 * (correction[:, 0] + correction[:, 1]))
    np.testing.assert_allclose(Y[:, 1] * OUTPUT_SCALE, 0.5 * (correction[:, 0] - correction[:, 1]))
    # driven in reverse, the common-mode target is the virtual forward robot's: turned by d
    backward = Scenario("pairs_check_reverse", {"name": "circle", "reverse": True}, 2.0, 1)
    _, Y_back = _pairs([(backward, times, states, voltages[::-1])], [voltages])
    ff_back = feedforward_voltages(Vehicle(), backward.build_reference().sample(times), 2)
    back = voltages - ff_back
    np.testing.assert_allclose(Y_back[:, 0] * OUTPUT_SCALE, -0.5 * (back[:, 0] + back[:, 1]))


def test_starting_integral_gains_are_the_proportional_gains_over_the_integral_time():
    eps, kp = 1e-3, 150.0
    w1 = np.zeros((2, N_FEATURES))
    w1[0, 0], w1[1, 1] = eps, eps  # e1 / 0.1 m, e2 / 0.1 m
    w2 = np.array([[kp * 0.1 / (10.0 * eps), 0.0], [0.0, 0.5 * kp * 0.1 / (10.0 * eps)]])
    net = MLP.from_weights([w1, w2], [np.zeros(2), np.zeros(2)], ("tansig", "purelin"))
    gains = initial_integral_gains(net)
    np.testing.assert_allclose(gains, [kp / INTEGRAL_TIME, 0.5 * kp / INTEGRAL_TIME], rtol=1e-6)
    flipped = MLP.from_weights([w1, -w2], [np.zeros(2), np.zeros(2)], ("tansig", "purelin"))
    np.testing.assert_array_equal(initial_integral_gains(flipped), [0.0, 0.0])


@pytest.mark.slow
def test_quick_training_lowers_the_imitation_error_and_writes_a_loadable_file(tmp_path):
    from agvtrack.control.preview_tracker import load_weights
    from agvtrack.experiments.preview_tracker import save_weights, train_preview_tracker

    lines: list[str] = []
    result = train_preview_tracker(PreviewTrainingSettings.quick(), log=lines.append)
    rounds = result.imitation["rounds"]
    assert len(rounds) == 2 and rounds[1]["total_pairs"] > rounds[0]["pairs"]
    assert rounds[1]["policy"] == "learner"
    path = save_weights(tmp_path / "p.json", result, "test")
    net, gains, provenance = load_weights(path)
    np.testing.assert_array_equal(net.get_params(), result.net.get_params())
    np.testing.assert_array_equal(gains, result.gains)
    assert provenance["teacher"]["name"] == "nmpc"
    assert isinstance(result.controller(), PreviewTrackerController)
    assert any("aggregation round 1" in line for line in lines)


def _stage_one_parameters() -> tuple[MLP, np.ndarray]:
    """The stage-1 parameters (the first shipped file, kept loadable by path)."""
    from importlib import resources

    from agvtrack.control.preview_tracker import load_weights

    with resources.as_file(resources.files("agvtrack") / "data" / "nn_preview_stage1.json") as path:
        net, gains, provenance = load_weights(path)
    assert provenance["settings"]["closed_loop_iterations"] == 0  # stage 1 only
    return net, gains


def test_stage_two_terms_are_the_residuals_term_by_term_and_their_costs_sum_to_the_cost():
    from dataclasses import replace

    from agvtrack.experiments.preview_tracker import (
        POSITION_AND_VARIATION_TERMS,
        STAGE2_TERMS,
        _member_factory,
    )
    from agvtrack.experiments.suites import COVERAGE_TRAINING_SUITE, draw_run, simulate_runs
    from agvtrack.experiments.tracker import (
        RESIDUAL_SCALES,
        TrackerRunsProblem,
        closed_loop_residuals,
        closed_loop_terms,
    )

    net, gains = _stage_one_parameters()
    theta = np.concatenate((net.get_params(), gains))
    factory = _member_factory(net, 24.0)
    scenario = replace(COVERAGE_TRAINING_SUITE[2], duration=2.0)
    result = simulate_runs(
        factory(np.tile(theta, (2, 1)), scenario),
        scenario,
        [draw_run(scenario, 0), draw_run(scenario, 1)],
        voltage_limit=24.0,
    )
    late = (1.0, 3.0)
    terms = closed_loop_terms(result, 24.0, 2, late=late)
    assert list(terms) == list(RESIDUAL_SCALES) == list(STAGE2_TERMS)
    whole = closed_loop_residuals(result, 24.0, 2, late=late)
    assert whole.tobytes() == np.concatenate(list(terms.values()), axis=1).tobytes()
    kept = closed_loop_residuals(result, 24.0, 2, late=late, terms=POSITION_AND_VARIATION_TERMS)
    expected = np.concatenate([terms[name] for name in POSITION_AND_VARIATION_TERMS], axis=1)
    assert kept.tobytes() == expected.tobytes()
    # the increment scale weighs the voltage variation alone: a quarter of it, 16 times the term
    finer = closed_loop_terms(result, 24.0, 2, {**RESIDUAL_SCALES, "increment": 2.5}, late)
    np.testing.assert_allclose(finer["increment"], 4.0 * terms["increment"], rtol=1e-15)
    assert finer["along"].tobytes() == terms["along"].tobytes()
    # samples from t = 1 s on weigh 3 times as much in the tracking terms
    early = closed_loop_terms(result, 24.0, 2)
    after = np.asarray(result.t) >= 1.0
    np.testing.assert_allclose(terms["cross"][:, after], np.sqrt(3.0) * early["cross"][:, after])
    assert terms["cross"][:, ~after].tobytes() == early["cross"][:, ~after].tobytes()

    suite = tuple(replace(s, duration=2.0) for s in COVERAGE_TRAINING_SUITE[:3])
    problem = TrackerRunsProblem(
        net, suite, 1, 24.0, factory=factory, late=late, terms=POSITION_AND_VARIATION_TERMS
    )
    shares = problem.cost_terms(theta)
    assert list(shares) == list(POSITION_AND_VARIATION_TERMS)
    np.testing.assert_allclose(sum(shares.values()), problem.cost(theta), rtol=1e-12)
    with pytest.raises(ConfigError, match="tracker.residual_terms"):
        TrackerRunsProblem(net, suite, 1, 24.0, factory=factory, terms=("along", "effort"))


def test_equal_runs_can_count_a_run_lost_at_the_start_by_its_own_error():
    from dataclasses import replace

    from agvtrack.experiments.preview_tracker import _member_factory
    from agvtrack.experiments.suites import COVERAGE_TRAINING_SUITE
    from agvtrack.experiments.tracker import TrackerRunsProblem

    net, gains = _stage_one_parameters()
    theta = np.concatenate((net.get_params(), gains))
    by_name = {s.name: s for s in COVERAGE_TRAINING_SUITE}
    # the stage-1 law loses the first draw of the near-limit circle within 15 s
    suite = (
        replace(by_name["cover_circle_near_limit"], duration=15.0),
        replace(by_name["cover_staircase"], duration=15.0),
    )
    problem = TrackerRunsProblem(net, suite, 1, 24.0, factory=_member_factory(net, 24.0))
    assert np.isinf(problem.position_rmse(theta)[0])
    with pytest.raises(ConfigError, match="tracker.equal_runs"):
        problem.equalise(theta)
    rmse = problem.equalise(theta, count_lost=True)
    assert np.all(np.isfinite(rmse)) and rmse[0] > 1.0 > rmse[1]
    weights = np.concatenate(problem.run_weights())
    np.testing.assert_allclose(weights * rmse, np.median(rmse), rtol=1e-15)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("residual_terms", ()),
        ("residual_terms", ("along", "along")),
        ("residual_terms", ("along", "effort")),
        ("residual_terms", "along"),
        ("increment_scale", 0.0),
        ("closed_loop_duration", float("nan")),
        ("equal_runs", 1),
        ("validation_metric", "rmse"),
        ("max_fail", 0),
        ("damping_tau", 0.0),
        ("geodesic", "yes"),
    ],
)
def test_bad_stage_two_settings_are_refused_by_name(field, value):
    from dataclasses import replace

    with pytest.raises(ConfigError, match=f"tracker.{field}"):
        replace(PreviewTrainingSettings(), **{field: value}).check()


class _LinearProblem:
    """Residuals ``A θ − b`` of a batch of parameter vectors (a stand-in for the closed loop)."""

    runs = 1

    def __init__(self, A: np.ndarray, b: np.ndarray, penalty=lambda theta: 0.0) -> None:
        self.A, self.b, self.penalty = A, b, penalty

    def residuals(self, thetas: np.ndarray) -> np.ndarray:
        return np.atleast_2d(thetas) @ self.A.T - self.b

    def score(self, theta: np.ndarray, metric: str) -> float:
        r = self.residuals(theta)[0]
        return float(0.5 * r @ r) + self.penalty(theta)


def test_the_anchor_scale_weighs_each_parameters_pull_back_to_the_start():
    from agvtrack.experiments.preview_tracker import _anchor_scale
    from agvtrack.experiments.tracker import closed_loop_lm

    theta0 = np.array([0.5, -2.0, 600.0, -400.0])
    np.testing.assert_array_equal(_anchor_scale(theta0, 2, False), np.ones(4))
    np.testing.assert_array_equal(_anchor_scale(theta0, 2, True), [1.0, 1.0, 600.0, 400.0])
    rng = np.random.default_rng(0)
    A = rng.normal(size=(8, 4))
    b = rng.normal(size=8)
    problem = _LinearProblem(A, b)
    weight = 0.5
    scale = _anchor_scale(theta0, 2, True)
    # validated on the whole objective, so that the best iterate is its minimiser
    anchored = _LinearProblem(
        A, b, lambda theta: 0.5 * float(np.sum((weight * (theta - theta0) / scale) ** 2))
    )
    theta, record = closed_loop_lm(
        problem,
        anchored,
        theta0,
        iterations=50,
        max_fail=50,
        metric="cost",
        anchor_weight=weight,
        fd_step=1e-7,
        damping_tau=1e-3,
        say=lambda line: None,
        anchor_scale=scale,
    )
    # the minimiser of ½‖Aθ − b‖² + ½‖w (θ − θ₀) / s‖², in closed form
    W = np.diag((weight / scale) ** 2)
    expected = np.linalg.solve(A.T @ A + W, A.T @ b + W @ theta0)
    assert record["best_iteration"] > 0
    np.testing.assert_allclose(theta, expected, rtol=1e-6, atol=1e-6)
    with pytest.raises(ConfigError, match="tracker.anchor_scale"):
        closed_loop_lm(
            problem,
            problem,
            theta0,
            iterations=1,
            max_fail=1,
            metric="cost",
            anchor_weight=weight,
            fd_step=1e-7,
            damping_tau=1e-3,
            say=lambda line: None,
            anchor_scale=np.array([1.0, 0.0, 1.0, 1.0]),
        )


def test_a_stage_two_from_a_file_records_the_teacher_of_that_file_not_its_own_factor():
    from agvtrack.experiments.preview_tracker import PreviewTrainingResult, teacher_table

    net, gains = _stage_one_parameters()
    stiff = teacher_table(position_factor=100.0)
    settings = PreviewTrainingSettings(start_weights="start.json")  # position_factor 10
    result = PreviewTrainingResult(
        net, gains, settings, {"start_weights": "start.json", "provenance": {"teacher": stiff}}, {}
    )
    assert result.provenance("test")["teacher"] == stiff
    assert stiff["q_position"] == 10.0 * teacher_table(position_factor=10.0)["q_position"]
    unknown = PreviewTrainingResult(
        net, gains, settings, {"start_weights": "start.json", "provenance": {}}, {}
    )
    assert unknown.provenance("test")["teacher"] is None
    trained = PreviewTrainingResult(net, gains, PreviewTrainingSettings(), {"rounds": []}, {})
    assert trained.provenance("test")["teacher"] == teacher_table(position_factor=10.0)
