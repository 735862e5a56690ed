"""Monte-Carlo robustness study: reproducibility, pairing, per-member plants, dask."""

from __future__ import annotations

import inspect
import json

import numpy as np
import pytest

from agvtrack.control import make_controller
from agvtrack.errors import ConfigError
from agvtrack.experiments.robustness import (
    DEFAULT_VARIATIONS,
    check_study,
    rank_correlation,
    robustness_study,
    run_study,
    summarize,
)
from agvtrack.metrics import SUMMARY_KEYS
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle, VehicleParams

REFERENCE = Circle(duration=5.0)
CONTROLLERS = {"fopid": "fopid", "pid": "pid", "kanayama": "kanayama"}
SAMPLES = 8


@pytest.fixture(scope="module")
def study():
    return robustness_study(CONTROLLERS, REFERENCE, samples=SAMPLES, seed=3)


def assert_same_results(a, b) -> None:
    assert list(a.controllers) == list(b.controllers)
    for label in a.controllers:
        for key in SUMMARY_KEYS:
            np.testing.assert_array_equal(a.metrics[label][key], b.metrics[label][key])
        np.testing.assert_array_equal(a.diverged[label], b.diverged[label])


@pytest.mark.slow
def test_same_seed_same_results_and_another_seed_other_plants(study) -> None:
    again = robustness_study(CONTROLLERS, REFERENCE, samples=SAMPLES, seed=3)
    assert_same_results(study, again)
    assert json.dumps(study.to_json()) == json.dumps(again.to_json())
    other = robustness_study({"pid": "pid"}, REFERENCE, samples=SAMPLES, seed=4)
    assert not np.array_equal(other.params["mass"], study.params["mass"])
    assert not np.array_equal(
        other.metrics["pid"]["position_rmse"], study.metrics["pid"]["position_rmse"]
    )


def test_drawn_plants_follow_the_variations(study) -> None:
    nominal = VehicleParams()
    assert set(study.params) == set(DEFAULT_VARIATIONS) | {"backemf_constant"}
    for name, width in DEFAULT_VARIATIONS.items():
        factor = study.factors[name]
        assert factor.shape == (SAMPLES,)
        assert np.all(np.abs(factor - 1.0) <= width)
        assert np.unique(factor).size == SAMPLES  # one plant per sample
        np.testing.assert_array_equal(study.params[name], getattr(nominal, name) * factor)
    # k_b follows k_m: the motor keeps its energy balance
    np.testing.assert_array_equal(study.params["backemf_constant"], study.params["torque_constant"])
    # independent streams: the mass draws do not depend on what else is varied
    alone = robustness_study(
        {"pid": "pid"}, REFERENCE, samples=SAMPLES, seed=3, variations={"mass": 0.2}
    )
    np.testing.assert_array_equal(alone.params["mass"], study.params["mass"])
    assert set(alone.params) == {"mass"}


def test_every_controller_sees_the_same_plants(study) -> None:
    """The task of each controller carries the same drawn arrays and offsets."""
    tasks = {label: study.task(label) for label in CONTROLLERS}
    first = tasks["fopid"]
    for task in tasks.values():
        assert set(task.params) == set(first.params)
        for name in first.params:
            np.testing.assert_array_equal(task.params[name], first.params[name])
            np.testing.assert_array_equal(task.params[name], study.params[name])
        np.testing.assert_array_equal(task.pose_offset, study.pose_offset)
        assert task.noise_std == first.noise_std and task.seed == first.seed
    # and the model-based controller keeps the nominal model, not the perturbed plant
    assert tasks["kanayama"].nominal == VehicleParams().to_dict()


