"""The training pipeline: the settings pick the trainer, and its files land in one run folder."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from agvtrack.app.training import run_training_pipeline
from agvtrack.errors import ConfigError
from agvtrack.experiments import preview_tracker, tracker
from agvtrack.io import read_json


@pytest.mark.parametrize(
    ("module", "train", "settings", "name"),
    [
        (tracker, "train_tracker", tracker.TrackerTrainingSettings(), "tracker"),
        (
            preview_tracker,
            "train_preview_tracker",
            preview_tracker.PreviewTrainingSettings(),
            "preview",
        ),
    ],
)
def test_the_weights_and_the_record_are_written_with_the_command(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, module, train, settings, name
) -> None:
    calls: list[tuple] = []

    def fake_train(given, log=None, progress=False):
        log("trained")
        calls.append((given, progress))
        # no stage 1 fit to draw, one stage 2 iteration: no training figure either
        return SimpleNamespace(
            provenance=lambda command: {"command": command},
            imitation_fit=None,
            closed_loop={"history": []},
        )

    def fake_save(path, result, command):
        Path(path).write_text(command)

    monkeypatch.setattr(module, train, fake_train)
    monkeypatch.setattr(module, "save_weights", fake_save)
    lines: list[str] = []
    out = tmp_path / "run"
    weights = run_training_pipeline(settings, out, command="agvtrack x", log=lines.append)
    assert weights == out / f"nn_{name}.json"
    assert weights.read_text() == "agvtrack x"
    assert read_json(out / "training.json", kind=f"{name}_training")["command"] == "agvtrack x"
    assert calls == [(settings, True)] and lines == ["trained"]


def test_settings_of_no_trainer_are_refused_before_the_folder_exists(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="settings"):
        run_training_pipeline(object(), tmp_path / "run", command="agvtrack x")
    assert not (tmp_path / "run").exists()
