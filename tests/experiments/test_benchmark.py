"""The benchmark: same bits whatever the chunking, statistics as stats computes them, the CLI."""

from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from agvtrack.cli import app
from agvtrack.errors import ConfigError
from agvtrack.experiments.benchmark import (
    DEFAULT_CONTROLLERS,
    METRIC_LABELS,
    METRICS,
    REPRODUCIBLE,
    leaderboard,
    leaderboard_markdown,
    run_benchmark,
)
from agvtrack.experiments.suites import EVALUATION_SUITE
from agvtrack.stats import mean_ci, paired_win_rate

TINY = (
    replace(EVALUATION_SUITE[0], duration=1.5, seeds=10),
    replace(EVALUATION_SUITE[3], duration=1.5, seeds=10),
)
CONTROLLERS = {
    "pid": {"name": "pid"},
    "fopid": {"name": "fopid"},
    "kanayama": {"name": "kanayama"},
    "nn_tracker": {"name": "nn_tracker"},
}


@pytest.fixture(scope="module")
def whole():
    return run_benchmark(CONTROLLERS, TINY)


@pytest.mark.slow
def test_chunked_and_whole_runs_give_the_same_bits(whole):
    chunked = run_benchmark(CONTROLLERS, TINY, chunk_size=5)
    for scenario in TINY:
        for label in CONTROLLERS:
            for metric in REPRODUCIBLE:
                np.testing.assert_array_equal(
                    chunked.metrics[scenario.name][label][metric],
                    whole.metrics[scenario.name][label][metric],
                    err_msg=f"{scenario.name}/{label}/{metric}",
                )
            np.testing.assert_array_equal(
                chunked.series[scenario.name][label]["xy"], whole.series[scenario.name][label]["xy"]
            )


def test_leaderboard_holds_the_statistics_of_the_runs(whole):
    board = leaderboard(whole)
    name = TINY[1].name
    runs = whole.metrics[name]["kanayama"]["position_rmse"]
    assert runs.shape == (10,)
    assert board["scenarios"][name]["metrics"]["kanayama"]["position_rmse"] == mean_ci(runs)
    ours = whole.metrics[name]["nn_tracker"]["position_rmse"]
    comparison = board["comparisons"]["fopid"]["per_scenario"][name]
    fopid = whole.metrics[name]["fopid"]["position_rmse"]
    assert comparison["win_rate"] == paired_win_rate(ours, fopid)
    assert comparison["mean_ratio"] == pytest.approx(np.mean(ours) / np.mean(fopid))
    assert board["targets"]["never_diverges"]["diverged_runs"] == int(
        sum(whole.metrics[s.name]["nn_tracker"]["diverged"].sum() for s in TINY)
    )
    text = leaderboard_markdown(board)
    assert f"## {name}" in text and "Paired comparisons" in text


def test_metrics_follow_their_definitions(whole):
    name = TINY[0].name
    m = whole.metrics[name]["fopid"]
    assert np.all((0 <= m["saturated_share"]) & (m["saturated_share"] <= 1))
    assert np.all(m["position_final"] <= 2.0)
    assert set(np.unique(m["diverged"])) <= {0.0, 1.0}
    assert np.all(m["compute_us"] > 0)


def test_controllers_with_a_kernel_race_compiled_and_the_others_stepped(whole):
    from agvtrack.experiments.benchmark import build_controller
    from agvtrack.experiments.suites import draw_run, simulate_runs
    from agvtrack.sim import simulate

    scenario = TINY[1]
    draws = [draw_run(scenario, i) for i in range(5)]
    for label, table in CONTROLLERS.items():
        controller = build_controller(table, 24.0, scenario.build_reference())
        compiled = simulate_runs(controller, scenario, draws, voltage_limit=24.0)
        assert compiled.info["kernel"] == "compiled", label
        raced = whole.metrics[scenario.name][label]["position_rmse"][:5]
        np.testing.assert_array_equal(raced, compiled.metrics()["position_rmse"], label)
        # the NumPy loop, which the benchmark ran before, agrees to round-off
        stepped = simulate(**_numpy_arguments(controller, scenario, draws))
        np.testing.assert_allclose(raced, stepped.metrics()["position_rmse"], rtol=1e-9)