def test_batched_members_equal_single_plant_simulations() -> None:
    """Members 0 and 5 of the batch against separate runs with scalar parameters."""
    result = robustness_study(
        {"kanayama": "kanayama", "pid": "pid"},
        REFERENCE,
        samples=6,
        seed=1,
        measurement_noise=None,
    )
    for label in result.controllers:
        for member in (0, 5):
            plant = VehicleParams(**{k: float(v[member]) for k, v in result.params.items()})
            single = simulate(
                Vehicle(plant),
                make_controller(result.controllers[label], VehicleParams()),
                REFERENCE,
                pose_offset=result.pose_offset[member],
                voltage_limit=24.0,
            ).metrics()
            for key in SUMMARY_KEYS:
                # scalar and array parameters take different arithmetic paths (math vs NumPy)
                np.testing.assert_allclose(
                    result.metrics[label][key][member], single[key][0], rtol=1e-9, atol=1e-12
                )
    # the members really differ: the parameters were applied per member
    assert np.unique(result.metrics["pid"]["electrical_energy"]).size == 6


def test_zero_variation_gives_the_nominal_run_for_every_member() -> None:
    zero = {name: 0.0 for name in DEFAULT_VARIATIONS}
    result = robustness_study(
        CONTROLLERS,
        REFERENCE,
        samples=4,
        variations=zero,
        pose_offset_std=None,
        measurement_noise=None,
    )
    for label, spec in result.controllers.items():
        nominal = simulate(
            Vehicle(), make_controller(spec, VehicleParams()), REFERENCE, voltage_limit=24.0
        ).metrics()
        for key in SUMMARY_KEYS:
            values = result.metrics[label][key]
            np.testing.assert_array_equal(values, np.full(4, values[0]))
            np.testing.assert_allclose(values[0], nominal[key][0], rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_chunking_changes_nothing_but_rounding(study) -> None:
    chunked = robustness_study(CONTROLLERS, REFERENCE, samples=SAMPLES, seed=3, chunk_size=3)
    for label in CONTROLLERS:
        for key in SUMMARY_KEYS:
            np.testing.assert_allclose(
                chunked.metrics[label][key], study.metrics[label][key], rtol=1e-12, atol=1e-15
            )


@pytest.mark.slow
def test_distributed_equals_local_bit_for_bit() -> None:
    distributed = pytest.importorskip("dask.distributed")
    local = robustness_study(CONTROLLERS, REFERENCE, samples=6, seed=2, chunk_size=4)
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        done = []
        remote = robustness_study(
            CONTROLLERS,
            REFERENCE,
            samples=6,
            seed=2,
            chunk_size=4,
            client=client,
            progress=lambda k, n: done.append((k, n)),
        )
    assert_same_results(local, remote)
    assert done[-1] == (6, 6)  # 3 controllers x 2 chunks


@pytest.mark.slow
def test_worst_sample_rerun_reproduces_its_metrics(study) -> None:
    for label in ("pid", "kanayama"):
        index = study.worst_sample[label]
        assert (
            study.metrics[label]["position_rmse"][index]
            == study.metrics[label]["position_rmse"].max()
        )
        rerun = study.simulate_sample(label, index).metrics()
        np.testing.assert_allclose(
            rerun["position_rmse"][0], study.metrics[label]["position_rmse"][index], rtol=1e-12
        )


def test_summary_statistics_against_numpy() -> None:
    rng = np.random.default_rng(0)
    values = rng.uniform(0.0, 1.0, 41)
    diverged = np.zeros(41, dtype=bool)
    diverged[[3, 7]] = True
    out = summarize({"position_rmse": values}, diverged)
    kept = values[~diverged]
    stats = out["position_rmse"]
    assert stats["median"] == pytest.approx(np.median(kept), abs=0, rel=1e-15)
    assert stats["p05"] == pytest.approx(np.percentile(kept, 5), rel=1e-14)
    assert stats["p95"] == pytest.approx(np.percentile(kept, 95), rel=1e-14)
    assert stats["worst"] == kept.max()
    assert out["share_diverged"] == 2 / 41 and out["n_valid"] == 39
    # an unsettled (inf) member makes the top statistics inf, never NaN
    settle = summarize({"speed_settling": np.array([1.0, 2.0, np.inf, np.inf])}, np.zeros(4, bool))
    assert settle["speed_settling"]["median"] == np.inf
    assert settle["speed_settling"]["p05"] == pytest.approx(1.15)
    assert summarize({"x": values[:2]}, np.ones(2, bool))["x"]["median"] is None


def test_rank_correlation_of_monotone_and_reversed_data() -> None:
    x = np.array([0.3, 0.1, 0.9, 0.5])
    assert rank_correlation(x, np.exp(x)) == pytest.approx(1.0)
    assert rank_correlation(x, -(x**3)) == pytest.approx(-1.0)
    assert rank_correlation(x, np.ones(4)) is None


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"variations": {"mas": 0.2}}, "variations.mas"),
        ({"variations": {"mass": 1.5}}, "variations.mass: got 1.5"),
        ({"variations": {"mass": -0.1}}, "variations.mass"),
        ({"variations": {"friction_linear": "x"}}, "variations.friction_linear"),
        ({"variations": {"backemf_constant": 0.1}}, "follows torque_constant"),
        ({"samples": 0}, "samples: got 0"),
        ({"chunk_size": 0}, "chunk_size"),
        ({"pose_offset_std": [0.1, 0.1]}, "pose_offset_std"),
        ({"measurement_noise": [0.0, 0.0, -1.0, 0.0, 0.0]}, "measurement_noise"),
        ({"controllers": {"a": {"name": "kanayama", "kx": -1.0}}}, "controllers.a.kx"),
    ],
)
def test_bad_options_are_rejected_with_the_field(kwargs: dict, message: str) -> None:
    options = {"controllers": {"pid": "pid"}, "samples": 2} | kwargs
    controllers = options.pop("controllers")
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        robustness_study(controllers, REFERENCE, **options)


