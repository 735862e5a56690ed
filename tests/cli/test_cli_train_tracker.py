"""``agvtrack train-tracker``: the ``--config`` file's ``[tracker]`` table and the options reach
the settings and the weights file, in that order of precedence."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from agvtrack.cli import app
from agvtrack.control.nn_tracker import load_shipped, load_weights
from agvtrack.experiments import tracker
from agvtrack.experiments.tracker import TrackerTrainingSettings

runner = CliRunner()

STAGE_TWO = """
[tracker]
closed_loop_seeds = 2
closed_loop_duration = 1.5
anchor_weight = 0.2
validation_metric = "median_position_rmse"
equal_runs = true
damping_tau = 0.01
max_fail = 2

[tracker.residual_scales]
heading = 0.5
increment = 30
"""


@pytest.mark.slow
def test_stage_two_options_start_from_a_weights_file_and_are_recorded(tmp_path: Path) -> None:
    from agvtrack.control import nn_tracker

    shipped = Path(nn_tracker.__file__).parent.parent / "data" / "nn_tracker.json"
    out = tmp_path / "t"
    config = tmp_path / "stage2.toml"
    config.write_text(STAGE_TWO)
    args = ["train-tracker", "--quick", "--out", str(out), "--start-weights", str(shipped)]
    args += ["--config", str(config), "--closed-loop-iterations", "1"]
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
    # the training figures, as train writes them: stage 2's here (stage 1 did not train)
    assert (out / "closed_loop_lm.png").read_bytes()[:4] == b"\x89PNG"
    assert not list(out.glob("imitation_*.png"))


class _Captured(Exception):
    """Raised by the stand-in for ``train_tracker`` once it holds the settings."""


def _settings_of(args: list[str], monkeypatch: pytest.MonkeyPatch) -> TrackerTrainingSettings:
    """The settings ``train-tracker ARGS`` would train with (nothing is trained)."""
    seen: list[TrackerTrainingSettings] = []

    def capture(
        settings: TrackerTrainingSettings, log: object = None, progress: bool = False
    ) -> None:
        seen.append(settings)
        raise _Captured

    monkeypatch.setattr(tracker, "train_tracker", capture)
    result = runner.invoke(app, ["train-tracker", *args])
    assert isinstance(result.exception, _Captured), result.output
    return seen[0]


def _toml(table: dict[str, object], name: str = "tracker") -> str:
    """A ``[name]`` table of scalars and sub-tables as TOML text (JSON spells these alike)."""
    scalars = {k: v for k, v in table.items() if not isinstance(v, dict)}
    text = f"[{name}]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in scalars.items())
    for key, value in table.items():
        if isinstance(value, dict):
            text += _toml(value, f"{name}.{key}")
    return text


def test_every_field_of_the_file_reaches_the_settings(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from importlib import resources

    from agvtrack.control.nn_tracker import SHIPPED_WEIGHTS

    start = tmp_path / "start.json"  # a real weights file: it is read before the run
    start.write_bytes((resources.files("agvtrack") / "data" / SHIPPED_WEIGHTS).read_bytes())
    table: dict[str, object] = {
        "seed": 4,
        "hidden": 5,
        "voltage_limit": 20.0,
        "stride": 3,
        "imitation_epochs": 7,
        "closed_loop_iterations": 2,
        "closed_loop_seeds": 2,
        "closed_loop_duration": 1.5,
        "validation_seeds": 3,
        "validation_duration": 6.0,
        "max_fail": 2,
        "fd_step": 1e-4,
        "damping_tau": 0.01,
        "anchor_weight": 0.2,
        "residual_scales": {"heading": 0.5, "increment": 30.0},
        "validation_metric": "median_position_rmse",
        "equal_runs": True,
        "start_weights": str(start),
        "teacher": {"name": "lqr", "q_along": 3.0},
        "wide_offset_std": 0.1,
    }
    assert sorted(table) == sorted(TrackerTrainingSettings.table_fields())
    defaults = TrackerTrainingSettings()
    assert all(getattr(defaults, k) != v for k, v in table.items())  # each one is seen to arrive
    config = tmp_path / "t.toml"
    config.write_text(_toml(table))
    got = _settings_of(["--config", str(config), "--out", str(tmp_path / "o")], monkeypatch)
    assert got == TrackerTrainingSettings(**table)  # type: ignore[arg-type]


def test_the_stage_two_example_reaches_the_settings_as_numbers(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = tmp_path / "t.toml"
    config.write_text(STAGE_TWO)
    got = _settings_of(["--config", str(config), "--out", str(tmp_path / "o")], monkeypatch)
    assert got.residual_scales == {"heading": 0.5, "increment": 30.0}
    assert isinstance(got.residual_scales["increment"], float)  # TOML's 30, recorded as 30.0


def test_options_override_the_file_and_the_file_overrides_quick(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = tmp_path / "t.toml"
    config.write_text(
        "[tracker]\nseed = 3\nclosed_loop_iterations = 2\nwide_offset_std = 0.1\n"
        "closed_loop_duration = 4.0\n[tracker.teacher]\nname = 'lqr'\n"
    )
    base = ["--quick", "--config", str(config), "--out", str(tmp_path / "o")]
    from_file = _settings_of(base, monkeypatch)
    quick = TrackerTrainingSettings.quick()
    assert from_file == replace(
        quick,
        seed=3,
        closed_loop_iterations=2,
        wide_offset_std=0.1,
        closed_loop_duration=4.0,
        teacher={"name": "lqr"},
    )
    assert from_file.closed_loop_seeds == 1  # --quick's: the file does not set it
    overridden = _settings_of(
        [*base, "--seed", "5", "--closed-loop-iterations", "1", "--teacher", "kanayama"],
        monkeypatch,
    )
    assert overridden == replace(
        from_file, seed=5, closed_loop_iterations=1, teacher={"name": "kanayama"}
    )


@pytest.mark.parametrize(
    ("text", "field", "named"),
    [
        ("[tracker]\nanchor_wieght = 0.1\n", "tracker.anchor_wieght", "anchor_weight"),
        ("[tracker]\nanchor_weight = -1.0\n", "tracker.anchor_weight", ">= 0"),
        ("[tracker]\nmax_fail = 1.5\n", "tracker.max_fail", "an integer"),
        ("[tracker]\nequal_runs = 1\n", "tracker.equal_runs", "true or false"),
        ("[tracker]\nvalidation_metric = 'rmse'\n", "tracker.validation_metric", "cost"),
        ("[tracker]\ntraining_suite = []\n", "tracker.training_suite", "max_fail"),
        ("[tracker.residual_scales]\nbogus = 2\n", "tracker.residual_scales", "along"),
        ("[tracker.residual_scales]\nheading = 0\n", "tracker.residual_scales.heading", "> 0"),
        ("[tracker]\nstart_weights = 'missing.json'\n", "tracker.start_weights", "existing"),
        ("[tracker.teacher]\nname = 'pid'\n", "tracker.teacher", "lqr"),
        ("tracker = 3\n", "tracker", "a table"),
        ("[stage2]\nmax_fail = 2\n", "stage2", "[tracker]"),
    ],
)
def test_a_bad_file_is_one_line_naming_the_field(
    tmp_path: Path, text: str, field: str, named: str
) -> None:
    config = tmp_path / "t.toml"
    config.write_text(text)
    out = tmp_path / "o"
    result = runner.invoke(app, ["train-tracker", "--config", str(config), "--out", str(out)])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"error: {field}: "), result.stderr
    assert named in lines[0] and "Traceback" not in result.output
    assert not out.exists() and not (tmp_path / "o.failed").exists()


TINY = """
[tracker]
imitation_epochs = 2
stride = 50
closed_loop_iterations = 1
closed_loop_seeds = 1
closed_loop_duration = 1.0
validation_seeds = 1
validation_duration = 1.0
"""


@pytest.mark.slow
def test_training_figures_are_written_as_train_writes_them(tmp_path: Path) -> None:
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    out = tmp_path / "t"
    result = runner.invoke(
        app, ["train-tracker", "--quick", "--config", str(config), "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    stems = ("performance", "training_state", "regression", "error_histogram")
    for name in [f"imitation_{stem}.png" for stem in stems] + ["closed_loop_lm.png"]:
        assert (out / name).read_bytes()[:4] == b"\x89PNG", name
    # stage 1's stop is said in words; its MATLAB string stays in training.json
    imitation = json.loads((out / "training.json").read_text())["imitation"]
    assert imitation["stop"] == "Maximum epoch reached."
    assert "Stopped: the maximum number of epochs (2) was reached." in result.output
