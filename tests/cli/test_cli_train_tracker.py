"""``agvtrack train-tracker``'s stage-2 options reach the settings and the weights file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from agvtrack.cli import app
from agvtrack.control.nn_tracker import load_shipped, load_weights

runner = CliRunner()


def test_stage_two_options_start_from_a_weights_file_and_are_recorded(tmp_path: Path) -> None:
    from agvtrack.control import nn_tracker

    shipped = Path(nn_tracker.__file__).parent.parent / "data" / "nn_tracker.json"
    out = tmp_path / "t"
    args = ["train-tracker", "--quick", "--out", str(out), "--start-weights", str(shipped)]
    args += ["--closed-loop-seeds", "2", "--closed-loop-duration", "1.5"]
    args += ["--anchor-weight", "0.2", "--residual-scale", "heading=0.5"]
    args += ["--residual-scale", "increment=30", "--validation-metric", "median_position_rmse"]
    args += ["--equal-runs", "--closed-loop-iterations", "1"]
    args += ["--damping-tau", "0.01", "--max-fail", "2"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    net, provenance = load_weights(out / "nn_tracker.json")
    closed = provenance["closed_loop"]
    same = np.array_equal(net.get_params(), load_shipped()[0].get_params())
    assert same == (closed["best_iteration"] == 0)  # the start, unless stage 2 improved on it
    assert (
        len(closed["history"]) == 2
        and closed["best_validation_cost"] <= (closed["start_validation_cost"])
    )
    settings = provenance["settings"]
    assert settings["start_weights"] == str(shipped)
    assert settings["closed_loop_seeds"] == 2 and settings["closed_loop_duration"] == 1.5
    assert settings["anchor_weight"] == 0.2 and settings["equal_runs"] is True
    assert settings["damping_tau"] == 0.01 and settings["max_fail"] == 2
    assert settings["residual_scales"] == {"heading": 0.5, "increment": 30.0}
    assert closed["validation_metric"] == "median_position_rmse"
    assert (
        closed["residual_scales"]["heading"] == 0.5 and closed["residual_scales"]["along"] == 0.02
    )
    assert closed["runs"] == 12  # 6 references × 2 runs
    assert json.loads((out / "training.json").read_text())["kind"] == "tracker_training"