@pytest.mark.slow
def test_cli_writes_the_study_and_it_matches_the_api(tmp_path) -> None:
    from typer.testing import CliRunner

    from agvtrack.cli import app
    from agvtrack.io import read_json, read_npz

    config = tmp_path / "study.toml"
    config.write_text("measurement_noise = [0, 0, 0.002, 0.002, 0]\n[variations]\nmass = 0.3\n")
    out = tmp_path / "study"
    args = ["robustness", "--controllers", "pid,kanayama", "--samples", "4", "--seed", "5"]
    args += ["--duration", "3", "--config", str(config), "--out", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    for name in (
        "report.html",
        "robustness_rmse.png",
        "robustness_sensitivity.png",
        "robustness_worst_paths.png",
    ):
        assert (out / name).stat().st_size > 0, name
    document = read_json(out / "robustness.json", kind="robustness")
    expected = robustness_study(
        {"pid": "pid", "kanayama": "kanayama"},
        Circle(),
        samples=4,
        seed=5,
        duration=3.0,
        variations={"mass": 0.3},
    )
    for label in ("pid", "kanayama"):
        for key in ("position_rmse", "heading_rmse", "speed_rmse", "control_energy"):
            assert document["summary"][label][key] == expected.summary[label][key]
        assert document["summary"][label]["share_diverged"] == 0.0
    assert (
        document["per_sample"]["pid"]["position_rmse"]
        == expected.metrics["pid"]["position_rmse"].tolist()
    )
    arrays = read_npz(out / "samples.npz", kind="robustness_samples")
    np.testing.assert_array_equal(arrays["param_mass"], expected.params["mass"])
    np.testing.assert_array_equal(arrays["pose_offset"], expected.pose_offset)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--controllers", "pid,foo"], "--controllers: got 'foo'"),
        (["--controllers", "nn"], "orientation and velocity"),
        (["--samples", "0"], "samples: got 0"),
        (["--scheduler", "local-cluster:x"], "--scheduler"),
    ],
)
def test_cli_bad_options_give_one_line(tmp_path, args: list[str], message: str) -> None:
    from typer.testing import CliRunner

    from agvtrack.cli import app

    result = CliRunner().invoke(app, ["robustness", *args, "--out", str(tmp_path / "x")])
    assert result.exit_code == 2
    assert message in result.output
    assert "error:" in result.output and "Traceback" not in result.output