def test_a_controller_without_a_kernel_is_timed_step_by_step(monkeypatch):
    from agvtrack.experiments import benchmark

    table = {"pure_pursuit": {"name": "pure_pursuit"}}  # on the scenario's own path
    compiled = run_benchmark(table, TINY[:1]).metrics[TINY[0].name]["pure_pursuit"]
    monkeypatch.setattr(benchmark, "_runs_compiled", lambda *args: False)
    stepped = run_benchmark(table, TINY[:1]).metrics[TINY[0].name]["pure_pursuit"]
    for metric in ("position_rmse", "voltage_tv_per_s", "control_energy"):
        np.testing.assert_allclose(compiled[metric], stepped[metric], rtol=1e-9, err_msg=metric)
    assert np.all(compiled["compute_us"] > 0) and np.all(stepped["compute_us"] > 0)


def _numpy_arguments(controller, scenario, draws) -> dict:
    """simulate_runs's arguments for ``draws``, on the NumPy loop."""
    from agvtrack.experiments.suites import noise_array, run_params
    from agvtrack.vehicle import Vehicle, VehicleParams

    vehicle = Vehicle(run_params(VehicleParams(), draws))
    samples = round(scenario.duration / controller.sample_time) + 1
    return {
        "vehicle": vehicle,
        "controller": controller,
        "reference": scenario.build_reference(),
        "duration": scenario.duration,
        "batch_size": len(draws),
        "pose_offset": np.array([d.pose_offset for d in draws]),
        "voltage_limit": 24.0,
        "measurement_noise_series": noise_array(draws, samples, vehicle.n_states),
        "on_divergence": "flag",
        "kernel": "numpy",
    }


def test_default_controllers_include_the_race():
    race = {"pid", "fopid", "kanayama", "lqr", "pure_pursuit", "nmpc", "nn", "nn_tracker"}
    race |= {"kanayama_pos", "lqr_pos", "pure_pursuit_pos"}
    assert race <= set(DEFAULT_CONTROLLERS)


def test_best_classical_target_counts_the_position_selected_baselines():
    from agvtrack.experiments.benchmark import (
        BASELINES,
        POSITION_SELECTED,
        BenchmarkResult,
        targets,
    )

    classical = {label for label, name in POSITION_SELECTED.items() if name != "nmpc"}
    assert classical <= set(BASELINES) and "nmpc_pos" not in BASELINES  # NMPC is not classical
    sc = replace(EVALUATION_SUITE[0], seeds=3)
    medians = {"nn_tracker": 0.0112, "pure_pursuit": 0.0113, "lqr_pos": 0.0109, "kanayama": 0.0117}
    runs = {
        label: {
            "position_rmse": np.array([0.5, 1.0, 1.5]) * m,
            "diverged": np.zeros(3),
        }
        for label, m in medians.items()
    }
    result = BenchmarkResult((sc,), {k: {} for k in runs}, {sc.name: runs}, {}, {})
    entry = targets(result, "nn_tracker")["median_position_rmse_at_most_best_classical"]
    assert set(entry["classical_medians"]) == {"pure_pursuit", "lqr_pos", "kanayama"}
    assert entry["ratio_to_best"] == pytest.approx(0.0112 / 0.0109)
    assert entry["holds"] is False
    del runs["lqr_pos"]
    result = BenchmarkResult((sc,), {k: {} for k in runs}, {sc.name: runs}, {}, {})
    entry = targets(result, "nn_tracker")["median_position_rmse_at_most_best_classical"]
    assert entry["ratio_to_best"] == pytest.approx(0.0112 / 0.0113) and entry["holds"] is True


