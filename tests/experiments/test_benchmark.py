"""The benchmark: same bits whatever the chunking, statistics as stats computes them, the CLI."""

from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from agvtrack.cli import app
from agvtrack.errors import ConfigError
from agvtrack.experiments.benchmark import (
    DEFAULT_CONTROLLERS,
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

    assert set(POSITION_SELECTED) <= set(BASELINES)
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
    entry = targets(result)["median_position_rmse_at_most_best_classical"]
    assert set(entry["classical_medians"]) == {"pure_pursuit", "lqr_pos", "kanayama"}
    assert entry["ratio_to_best"] == pytest.approx(0.0112 / 0.0109)
    assert entry["holds"] is False
    del runs["lqr_pos"]
    result = BenchmarkResult((sc,), {k: {} for k in runs}, {sc.name: runs}, {}, {})
    entry = targets(result)["median_position_rmse_at_most_best_classical"]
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
    entry = targets(result)["within_1.5x_of_nmpc_at_1_100_compute"]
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