@pytest.mark.parametrize(
    ("args", "config", "message"),
    [
        (["--voltage-limit", "-1"], "", "voltage_limit: got -1.0"),
        (["--duration", "0"], "", "duration: got 0.0"),
        ([], "[variations]\nmass = 1.5\n", "variations.mass: got 1.5"),
        ([], "dt = 100.0\n", "dt: got 100.0"),
        ([], "measurement_noise = [0, 0, -1, 0, 0]\n", "measurement_noise"),
        ([], "[controllers.a]\nname = 'kanayama'\nkx = -1.0\n", "controllers.a.kx"),
        (["--controllers", "pid,foo"], "", "--controllers: got 'foo'"),
    ],
)
def test_a_bad_option_is_refused_before_the_run_folder_is_entered(
    tmp_path, monkeypatch, args: list[str], config: str, message: str
) -> None:
    from typer.testing import CliRunner

    from agvtrack.cli import app
    from agvtrack.io import RunFolder

    def entered(self) -> None:  # noqa: ANN001
        raise AssertionError("the run folder was entered before the options were checked")

    monkeypatch.setattr(RunFolder, "__enter__", entered)
    study = tmp_path / "conf" / "study.toml"
    study.parent.mkdir()
    study.write_text(config)
    runs = tmp_path / "runs"
    runs.mkdir()
    command = ["robustness", "--samples", "2", *args, "--out", str(runs / "x")]
    result = CliRunner().invoke(app, [*command, "--config", str(study)])
    assert result.exit_code == 2, result.output
    assert message in result.output and "Traceback" not in result.output, result.output
    assert list(runs.iterdir()) == []  # no folder, no NAME.failed, no staging folder, no lock


def test_check_study_refuses_what_robustness_study_refuses_and_runs_the_same() -> None:
    with pytest.raises(ConfigError, match=r"^variations\.mass: got 1\.5"):
        check_study({"pid": "pid"}, REFERENCE, samples=2, variations={"mass": 1.5})
    settings = check_study({"pid": "pid"}, REFERENCE, samples=2, seed=3)
    direct = robustness_study({"pid": "pid"}, REFERENCE, samples=2, seed=3)
    staged = run_study(settings)
    assert staged.settings == direct.settings
    np.testing.assert_array_equal(
        staged.metrics["pid"]["position_rmse"], direct.metrics["pid"]["position_rmse"]
    )


def test_check_study_takes_robustness_studys_parameters_with_the_same_defaults() -> None:
    # the two signatures are written out twice (one public entry point, one checked half for
    # the CLI): a default changed in one and not the other would make them disagree silently
    study = inspect.signature(robustness_study).parameters
    checked = inspect.signature(check_study).parameters
    run_only = {"client", "progress", "cache_dir"}
    assert list(checked) == [name for name in study if name not in run_only]
    for name, parameter in checked.items():
        assert (parameter.kind, parameter.default) == (study[name].kind, study[name].default), name


def test_a_memory_refusal_comes_before_the_run_folder_is_entered(tmp_path, monkeypatch) -> None:
    from typer.testing import CliRunner

    from agvtrack.cli import app
    from agvtrack.io import RunFolder

    def entered(self) -> None:  # noqa: ANN001
        raise AssertionError("the run folder was entered before the memory check")

    monkeypatch.setattr(RunFolder, "__enter__", entered)
    monkeypatch.setenv("AGVTRACK_MEMORY_LIMIT", "1K")
    args = ["robustness", "--samples", "50", "--duration", "5", "--out", str(tmp_path / "x")]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, result.output
    assert "samples: got 50" in result.output and "AGVTRACK_MEMORY_LIMIT" in result.output
    assert list(tmp_path.iterdir()) == []
