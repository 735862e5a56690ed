"""``agvtrack export``: one line on stdout, one-line errors with exit status 2."""

from __future__ import annotations

import numpy as np
import pytest
from export_cbuild import network_function
from export_helpers import assert_close, make_network, test_inputs
from typer.testing import CliRunner

from agvtrack.cli import app

runner = CliRunner()


@pytest.fixture
def saved(tmp_path):
    net = make_network(("tansig", "purelin"))
    path = tmp_path / "orientation-net.json"
    net.save(path)
    return net, path


def invoke(*args):
    return runner.invoke(app, ["export", *map(str, args)])


def test_export_onnx(saved, tmp_path):
    ort = pytest.importorskip("onnxruntime")
    net, path = saved
    out = tmp_path / "model.onnx"
    result = invoke(path, "--format", "onnx", "--out", out)
    assert result.exit_code == 0, result.output
    assert result.stdout.count("\n") == 1 and str(out) in result.stdout
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    X = test_inputs(40)
    assert_close(session.run(None, {"x": X})[0], net(X))


def test_export_c_default_name(saved, tmp_path):
    net, path = saved
    folder = tmp_path / "c"
    result = invoke(path, "--format", "c", "--out", folder)
    assert result.exit_code == 0, result.output
    assert result.stdout.count("\n") == 1
    assert (folder / "orientation_net.h").exists() and "orientation_net.c" in result.stdout
    fn = network_function(folder, "orientation_net")
    X = test_inputs(40)
    assert_close(fn(X, 3), net(X))


def test_export_mat(saved, tmp_path):
    from scipy.io import loadmat

    net, path = saved
    out = tmp_path / "net.mat"
    result = invoke(path, "--format", "mat", "--out", out)
    assert result.exit_code == 0, result.output
    loaded = loadmat(str(out))["net"][0, 0]
    np.testing.assert_array_equal(loaded["IW"][0, 0], net.weights[0])


@pytest.mark.parametrize(
    "args, message",
    [
        (["--format", "pdf"], "--format: got 'pdf'"),
        (["--format", "mat", "--name", "x"], "--name"),
        (["--format", "c", "--name", "double"], "--name: got 'double'"),
    ],
)
def test_bad_options(saved, tmp_path, args, message):
    _, path = saved
    result = invoke(path, *args, "--out", tmp_path / "o")
    assert result.exit_code == 2
    assert message in result.stderr and result.stderr.count("\n") == 1
    assert "Traceback" not in result.output and result.stdout == ""


def test_bad_network_files(tmp_path):
    missing = invoke(tmp_path / "none.json", "--format", "onnx", "--out", tmp_path / "o.onnx")
    assert missing.exit_code == 2 and "none.json" in missing.stderr
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    result = invoke(broken, "--format", "onnx", "--out", tmp_path / "o.onnx")
    assert result.exit_code == 2 and result.stderr.count("\n") == 1
    assert not (tmp_path / "o.onnx").exists()


def test_refuses_foreign_file_without_force(saved, tmp_path):
    _, path = saved
    out = tmp_path / "keep.mat"
    out.write_text("precious")
    result = invoke(path, "--format", "mat", "--out", out)
    assert result.exit_code == 2 and "--out: got" in result.stderr and "--force" in result.stderr
    assert out.read_text() == "precious"
    forced = invoke(path, "--format", "mat", "--out", out, "--force")
    assert forced.exit_code == 0
    again = invoke(path, "--format", "mat", "--out", out)  # an earlier export: replaced
    assert again.exit_code == 0


def test_export_tracker_weights_to_c_runs_in_the_loop(tmp_path):
    """The tracker's nn_tracker_weights JSON exports whole (features, feed-forward, network)."""
    from importlib import resources

    from agvtrack.control.nn_tracker import NNTrackerController
    from agvtrack.export import load_c

    weights = tmp_path / "tracker.json"
    shipped = resources.files("agvtrack") / "data" / "nn_tracker.json"
    weights.write_bytes(shipped.read_bytes())
    folder = tmp_path / "c"
    result = invoke(weights, "--format", "c", "--out", folder, "--precision", "float32")
    assert result.exit_code == 0, result.output
    assert result.stdout.count("\n") == 1 and "float32" in result.stdout
    assert "nn_tracker" in result.stdout
    loaded = load_c(folder)
    assert loaded.precision == "float32" and loaded.manifest["law"] == "nn_tracker"
    assert loaded.sample_time == NNTrackerController.from_file(weights).sample_time