def test_nmpc_target_compares_compute_per_step_and_per_second():
    from agvtrack.experiments.benchmark import BenchmarkResult, targets

    sc = replace(EVALUATION_SUITE[0], seeds=2)
    runs = {
        "nn_tracker": {"position_rmse": np.array([0.03, 0.05]), "compute_us": np.array([50.0, 50])},
        "nmpc": {"position_rmse": np.array([0.02, 0.02]), "compute_us": np.array([4000.0, 4000])},
    }
    for m in runs.values():
        m["diverged"] = np.zeros(2)
    result = BenchmarkResult(
        (sc,),
        {"nn_tracker": {}, "nmpc": {}},
        {sc.name: runs},
        {},
        {"sample_times": {"nn_tracker": 0.01, "nmpc": 0.05}},
    )
    entry = targets(result, "nn_tracker")["within_1.5x_of_nmpc_at_1_100_compute"]
    assert entry["median_ratio"] == pytest.approx(0.04 / 0.02)
    assert entry["compute_ratio"] == pytest.approx(50 / 4000)
    assert entry["compute_ratio_per_second"] == pytest.approx(50 / 4000 * 5)
    assert entry["holds"] is False


def test_bad_inputs_fail_before_the_work():
    with pytest.raises(ConfigError, match="controllers.x"):
        run_benchmark({"x": {"name": "nope"}}, TINY)
    for bad in (0, 3):
        with pytest.raises(ConfigError, match="chunk_size"):
            run_benchmark(CONTROLLERS, TINY, chunk_size=bad)
    with pytest.raises(ConfigError, match="suite"):
        run_benchmark(CONTROLLERS, TINY + TINY[:1])


def test_cli_rejects_an_unknown_controller_in_one_line(tmp_path):
    result = CliRunner().invoke(
        app, ["benchmark", "--out", str(tmp_path / "b"), "--controllers", "fopid,warp"]
    )
    assert result.exit_code == 2
    assert "--controllers" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "b").exists()


@pytest.mark.slow
def test_cli_writes_the_leaderboard_and_report_of_the_library_run(tmp_path):
    import json

    out = tmp_path / "bench"
    result = CliRunner().invoke(
        app,
        [
            "benchmark",
            "--out",
            str(out),
            "--controllers",
            "kanayama,nn_tracker",
            "--seeds",
            "5",
            "--duration",
            "1",
        ],
    )
    assert result.exit_code == 0, result.output
    for name in ("leaderboard.json", "leaderboard.md", "report.html", "paths.png"):
        assert (out / name).is_file()
    board = json.loads((out / "leaderboard.json").read_text())
    suite = tuple(
        replace(s, duration=1.0, seeds=5 if s.stochastic else s.seeds) for s in EVALUATION_SUITE
    )
    again = run_benchmark(
        {"kanayama": {"name": "kanayama"}, "nn_tracker": {"name": "nn_tracker"}}, suite[:1]
    )
    expected = mean_ci(again.metrics[suite[0].name]["nn_tracker"]["position_rmse"])
    assert board["scenarios"][suite[0].name]["metrics"]["nn_tracker"]["position_rmse"] == expected


@pytest.mark.slow
def test_cli_races_the_position_selected_rows_with_their_shipped_tables(tmp_path):
    import json

    from agvtrack.experiments.tune_baselines import position_selected_tables

    out = tmp_path / "bench"
    args = ["benchmark", "--out", str(out), "--controllers", "pure_pursuit_pos,nn_tracker"]
    result = CliRunner().invoke(app, [*args, "--seeds", "5", "--duration", "1"])
    assert result.exit_code == 0, result.output
    board = json.loads((out / "leaderboard.json").read_text())
    shipped = position_selected_tables()["pure_pursuit_pos"]
    assert board["controllers"]["pure_pursuit_pos"] == shipped
    assert set(board["comparisons"]) == {"pure_pursuit_pos"}
    targets = board["targets"]["median_position_rmse_at_most_best_classical"]
    assert set(targets["classical_medians"]) == {"pure_pursuit_pos"}
    assert "pure_pursuit_pos" in (out / "leaderboard.md").read_text()
    # raced as the library races that table: path-aware by its name, given the reference
    suite = tuple(
        replace(s, duration=1.0, seeds=5 if s.stochastic else s.seeds) for s in EVALUATION_SUITE
    )
    again = run_benchmark({"pure_pursuit_pos": shipped}, suite[:1])
    expected = mean_ci(again.metrics[suite[0].name]["pure_pursuit_pos"]["position_rmse"])
    scenario = board["scenarios"][suite[0].name]["metrics"]["pure_pursuit_pos"]
    assert scenario["position_rmse"] == expected


