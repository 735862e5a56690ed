"""``agvtrack reproduce`` end to end on a short horizon."""

from __future__ import annotations

import json

import matplotlib.figure
import pytest
from typer.testing import CliRunner

import agvtrack.report.figures
from agvtrack.cli import app
from agvtrack.errors import ConfigError
from agvtrack.experiments.paper import CONTROLLERS, METRIC_KEYS, ExperimentConfig, run_experiment
from agvtrack.io import read_json

# slow: one end-to-end reproduce run
pytestmark = pytest.mark.slow

#: The paper's controllers, then the position-aware trackers reproduce adds by default.
COMPARED = (*CONTROLLERS, *ExperimentConfig().baselines)

TINY = """
duration = 3.0
seed = 3
[data]
duration = 3.0
members_per_reference = 2
stride = 1
[closed_loop]
iterations = 1
max_nfev = 2
[online]
undertrained_epochs = 1
"""

FILES = [
    "report.html",
    "metrics.json",
    "timings.json",
    "config.json",
    "teacher_data.npz",
    "networks/orientation.json",
    "networks/velocity.json",
    "networks/orientation_closed_loop.json",
    "networks/velocity_online.json",
    "networks/orientation_paper.json",
    "orientation_performance.png",
    "orientation_regression.png",
    "velocity_performance.png",
    "velocity_regression.png",
    "fig11_path.png",
    "fig12_errors.png",
    "fig13_coordinates.png",
    "position_error.png",
    *(f"timeseries/{name}.csv" for name in COMPARED),
]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("reproduce")
    config = root / "tiny.toml"
    config.write_text(TINY, encoding="utf-8")
    # the 17 figures are still drawn and written, but rasterised small and without the tight
    # bounding box: rendering at 120 dpi took 2/3 of this run (the figures' contents are tested
    # in test_training_plots.py and test_cli.py)
    savefig = matplotlib.figure.Figure.savefig
    render_png = agvtrack.report.figures._render_png

    def small_savefig(fig, fname, **kwargs):
        kwargs.pop("bbox_inches", None)
        return savefig(fig, fname, **{**kwargs, "dpi": 20})

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(matplotlib.figure.Figure, "savefig", small_savefig)
        patch.setattr(agvtrack.report.figures, "_render_png", lambda fig, dpi: render_png(fig, 20))
        result = CliRunner().invoke(
            app, ["reproduce", "--out", str(root / "out"), "--config", str(config)]
        )
    assert result.exit_code == 0, result.output
    return root, config


def test_every_listed_file_exists_and_metrics_are_complete(run):
    root, _ = run
    out = root / "out"
    for name in FILES:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    metrics = read_json(out / "metrics.json", kind="metrics")
    assert set(metrics["controllers"]) == set(COMPARED)
    for values in metrics["controllers"].values():
        assert set(METRIC_KEYS) <= set(values)
    for net in ("orientation", "velocity"):
        t = metrics["training"][net]
        assert {"mse_train", "mse_val", "mse_test", "r_test", "epochs", "stop"} <= set(t)
        # both networks reach the paper's goal on this data
        assert t["stop"] == "Performance goal met." and t["mse_train"] <= 1e-5
    assert "wall" not in json.dumps(metrics) and "seconds" not in metrics
    html = (out / "report.html").read_text(encoding="utf-8")
    assert "fig11_path.png" in html and "orientation_regression.png" in html
    # the closed-loop LM never ends above its start (LM accepts only decreases)
    cost = metrics["closed_loop"]["cost"]
    assert cost[-1] <= cost[0]


def test_same_seed_gives_identical_metrics(run):
    root, config = run
    stored = (root / "out" / "metrics.json").read_text(encoding="utf-8")
    again = run_experiment(ExperimentConfig.load(config))
    payload = json.loads(stored)
    payload.pop("schema_version")
    payload.pop("kind")
    assert json.dumps(again.metrics, sort_keys=True) == json.dumps(payload, sort_keys=True)


def test_bad_config_names_the_field(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[closed_loop]\niterations = 0\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="closed_loop.iterations"):
        ExperimentConfig.load(bad)
    bad.write_text("[data]\nspeed = 1\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="data.speed"):
        ExperimentConfig.load(bad)
