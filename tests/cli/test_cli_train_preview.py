"""``agvtrack train-preview``: options reach the settings, bad ones are refused before any work."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from agvtrack.cli import app

runner = CliRunner()


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--dagger-iterations", "-1"], "--dagger-iterations"),
        (["--closed-loop-iterations", "100000"], "--closed-loop-iterations"),
        (["--position-factor", "0"], "tracker.position_factor"),
        (["--start-weights", "missing.json"], "--start-weights"),
        (["--training-suite", "holdout"], "--training-suite"),
        (["--residual-terms", "along,effort"], "tracker.residual_terms"),
        (["--increment-scale", "0"], "tracker.increment_scale"),
        (["--late-weight", "-1"], "tracker.late_weight"),
        (["--validation-metric", "rmse"], "tracker.validation_metric"),
        (["--fd-step", "0"], "tracker.fd_step"),
        (["--damping-tau", "-1"], "tracker.damping_tau"),
    ],
)
def test_bad_options_are_one_line_and_exit_2_before_the_folder_exists(tmp_path, args, field):
    out = tmp_path / "p"
    result = runner.invoke(app, ["train-preview", "--out", str(out), *args])
    assert result.exit_code == 2, result.output
    assert field in result.output and "Traceback" not in result.output
    assert not out.exists()


@pytest.mark.slow
def test_quick_training_writes_the_parameters_and_stage_two_starts_from_them(tmp_path: Path):
    pytest.importorskip("casadi")
    from agvtrack.control.preview_tracker import load_weights

    first = tmp_path / "a"
    result = runner.invoke(app, ["train-preview", "--quick", "--out", str(first)])
    assert result.exit_code == 0, result.output
    assert "stage 1: aggregation rounds (label, imitate), 2/2" in result.output  # quick: 2 rounds
    net, gains, provenance = load_weights(first / "nn_preview.json")
    assert provenance["teacher"]["sample_time"] == 0.01
    assert (first / "training.json").is_file()
    second = tmp_path / "b"
    args = ["train-preview", "--quick", "--out", str(second), "--closed-loop-iterations", "1"]
    result = runner.invoke(app, [*args, "--start-weights", str(first / "nn_preview.json")])
    assert result.exit_code == 0, result.output
    net2, gains2, provenance2 = load_weights(second / "nn_preview.json")
    assert provenance2["teacher"] == provenance["teacher"]  # the start file's teacher
    closed = provenance2["closed_loop"]
    unchanged = np.array_equal(net2.get_params(), net.get_params()) and np.array_equal(
        gains2, gains
    )
    assert unchanged == (closed["best_iteration"] == 0)
    assert closed["best_validation_cost"] <= closed["start_validation_cost"]