def test_new_metrics_follow_their_definitions(whole):
    from agvtrack.experiments.benchmark import UNITS, late_window_start

    assert late_window_start(40.0) == 10.0 and late_window_start(1.5) == 0.75
    for scenario in TINY:
        for label in CONTROLLERS:
            m = whole.metrics[scenario.name][label]
            assert np.all(m["max_position_error"] >= m["position_rmse"])
            assert np.all(m["max_position_error"] >= m["position_final"])
            assert np.all(m["late_position_rmse"] <= m["max_position_error"])
            assert np.all((0 <= m["recovery_time"]) & (m["recovery_time"] <= scenario.duration))
            # compute per second of control: per step times the controller's own steps per second
            rate = 1.0 / whole.info["sample_times"][label]
            np.testing.assert_allclose(m["compute_per_second_us"], m["compute_us"] * rate)
    for metric in ("late_position_rmse", "max_position_error", "recovery_time"):
        assert metric in UNITS


def test_new_metrics_get_the_statistics_of_the_old_ones(whole):
    from agvtrack.experiments.benchmark import PAIRED_METRICS
    from agvtrack.stats import wilcoxon_signed_rank

    board = leaderboard(whole)
    name = TINY[0].name
    late = whole.metrics[name]["kanayama"]["late_position_rmse"]
    row = board["scenarios"][name]["metrics"]["kanayama"]
    assert row["late_position_rmse"] == mean_ci(late)
    assert row["recovery_time"] == mean_ci(whole.metrics[name]["kanayama"]["recovery_time"])
    assert board["scenarios"][name]["late_window_start"] == 0.75
    for metric in PAIRED_METRICS:
        comparison = board["metric_comparisons"][metric]["fopid"]
        ours = np.concatenate([whole.metrics[s.name]["nn_tracker"][metric] for s in TINY])
        fopid = np.concatenate([whole.metrics[s.name]["fopid"][metric] for s in TINY])
        assert comparison["pooled"]["win_rate"] == paired_win_rate(ours, fopid)
        assert comparison["pooled"]["wilcoxon"] == wilcoxon_signed_rank(ours, fopid)
    # the position-RMSE comparisons keep their shape and numbers
    assert board["comparisons"]["fopid"] == board["comparisons"]["fopid"] | {
        "metric": "position_rmse"
    }
    text = leaderboard_markdown(board)
    assert "late-window position RMSE [m]" in text and "Pareto front" in text
    # column headers in words: no metric's identifier stands in a table's header row
    headers = [line for line in text.splitlines() if line.startswith("| controller |")]
    headers += [line for line in text.splitlines() if line.startswith("| against |")]
    raw = [m for m in METRICS if METRIC_LABELS[m] != m]  # 'diverged' is its own word
    assert headers and not any(m in line for m in raw for line in headers)
    assert "Targets of the learned tracker (nn_tracker)" in text


def test_the_leaderboard_marks_the_pareto_front_per_scenario_and_pooled(whole):
    from agvtrack.experiments.benchmark import PARETO_OBJECTIVES, pareto_front, pooled_objectives

    board = leaderboard(whole)
    for scenario in TINY:
        means = {
            label: [np.mean(whole.metrics[scenario.name][label][m]) for m in PARETO_OBJECTIVES]
            for label in CONTROLLERS
        }
        assert board["scenarios"][scenario.name]["pareto_front"] == pareto_front(means)
    pooled = {label: list(pooled_objectives(whole, label).values()) for label in CONTROLLERS}
    assert board["pareto_front"]["pooled"] == pareto_front(pooled)
    position = np.concatenate([whole.metrics[s.name]["pid"]["position_rmse"] for s in TINY])
    assert pooled_objectives(whole, "pid")["position_rmse"] == np.median(position)


