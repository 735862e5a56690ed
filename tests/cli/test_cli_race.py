"""``agvtrack race``: help, bad options, and the schema of race.json from a tiny race."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from agvtrack.cli import _choices
from agvtrack.experiments import race
from agvtrack.io import read_json


@pytest.fixture(autouse=True, scope="module")
def _race_extras() -> None:
    """Every test here needs cma and torch (the race's extras): skipped without them, imported
    when the first test runs rather than when the suite is collected."""
    pytest.importorskip("cma")
    pytest.importorskip("torch")


def _agvtrack(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "agvtrack", *args], capture_output=True, text=True, timeout=1800
    )


def test_choices_equal_the_race_module() -> None:
    assert _choices.RACE_OPTIMIZERS == race.OPTIMIZERS
    assert _choices.RACE_INITIALISATIONS == race.INITIALISATIONS


@pytest.mark.slow
def test_help_and_bad_options_exit_2_with_one_line() -> None:
    shown = _agvtrack("race", "--help")
    assert shown.returncode == 0 and "--quick" in shown.stdout and "--budget" in shown.stdout
    for args, field in (
        (["--optimizers", "lm,bfgs"], "--optimizers"),
        (["--init", "warm"], "--init"),
        (["--seeds", "0"], "--seeds"),
        (["--budget", "5"], "--budget"),
        (["--jobs", "3"], "--jobs"),
    ):
        done = _agvtrack("race", "--out", "/nonexistent/never", *args)
        assert done.returncode == 2, (args, done.stderr)
        lines = [line for line in done.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("error:") and field in lines[0]


def test_race_json_schema(tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3")
    from agvtrack.app.race import run_race_pipeline

    settings = replace(
        race.RaceSettings.quick(),
        optimizers=("lm", "cma", "ppo"),
        seeds=2,
        initialisations=("scratch",),
        budget=2_000,
        checkpoints=2,
        training_scenarios=("train_circle",),
        training_duration=1.0,
        holdout_duration=2.0,
        evaluation_duration=2.0,
        evaluation_runs=1,
        rl_members=2,
    )
    out = tmp_path / "race"
    run_race_pipeline(settings, out, progress=False, log=lambda line: None)
    payload = read_json(out / "race.json", kind=race.RACE_KIND)
    assert payload["schema"] == race.RACE_SCHEMA
    assert payload["budget_checkpoints"] == [0, 1000, 2000]
    assert set(payload["optimizers"]) == {"lm", "cma", "ppo"}
    for entry in payload["optimizers"].values():
        assert [run["seed"] for run in entry["runs"]] == [0, 1]
        for run in entry["runs"]:
            sizes = {len(run[key]) for key in ("sim_steps", "cpu_s", "holdout_rmse")}
            assert sizes == {3}
            assert run["total_steps"] <= 2_000
            assert all(u <= c for u, c in zip(run["steps_used"], run["sim_steps"], strict=True))
    final = payload["final_evaluation"]["scratch"]["optimizers"]
    assert set(final) == {"lm", "cma", "ppo"}
    for name, entry in final.items():
        low, high = entry["interval_95"]
        assert low <= entry["median_position_rmse"] <= high
        assert (
            len(entry["position_rmse"])
            == 2 * payload["final_evaluation"]["scratch"]["runs_per_policy"]
        )
        assert ("wilcoxon_against_lm" in entry) == (name != "lm")
    for name in ("report.html", "race.md", "curves_steps.png", "curves_cpu.png"):
        assert (out / name).is_file()