@pytest.mark.parametrize("fmt", ["c", "onnx"])
def test_export_controller_table(tmp_path, fmt):
    if fmt == "onnx":
        pytest.importorskip("onnx")
    config = tmp_path / "kanayama.toml"
    config.write_text('[controller]\nname = "kanayama"\nkx = 2.0\nvoltage_limit = 20.0\n')
    out = tmp_path / ("k" if fmt == "c" else "k.onnx")
    result = invoke(config, "--format", fmt, "--out", out)
    assert result.exit_code == 0, result.output
    assert "controller kanayama" in result.stdout and result.stdout.count("\n") == 1
    if fmt == "c":
        text = (out / "kanayama.c").read_text()
        assert "#define KANAYAMA_KX 2.0" in text and "kanayama_update" in text


@pytest.mark.parametrize(
    "table, message",
    [
        ('[controller]\nname = "warp"\n', "controller.name: got 'warp'"),
        ('[controller]\nname = "nmpc"\n', "controller: got 'NMPCController'"),
        ('[controller]\nname = "kanayama"\nkx = "fast"\n', "controller.kx"),
    ],
)
def test_bad_controller_tables(tmp_path, table, message):
    config = tmp_path / "bad.toml"
    config.write_text(table)
    result = invoke(config, "--format", "c", "--out", tmp_path / "o")
    assert result.exit_code == 2, result.output
    assert message in result.stderr and result.stderr.count("\n") == 1
    assert "Traceback" not in result.output


def test_controllers_do_not_go_to_mat_or_bad_precisions(tmp_path):
    config = tmp_path / "k.toml"
    config.write_text('[controller]\nname = "kanayama"\n')
    mat = invoke(config, "--format", "mat", "--out", tmp_path / "k.mat")
    assert mat.exit_code == 2 and "--format: got 'mat'" in mat.stderr
    bad = invoke(config, "--format", "c", "--out", tmp_path / "c", "--precision", "half")
    assert bad.exit_code == 2 and "--precision: got 'half'" in bad.stderr


def test_export_tuned_gains(tmp_path):
    """The gains.json of agvtrack tune exports as the controller it describes."""
    from agvtrack.control.pid import PIDController
    from agvtrack.io import write_json

    gains = {
        "heading": {"kp": 120.0, "ki": 30.0, "kd": 4.0},
        "speed": {"kp": 90.0, "ki": 45.0, "kd": 0.0},
    }
    record = {
        "controller_kind": "pid",
        "topology": "mixer",
        "gains": gains,
        "settings": {"sample_time": 0.01},
    }
    path = write_json(tmp_path / "gains.json", record, kind="tuned_gains")
    result = invoke(path, "--format", "c", "--out", tmp_path / "c")
    assert result.exit_code == 0, result.output
    assert "controller pid (mixer, tuned)" in result.stdout
    text = (tmp_path / "c" / "gains.c").read_text()
    want = PIDController.default("mixer", heading=gains["heading"], speed=gains["speed"])
    assert f"static const gains_law gains_heading_law = {{\n    {want.heading.kp!r}," in text
    assert "u_speed + u_heading" in text  # the mixer topology


def test_export_controller_to_fmu(tmp_path, saved):
    config = tmp_path / "pid.toml"
    config.write_text('[controller]\nname = "pid"\ntopology = "mixer"\n')
    out = tmp_path / "pid_law.fmu"
    result = invoke(config, "--format", "fmu", "--out", out, "--precision", "float32")
    assert result.exit_code == 0, result.output
    assert out.is_file() and str(out) in result.stdout and result.stdout.count("\n") == 1
    network = invoke(saved[1], "--format", "fmu", "--out", tmp_path / "net.fmu")
    assert network.exit_code == 2 and "--format: got 'fmu'" in network.stderr
    bad = invoke(config, "--format", "fmu", "--out", tmp_path / "not-an-id.fmu")
    assert bad.exit_code == 2 and "--out" in bad.stderr and bad.stderr.count("\n") == 1