def test_pareto_front_keeps_the_non_dominated_points():
    from agvtrack.experiments.benchmark import pareto_front

    # c is dominated by b (worse on the second objective, equal on the first)
    points = {"a": [1.0, 5.0, 1.0], "b": [2.0, 2.0, 1.0], "c": [2.0, 3.0, 1.0]}
    assert pareto_front(points) == ["a", "b"]
    # equal points do not dominate one another; a point better everywhere dominates both
    assert pareto_front({"x": [1.0, 1.0], "y": [1.0, 1.0]}) == ["x", "y"]
    assert pareto_front({"x": [1.0, 1.0], "y": [1.0, 1.0], "z": [0.5, 0.5]}) == ["z"]
    assert pareto_front({"only": [3.0, 4.0, 5.0]}) == ["only"]
    # one objective: the front is the minimum (with its ties)
    assert pareto_front({"p": [2.0], "q": [1.0], "r": [1.0]}) == ["q", "r"]
    for bad in ({}, {"a": [1.0], "b": [1.0, 2.0]}, {"a": [np.nan, 1.0]}, {"a": []}):
        with pytest.raises(ConfigError, match="points"):
            pareto_front(bad)


def _constructed_result(means: dict[str, dict[str, dict[str, float]]], sample_times=None):
    """A BenchmarkResult of two seeds per scenario, both at the given value of every metric."""
    from agvtrack.experiments.benchmark import METRICS, BenchmarkResult

    scenarios = []
    for k, name in enumerate(means):
        scenarios.append(replace(EVALUATION_SUITE[k % len(EVALUATION_SUITE)], name=name, seeds=2))
    labels = list(next(iter(means.values())))
    metrics = {
        name: {
            label: {m: np.full(2, float(values.get(m, 1.0))) for m in METRICS}
            for label, values in per.items()
        }
        for name, per in means.items()
    }
    for per in metrics.values():
        for runs in per.values():
            runs["diverged"] = np.zeros(2)
    info = {"sample_times": sample_times or {}}
    return BenchmarkResult(tuple(scenarios), {label: {} for label in labels}, metrics, {}, info)


def _by_key(rows):
    return {row["key"]: row for row in rows}


def test_tracker_targets_measure_every_target_of_the_learned_tracker():
    from agvtrack.experiments.benchmark import TRACKER_TARGETS, tracker_targets

    def row(rmse, late, tv=100.0, compute=5000.0):
        return {
            "position_rmse": rmse,
            "late_position_rmse": late,
            "voltage_tv_per_s": tv,
            "compute_per_second_us": compute,
        }

    means = {
        # ratio to the best classical (lqr_pos, 0.010): 0.8; late window below it
        "circle_reversed": {
            "mine": row(0.008, 0.001, tv=90.0),
            "lqr": row(0.012, 0.003, tv=80.0),
            "lqr_pos": row(0.010, 0.002, tv=120.0),
            "nmpc": row(0.004, 0.001, compute=100_000.0),
        },
        # ratio 0.9, late window above the best classical's
        "spline_a": {
            "mine": row(0.009, 0.004, tv=90.0),
            "lqr": row(0.010, 0.003, tv=80.0),
            "lqr_pos": row(0.011, 0.003, tv=120.0),
            "nmpc": row(0.006, 0.001, compute=100_000.0),
        },
        # reverse: 3x NMPC (the best baseline there), ratio to the classical 0.5
        "circle_reverse": {
            "mine": row(0.006, 0.001, tv=90.0),
            "lqr": row(0.012, 0.003, tv=80.0),
            "lqr_pos": row(0.014, 0.003, tv=120.0),
            "nmpc": row(0.002, 0.001, compute=100_000.0),
        },
    }
    result = _constructed_result(means)
    # a run lost by the tracker where the LQR held, one where every classical lost too
    result.metrics["spline_a"]["mine"]["diverged"] = np.array([1.0, 1.0])
    result.metrics["spline_a"]["lqr_pos"]["diverged"] = np.array([0.0, 1.0])
    result.metrics["spline_a"]["lqr"]["diverged"] = np.array([1.0, 1.0])
    rows = tracker_targets(result, tracker="mine")
    assert [r["key"] for r in rows] == [key for key, *_ in TRACKER_TARGETS]
    got = _by_key(rows)
    lost = got["never_lost_where_classical_holds"]
    assert lost["measured"] == 1 and lost["holds"] is False
    assert lost["details"]["runs_per_scenario"] == {
        "circle_reversed": 0,
        "spline_a": 1,
        "circle_reverse": 0,
    }
    ratio = got["median_ratio_to_best_classical"]
    assert ratio["measured"] == pytest.approx(0.8)  # median of 0.8, 0.9, 0.5
    assert ratio["holds"] is True
    late = got["late_window_at_or_below_best_classical"]
    assert late["measured"] == pytest.approx(2 / 3) and late["holds"] is False
    # circle_reversed is the circle driven forwards the other way round, not a reverse scenario
    reverse = got["reverse_within_1.5x_best_baseline"]
    assert set(reverse["details"]["ratio_per_scenario"]) == {"circle_reverse"}
    assert reverse["measured"] == pytest.approx(3.0) and reverse["holds"] is False
    assert reverse["details"]["best_baseline"] == {"circle_reverse": "nmpc"}
    nmpc = got["median_within_1.1x_nmpc"]
    assert nmpc["measured"] == pytest.approx(0.008 / 0.004) and nmpc["holds"] is False
    compute = got["compute_per_second_at_most_1_100_nmpc"]
    assert compute["measured"] == pytest.approx(0.05) and compute["holds"] is False
    # the smoothest LQR counts: 90 V/s against lqr's 80 V/s
    tv = got["median_voltage_tv_at_most_lqr"]
    assert tv["measured"] == pytest.approx(90.0 / 80.0) and tv["holds"] is False
    assert tv["details"]["lqr_medians"] == {"lqr": 80.0, "lqr_pos": 120.0}


