"""ONNX export checked with onnx.checker and run with onnxruntime against net(x)."""

from __future__ import annotations

import numpy as np
import pytest
from export_helpers import assert_close, make_network, test_inputs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agvtrack.errors import ConfigError
from agvtrack.export import to_onnx
from agvtrack.nn import MLP


@pytest.fixture(autouse=True, scope="module")
def _onnx_extra() -> None:
    """Every test here needs onnx and onnxruntime (the extra ``agvtrack[onnx]``): skipped
    without them, imported when the first test runs rather than when the suite is collected."""
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")


def run_onnx(path, X):
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return session.run(None, {"x": np.ascontiguousarray(X, dtype=np.float64)})[0]


def test_onnx_matches_forward_pass(network, tmp_path):
    import onnx

    path = to_onnx(network, tmp_path / "net.onnx")
    model = onnx.load(str(path))
    onnx.checker.check_model(model, full_check=True)
    assert model.graph.input[0].type.tensor_type.elem_type == onnx.TensorProto.DOUBLE
    assert model.graph.output[0].type.tensor_type.elem_type == onnx.TensorProto.DOUBLE
    X = test_inputs()
    got = run_onnx(path, X)
    assert got.dtype == np.float64 and got.shape == (len(X), network.n_outputs)
    assert_close(got, network(X))


def test_onnx_restores_removed_constant_outputs(tmp_path):
    net = make_network(("tansig", "purelin"))
    assert net.sizes[0] == 2 and net.sizes[-1] == 2  # one input and one output removed
    got = run_onnx(to_onnx(net, tmp_path / "net.onnx"), test_inputs(50))
    np.testing.assert_array_equal(got[:, 1], -7.0)  # the constant output, exactly


def test_onnx_without_processing(tmp_path):
    net = MLP([2, 6, 1], seed=3, input_processing=(), output_processing=())
    X = np.random.default_rng(0).normal(size=(40, 2))
    assert_close(run_onnx(to_onnx(net, tmp_path / "raw.onnx"), X), net(X))


@settings(
    max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    transfer=st.lists(
        st.sampled_from(["tansig", "logsig", "purelin", "poslin"]), min_size=1, max_size=4
    ),
    hidden=st.integers(1, 6),
    seed=st.integers(0, 2**16),
)
def test_onnx_property(tmp_path, transfer, hidden, seed):
    sizes = [3, *([hidden] * (len(transfer) - 1)), 2]
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(30, 3))
    net = MLP(sizes, transfer, seed=seed).configure(X, rng.normal(size=(30, 2)))
    path = to_onnx(net, tmp_path / f"p{seed}.onnx", force=True)
    assert_close(run_onnx(path, 2 * X), net(2 * X))


def test_onnx_refuses_to_replace_other_files(tmp_path):
    import onnx

    net = make_network(("tansig", "purelin"))
    other = tmp_path / "notes.onnx"
    other.write_text("my notes")
    with pytest.raises(ConfigError, match="not one"):
        to_onnx(net, other)
    assert other.read_text() == "my notes"
    empty = tmp_path / "empty.onnx"  # parses as an empty protobuf message: still not a model
    empty.write_bytes(b"")
    with pytest.raises(ConfigError, match="not one"):
        to_onnx(net, empty)
    to_onnx(net, other, force=True)
    assert onnx.load(str(other)).graph.input[0].name == "x"
    to_onnx(make_network(("logsig", "purelin")), other)  # an earlier export is replaced
    assert_close(
        run_onnx(other, test_inputs(20)), make_network(("logsig", "purelin"))(test_inputs(20))
    )


def test_onnx_rejects_non_networks(tmp_path):
    with pytest.raises(ConfigError, match="agvtrack.nn.MLP"):
        to_onnx("net.json", tmp_path / "x.onnx")


def test_onnx_of_the_papers_networks_with_a_narrow_output_range(tmp_path):
    from agvtrack.nn.paper_weights import orientation_net, velocity_net

    settings = {"xmin": [-1.0, -2.0, -3.0], "xmax": [1.0, 2.0, 3.0]}
    for make in (orientation_net, velocity_net):
        net = make(
            input_settings=settings,
            output_settings={"xmin": [-12.0], "xmax": [12.0], "ymin": -0.05, "ymax": 0.05},
        )
        X = test_inputs(100)
        assert_close(run_onnx(to_onnx(net, tmp_path / f"{make.__name__}.onnx"), X), net(X))


def test_float32_onnx_network(network, tmp_path):
    import onnx
    import onnxruntime as ort

    path = to_onnx(network, tmp_path / "net32.onnx", precision="float32")
    model = onnx.load(str(path))
    assert model.graph.input[0].type.tensor_type.elem_type == onnx.TensorProto.FLOAT
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    X = test_inputs()
    got = session.run(None, {"x": X.astype(np.float32)})[0]
    assert got.dtype == np.float32
    assert_close(got.astype(float), network(X), rtol=1e-5)
