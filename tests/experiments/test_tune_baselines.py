"""Tuning the baselines on the training batch: budget, no worse than the defaults, the file."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from agvtrack.cli import app
from agvtrack.control import make_controller
from agvtrack.errors import ConfigError
from agvtrack.experiments.benchmark import build_controller
from agvtrack.experiments.suites import EVALUATION_SUITE, TRAINING_SUITE, simulate_runs
from agvtrack.experiments.tracker import closed_loop_residuals
from agvtrack.experiments.tune_baselines import (
    TUNABLE_BASELINES,
    BaselineTuningSettings,
    baseline_parameters,
    baseline_tables,
    load_baseline_gains,
    training_batch_cost,
    tune_baseline,
)
from agvtrack.vehicle import VehicleParams

TINY = BaselineTuningSettings(
    seeds=2, duration=1.0, popsize=4, generations=2, training_suite=TRAINING_SUITE[:2]
)
#: NMPC solves an NLP every 50 ms: half-second runs keep its test fast (10 solves per run).
TINY_NMPC = replace(TINY, seeds=1, duration=0.5, generations=1)


def test_tuning_respects_the_budget_and_is_no_worse_than_the_defaults():
    entry = tune_baseline("kanayama", TINY)
    assert entry["evaluations"] == TINY.budget == 12
    assert len(entry["history"]) == TINY.generations + 1
    assert entry["cost"] <= entry["default_cost"]
    # the reported cost is the cost of the reported gains, recomputed
    params = baseline_parameters("kanayama")
    gains = np.array([[entry["table"][p.path[0]] for p in params]])
    assert training_batch_cost("kanayama", params, gains, TINY)[0] == pytest.approx(
        entry["cost"], rel=1e-12
    )


@pytest.mark.slow
def test_nmpc_tuning_obeys_the_budget_and_returns_its_best_candidate():
    pytest.importorskip("casadi")
    scored = []
    entry = tune_baseline(
        "nmpc", TINY_NMPC, record=lambda values, costs: scored.append((values, costs))
    )
    values = np.concatenate([v for v, _ in scored])
    costs = np.concatenate([c for _, c in scored])
    # the search's populations, then the default's re-evaluation (not counted in the budget)
    assert entry["evaluations"] == TINY_NMPC.budget == 8 == len(costs) - 1
    params = baseline_parameters("nmpc")
    assert [p.label for p in params] == ["q_position", "q_heading", "q_speed", "terminal_weight"]
    best = int(np.argmin(costs[:-1]))
    assert entry["cost"] == costs[best] <= entry["default_cost"] == costs[-1] == costs[0]
    tuned = [entry["table"][p.path[0]] for p in params]
    np.testing.assert_allclose(tuned, values[best], rtol=1e-12)
    assert entry["history"] == [min(costs[:4]), min(costs[:8])]
    assert training_batch_cost("nmpc", params, np.array([tuned]), TINY_NMPC)[0] == entry["cost"]


def test_a_search_stopped_after_generation_g_is_the_search_with_g_generations():
    # so the record of an interrupted run is the whole search of a smaller budget
    longer, shorter = [], []
    tune_baseline("kanayama", TINY, record=lambda v, c: longer.append((v, c)))
    short = replace(TINY, generations=1)
    entry = tune_baseline("kanayama", short, record=lambda v, c: shorter.append((v, c)))
    for (v_long, c_long), (v_short, c_short) in zip(longer, shorter[:-1], strict=False):
        np.testing.assert_array_equal(v_long, v_short)
        np.testing.assert_array_equal(c_long, c_short)
    prefix = np.concatenate([c for _, c in longer[: short.generations + 1]])
    assert entry["cost"] == prefix.min() and entry["evaluations"] == prefix.size == short.budget


@pytest.mark.slow
def test_distributed_batch_cost_equals_in_process_bit_for_bit():
    distributed = pytest.importorskip("dask.distributed")
    params = baseline_parameters("lqr")
    candidates = np.array([[p.default for p in params], [p.high for p in params]])
    local = training_batch_cost("lqr", params, candidates, TINY)
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        remote = training_batch_cost("lqr", params, candidates, TINY, client=client)
    np.testing.assert_array_equal(remote, local)
    assert local[0] != local[1]


def test_batch_cost_is_the_stage2_cost_of_each_candidate_on_its_own():
    params = baseline_parameters("kanayama")
    candidates = np.array([[p.default for p in params], [2.0, 8.0, 4.0, 10.0]])
    together = training_batch_cost("kanayama", params, candidates, TINY)
    batch = TINY.batch()
    runs = sum(len(d) for _, d in batch)
    for row, cost in zip(candidates, together, strict=True):
        expected = 0.0
        for sc, draws in batch:
            table = {"name": "kanayama", "voltage_limit": 24.0}
            table |= {p.path[0]: float(v) for p, v in zip(params, row, strict=True)}
            result = simulate_runs(make_controller(table, VehicleParams()), sc, draws)
            r = closed_loop_residuals(result, 24.0, runs)
            expected += 0.5 * float(np.sum(r * r))
        assert cost == pytest.approx(expected, rel=1e-9)
    assert together[0] != together[1]


def test_settings_refuse_evaluation_scenarios_and_unknown_baselines():
    with pytest.raises(ConfigError, match="training_suite"):
        replace(TINY, training_suite=EVALUATION_SUITE[:1]).check()
    with pytest.raises(ConfigError, match="popsize"):
        replace(TINY, popsize=2).check()
    with pytest.raises(ConfigError, match="baseline"):
        baseline_parameters("warp")


def test_lqr_search_leaves_out_the_redundant_input_weight():
    names = [p.label for p in baseline_parameters("lqr")]
    assert "r_voltage" not in names and len(names) == 5


def test_shipped_gains_cover_every_baseline_with_provenance():
    gains = load_baseline_gains()
    prov = gains["provenance"]
    for key in ("command", "seed", "date", "settings", "cost"):
        assert prov[key] not in (None, "")
    assert prov["settings"]["budget"] == BaselineTuningSettings().budget
    tables = baseline_tables(gains)
    assert set(tables) == set(TUNABLE_BASELINES) | {"nmpc"}
    for name, entry in gains["baselines"].items():
        # NMPC was tuned in a run of its own, with its own provenance
        own = entry.get("provenance", prov)
        for key in ("command", "date", "settings", "cost"):
            assert own[key] not in (None, "")
        assert own["cost"] == prov["cost"]
        assert entry["evaluations"] == own["settings"]["budget"]
        assert entry["cost"] <= entry["default_cost"]
        assert len(entry["history"]) == own["settings"]["generations"] + 1
        build_controller(tables[name], 24.0, TRAINING_SUITE[0].build_reference())


def test_shipped_nmpc_weights_build_the_benchmark_controller():
    pytest.importorskip("casadi")
    entry = load_baseline_gains()["baselines"]["nmpc"]
    settings = entry["provenance"]["settings"]
    same = ("seed", "seeds", "duration", "voltage_limit", "popsize", "spread", "training_suite")
    expected = BaselineTuningSettings().to_dict()
    assert {k: settings[k] for k in same} == {k: expected[k] for k in same}  # batch and method
    controller = build_controller(
        baseline_tables()["nmpc"], 24.0, TRAINING_SUITE[0].build_reference()
    )
    for p in baseline_parameters("nmpc"):
        assert getattr(controller, p.path[0]) == entry["table"][p.path[0]]
        # inside the search box, up to the rounding of 10**log10(edge) (q_speed is on the edge)
        assert p.low * (1 - 1e-14) <= entry["table"][p.path[0]] <= p.high * (1 + 1e-14)
    assert controller.r_increment == controller.DEFAULTS["r_increment"]  # held, as LQR's


def test_path_aware_controllers_get_the_scenario_reference():
    ref = EVALUATION_SUITE[0].build_reference()
    pp = build_controller({"name": "pure_pursuit"}, 24.0, ref)
    assert pp.reference is ref
    assert build_controller({"name": "pure_pursuit"}, 24.0).reference is None


def test_cli_tune_baselines_rejects_a_non_baseline_in_one_line(tmp_path):
    result = CliRunner().invoke(
        app,
        ["benchmark", "--tune-baselines", "--out", str(tmp_path / "g"), "--controllers", "nn"],
    )
    assert result.exit_code == 2
    assert "--controllers" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "g").exists()


def test_cli_untuned_and_a_gains_file_are_exclusive(tmp_path):
    gains = tmp_path / "g.json"
    gains.write_text("{}")
    result = CliRunner().invoke(
        app,
        ["benchmark", "--out", str(tmp_path / "b"), "--untuned", "--baseline-gains", str(gains)],
    )
    assert result.exit_code == 2 and "--untuned" in result.output


@settings(max_examples=40, deadline=None)
@given(
    field=st.sampled_from(["seeds", "popsize", "generations", "duration", "spread"]),
    value=st.one_of(
        st.integers(-5, 3), st.floats(allow_nan=True), st.booleans(), st.none(), st.text()
    ),
)
def test_bad_tuning_settings_are_named(field, value):
    candidate = replace(TINY, **{field: value})
    try:
        candidate.check()
    except ConfigError as exc:
        assert f"tune_baselines.{field}" in str(exc)
    else:  # only values the field allows get through
        if field in ("seeds", "popsize", "generations"):
            assert isinstance(value, int) and not isinstance(value, bool)
            assert value >= {"seeds": 1, "popsize": 4, "generations": 0}[field]
        else:
            assert isinstance(value, int | float) and not isinstance(value, bool)
            assert value > (1 if field == "spread" else 0) and np.isfinite(value)


@pytest.mark.slow
def test_cli_tunes_nmpc_on_a_scheduler_when_asked(tmp_path, monkeypatch):
    pytest.importorskip("dask.distributed")
    from agvtrack.experiments import tune_baselines as module

    calls = []

    def fake_tune(names, settings, *, command, log, client=None):
        calls.append((list(names), client))
        # the client reaches a real worker: tasks run there
        assert client.submit(lambda x: 2 * x, 21).result() == 42
        return {"baselines": {}, "provenance": {"command": command}}

    monkeypatch.setattr(module, "tune_baselines", fake_tune)
    out = tmp_path / "g"
    result = CliRunner().invoke(
        app,
        [
            "benchmark",
            "--tune-baselines",
            "--controllers",
            "nmpc,lqr",
            "--scheduler",
            "local-cluster:1",
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    assert [names for names, _ in calls] == [["nmpc", "lqr"]]
    assert (out / "baseline_gains.json").is_file()


# --------------------------------------------------------------------------------------------
# the tracker's teacher selection given to the baselines
# --------------------------------------------------------------------------------------------
def _scores(median, mean=0.02, tv=100.0, diverged=0):
    return {
        "median_position_rmse": median,
        "mean_position_rmse": mean,
        "max_position_rmse": 0.05,
        "mean_voltage_tv_per_s": tv,
        "diverged": diverged,
    }


def test_position_candidates_scale_position_then_heading_gains_as_the_teacher_search():
    from agvtrack.experiments.tune_baselines import position_candidates

    tuned = baseline_tables()["lqr"]
    candidates = position_candidates(tuned)
    assert list(candidates) == [
        "tuned",
        *(f"position x{f}" for f in (3, 10, 30, 100)),
        *(f"position+heading x{f}" for f in (3, 10, 30, 100)),
    ]
    assert candidates["tuned"]["table"] == tuned
    for label, entry in candidates.items():
        f = entry["factor"]
        t = entry["table"]
        assert t["q_along"] == pytest.approx(f * tuned["q_along"], rel=1e-15)
        assert t["q_cross"] == pytest.approx(f * tuned["q_cross"], rel=1e-15)
        heading = f if label.startswith("position+heading") else 1.0
        assert t["q_heading"] == pytest.approx(heading * tuned["q_heading"], rel=1e-15)
        assert (t["q_speed"], t["q_yaw_rate"]) == (tuned["q_speed"], tuned["q_yaw_rate"])
        assert entry["clipped"] == {}
    # position x 30 is the shipped tracker's teacher, bit for bit
    from agvtrack.experiments.tracker import scale_teacher_gains

    teacher = scale_teacher_gains(tuned, {"q_along": 30, "q_cross": 30})
    assert candidates["position x30"]["table"] == teacher


def test_pure_pursuit_candidates_shorten_the_lookahead_and_clip_to_tunable():
    from agvtrack.control.pure_pursuit import PurePursuitController
    from agvtrack.experiments.tune_baselines import position_candidates

    table = {"name": "pure_pursuit", "lookahead": 1.2, "k_along": 0.25, "k_yaw_rate": 2.0}
    table |= {"kp_speed": 5.0, "ki_speed": 6.25}
    candidates = position_candidates(table, factors=(3.0, 30.0))
    low_l = PurePursuitController.TUNABLE["lookahead"][0]
    high_k = PurePursuitController.TUNABLE["k_along"][1]
    high_w = PurePursuitController.TUNABLE["k_yaw_rate"][1]
    x3 = candidates["position x3"]
    assert x3["table"]["lookahead"] == pytest.approx(0.4) and x3["table"]["k_along"] == 0.75
    assert x3["table"]["k_yaw_rate"] == 2.0 and x3["clipped"] == {}
    x30 = candidates["position+heading x30"]
    assert x30["table"]["lookahead"] == low_l == 0.1  # 1.2 / 30 = 0.04 is below the bound
    assert x30["table"]["k_along"] == 7.5 <= high_k and x30["table"]["k_yaw_rate"] == high_w
    assert x30["clipped"] == {
        "lookahead": [pytest.approx(0.04), low_l],
        "k_yaw_rate": [60.0, high_w],
    }
    assert (x30["table"]["kp_speed"], x30["table"]["ki_speed"]) == (5.0, 6.25)
    with pytest.raises(ConfigError, match="select_position_gains.baseline"):
        position_candidates({"name": "pid"})
    with pytest.raises(ConfigError, match="factors"):
        position_candidates(table, factors=(0.0,))


def test_choice_is_the_median_argmin_ties_to_the_mean_and_diverged_runs_disqualify():
    from agvtrack.experiments.tune_baselines import choose_position_candidate

    scores = {
        "tuned": _scores(0.0120, 0.0130),
        "a": _scores(0.0100, 0.0118),
        "b": _scores(0.0101, 0.0116),  # within 1 % of a's median, smaller mean
        "c": _scores(0.0099, 0.0110, diverged=1),  # best numbers, but a run diverged
    }
    assert choose_position_candidate(scores, tie=0.0) == "a"
    assert choose_position_candidate(scores) == "b"
    assert choose_position_candidate(scores, tie=0.5) == "b"
    scores["b"] = _scores(0.0102, 0.0116)  # 2 % above: no longer tied
    assert choose_position_candidate(scores) == "a"
    # equal medians and means: the smaller voltage variation
    tv = {"x": _scores(0.01, 0.02, tv=200.0), "y": _scores(0.01, 0.02, tv=150.0)}
    assert choose_position_candidate(tv, tie=0.0) == "y"
    with pytest.raises(ConfigError, match="diverged"):
        choose_position_candidate({"c": _scores(0.01, diverged=2)})


@pytest.mark.slow
def test_selection_races_candidates_on_the_given_suite_and_takes_the_argmin():
    from agvtrack.experiments.suites import HOLDOUT_SUITE
    from agvtrack.experiments.tracker import holdout_scores
    from agvtrack.experiments.tune_baselines import select_position_gains

    tiny = (replace(HOLDOUT_SUITE[0], seeds=2, duration=2.0),)
    out = select_position_gains(["pure_pursuit"], suite=tiny, factors=(3.0, 30.0), tie=0.0)
    entry = out["baselines"]["pure_pursuit"]
    scores = {k: c["scores"] for k, c in entry["candidates"].items()}
    best = min(scores, key=lambda k: scores[k]["median_position_rmse"])
    assert entry["chosen"] == best and entry["table"] == entry["candidates"][best]["table"]
    # the tuned gains clip at x3 already (lookahead 0.19 m / 3 < 0.1 m), so x30 equals it
    # except for k_along; the clipped duplicates are simulated once and scored alike
    assert entry["simulated"] == len({str(c["table"]) for c in entry["candidates"].values()})
    for c in entry["candidates"].values():
        if c["same_as"] is not None:
            assert c["table"] == entry["candidates"][c["same_as"]]["table"]
            assert c["scores"] == entry["candidates"][c["same_as"]]["scores"]
    # the scores are holdout_scores' on that suite, recomputed independently
    again = holdout_scores({"chosen": entry["table"]}, tiny)["chosen"]
    assert again == scores[best]
    assert out["provenance"]["suite"] == [tiny[0].name] and out["provenance"]["runs"] == 2


def test_shipped_position_gains_reproduce_the_tracker_teacher_for_lqr():
    from agvtrack.control.pure_pursuit import PurePursuitController
    from agvtrack.experiments.benchmark import POSITION_SELECTED
    from agvtrack.experiments.tune_baselines import (
        load_position_gains,
        position_candidates,
        position_selected_tables,
    )
    from agvtrack.io import read_json

    gains = load_position_gains()
    assert gains["provenance"]["command"].startswith("agvtrack benchmark --select-position-gains")
    assert {"date", "machine", "suite"} <= set(gains["provenance"])
    tables = position_selected_tables(gains)
    assert set(tables) == set(POSITION_SELECTED)
    tuned = baseline_tables()
    for label, name in POSITION_SELECTED.items():
        entry = gains["baselines"][name]
        assert tables[label]["name"] == name
        assert len(entry["candidates"]) == 9
        # the chosen table is one of the candidates built on the shipped tuned gains
        assert tables[label] == position_candidates(tuned[name])[entry["chosen"]]["table"]
        assert all(c["scores"]["diverged"] == 0 for c in [entry["candidates"][entry["chosen"]]])
    assert gains["baselines"]["lqr"]["chosen"] == "position x30"
    from importlib import resources

    with resources.as_file(resources.files("agvtrack.data") / "nn_tracker.json") as p:
        teacher = read_json(p, kind="nn_tracker_weights")["provenance"]["settings"]["teacher"]
    assert tables["lqr_pos"] == teacher
    lookahead = tables["pure_pursuit_pos"]["lookahead"]
    assert PurePursuitController.TUNABLE["lookahead"][0] <= lookahead


def test_position_selected_pure_pursuit_is_path_aware_by_its_name():
    ref = EVALUATION_SUITE[0].build_reference()
    from agvtrack.experiments.tune_baselines import position_selected_tables

    table = position_selected_tables()["pure_pursuit_pos"]
    assert build_controller(table, 24.0, ref).reference is ref


@pytest.mark.parametrize(
    "args, named",
    [
        (["--select-position-gains", "--controllers", "pid"], "--controllers"),
        (["--select-position-gains", "--controllers", "nn_tracker"], "--controllers"),
        (["--select-position-gains", "--tune-baselines"], "--select-position-gains"),
        (["--select-position-gains", "--baseline-gains", "missing.json"], "--baseline-gains"),
        (["--controllers", "lqr_pos,pid", "--untuned"], "--untuned"),
        (["--controllers", "lqr_poss"], "--controllers"),
        (["--position-gains", "missing.json"], "--position-gains"),
    ],
)
def test_cli_bad_selection_options_fail_in_one_line_before_work(tmp_path, args, named):
    out = tmp_path / "o"
    result = CliRunner().invoke(app, ["benchmark", "--out", str(out), *args])
    assert result.exit_code == 2, result.output
    assert named in result.output and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) <= 3
    assert not out.exists()


def test_cli_select_position_gains_writes_the_file_with_provenance(tmp_path, monkeypatch):
    from agvtrack.experiments import tune_baselines as module
    from agvtrack.io import read_json

    calls = []
    real = module.select_position_gains

    def tiny(names, gains, **kwargs):
        calls.append(list(names))
        suite = (replace(module.TRAINING_SUITE[0], seeds=1, duration=0.5),)
        return real(names, gains, suite=suite, factors=(3.0,), **kwargs)

    monkeypatch.setattr(module, "select_position_gains", tiny)
    out = tmp_path / "p"
    args = ["benchmark", "--select-position-gains", "--controllers", "kanayama", "--out", str(out)]
    monkeypatch.setattr("sys.argv", ["agvtrack", *args])
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert calls == [["kanayama"]]
    written = read_json(out / "position_gains.json", kind=module.POSITION_GAINS_KIND)
    prov = written["provenance"]
    assert "--select-position-gains" in prov["command"] and prov["machine"] and prov["date"]
    assert set(written["baselines"]["kanayama"]["candidates"]) == {
        "tuned",
        "position x3",
        "position+heading x3",
    }