def test_a_reverse_scenario_is_told_by_its_reference_or_a_word_of_its_name():
    from agvtrack.experiments.benchmark import is_reverse_scenario

    circle = EVALUATION_SUITE[0]
    assert circle.name == "circle_reversed" and not is_reverse_scenario(circle)
    assert is_reverse_scenario(replace(circle, name="circle_reverse"))
    assert is_reverse_scenario(replace(circle, name="reverse_spline"))
    backwards = replace(circle, name="backwards", reference={**circle.reference, "reverse": True})
    assert is_reverse_scenario(backwards)
    assert not is_reverse_scenario(replace(circle, reference={**circle.reference, "reverse": 0}))


def test_tracker_targets_hold_at_their_thresholds_and_say_what_was_not_measured():
    from agvtrack.experiments.benchmark import tracker_targets

    means = {
        "a": {"nn_preview": {"position_rmse": 0.85}, "kanayama": {"position_rmse": 1.0}},
        "b": {"nn_preview": {"position_rmse": 0.85}, "kanayama": {"position_rmse": 1.0}},
    }
    got = _by_key(tracker_targets(_constructed_result(means)))  # HEADLINE: nn_preview
    assert got["median_ratio_to_best_classical"]["measured"] == pytest.approx(0.85)
    assert got["median_ratio_to_best_classical"]["holds"] is True
    assert got["late_window_at_or_below_best_classical"]["measured"] == 1.0
    assert got["never_lost_where_classical_holds"]["holds"] is True
    for key in (
        "reverse_within_1.5x_best_baseline",
        "median_within_1.1x_nmpc",
        "compute_per_second_at_most_1_100_nmpc",
        "median_voltage_tv_at_most_lqr",
    ):
        assert got[key]["measured"] is None and got[key]["holds"] is None, key
    # the tracker's label is a parameter; a baseline is not compared with itself
    renamed = {
        name: {"learned": per["nn_preview"], "kanayama": per["kanayama"]}
        for name, per in means.items()
    }
    got = _by_key(tracker_targets(_constructed_result(renamed), tracker="learned"))
    assert got["median_ratio_to_best_classical"]["measured"] == pytest.approx(0.85)
    got = _by_key(tracker_targets(_constructed_result(means), tracker="kanayama"))
    assert got["median_ratio_to_best_classical"]["holds"] is None
    assert tracker_targets(_constructed_result(means), tracker="absent") == []
