"""``.mat`` export: loaded back with scipy.io.loadmat and evaluated from the fields alone."""

from __future__ import annotations

import numpy as np
import pytest
from export_helpers import assert_close, make_network, test_inputs
from scipy.io import loadmat

from agvtrack.errors import ConfigError
from agvtrack.export import to_mat
from agvtrack.nn import MLP


def _text(cell_item) -> str:
    return str(np.asarray(cell_item).reshape(-1)[0])


def evaluate_loaded(path, X: np.ndarray) -> np.ndarray:
    """The network of a loaded file in plain NumPy, MATLAB style (samples as columns)."""
    net = loadmat(str(path))["net"][0, 0]
    a = X.T
    inputs = net["inputs"][0, 0]
    for k in range(inputs["processFcns"].shape[1]):
        ps = inputs["processSettings"][0, k][0, 0]
        if _text(ps["name"]) == "mapminmax":
            a = (a - ps["xoffset"]) * ps["gain"] + ps["ymin"][0, 0]
        else:
            a = a[ps["keep"].reshape(-1).astype(int) - 1, :]
    functions = {
        "tansig": np.tanh,
        "logsig": lambda n: 1.0 / (1.0 + np.exp(-n)),
        "purelin": lambda n: n,
        "poslin": lambda n: np.maximum(n, 0.0),
    }
    n_layers = int(net["numLayers"][0, 0])
    for i in range(n_layers):
        w = net["IW"][0, 0] if i == 0 else net["LW"][i, i - 1]
        a = functions[_text(net["transferFcn"][i, 0])](w @ a + net["b"][i, 0])
    outputs = net["outputs"][0, 0]
    for k in reversed(range(outputs["processFcns"].shape[1])):
        ps = outputs["processSettings"][0, k][0, 0]
        if _text(ps["name"]) == "mapminmax":
            a = (a - ps["ymin"][0, 0]) / ps["gain"] + ps["xoffset"]
        else:
            full = np.empty((int(ps["xrows"][0, 0]), a.shape[1]))
            full[ps["keep"].reshape(-1).astype(int) - 1] = a
            full[ps["remove"].reshape(-1).astype(int) - 1] = ps["value"]
            a = full
    return a.T


def test_mat_round_trip_evaluates_like_the_network(network, tmp_path):
    path = to_mat(network, tmp_path / "net.mat")
    X = test_inputs()
    assert_close(evaluate_loaded(path, X), network(X))


def test_mat_fields_are_matlab_shaped(tmp_path):
    net = make_network(("tansig", "logsig", "purelin"))
    loaded = loadmat(str(to_mat(net, tmp_path / "net.mat")))["net"][0, 0]
    assert (
        loaded["IW"].shape == (3, 1)
        and loaded["LW"].shape == (3, 3)
        and loaded["b"].shape == (3, 1)
    )
    np.testing.assert_array_equal(loaded["IW"][0, 0], net.weights[0])
    np.testing.assert_array_equal(loaded["LW"][2, 1], net.weights[2])
    assert loaded["LW"][0, 0].size == 0 and loaded["IW"][1, 0].size == 0
    np.testing.assert_array_equal(loaded["b"][1, 0], net.biases[1][:, None])  # column vector
    settings = loaded["inputs"][0, 0]["processSettings"]
    rcr, mmm = settings[0, 0][0, 0], settings[0, 1][0, 0]
    np.testing.assert_array_equal(rcr["keep"], [[1, 3]])  # 1-based: input 2 was constant
    np.testing.assert_array_equal(rcr["remove"], [[2]])
    chain = net.input_chain.steps[1]
    np.testing.assert_array_equal(mmm["xmin"][:, 0], chain.xmin)
    np.testing.assert_array_equal(mmm["xmax"][:, 0], chain.xmax)
    np.testing.assert_array_equal(mmm["gain"][:, 0], chain.gain)
    np.testing.assert_array_equal(mmm["xoffset"][:, 0], chain.xoffset)
    assert mmm["ymin"][0, 0] == -1.0 and mmm["ymax"][0, 0] == 1.0
    np.testing.assert_array_equal(loaded["layerSizes"], [[2, 5, 4, 2]])
    np.testing.assert_array_equal(loaded["rawSizes"], [[3, 5, 4, 3]])


def test_mat_without_processing(tmp_path):
    net = MLP([2, 3, 1], ["logsig", "purelin"], seed=1, input_processing=(), output_processing=())
    X = np.random.default_rng(2).normal(size=(10, 2))
    assert_close(evaluate_loaded(to_mat(net, tmp_path / "raw.mat"), X), net(X))


def test_mat_refusals(tmp_path):
    net = make_network(("tansig", "purelin"))
    other = tmp_path / "data.mat"
    other.write_text("x,y\n1,2\n")
    with pytest.raises(ConfigError, match="not one"):
        to_mat(net, other)
    assert other.read_text() == "x,y\n1,2\n"
    to_mat(net, other, force=True)
    to_mat(net, other)  # an earlier export is replaced
    with pytest.raises(ConfigError, match="MATLAB variable name"):
        to_mat(net, tmp_path / "v.mat", variable="1net")
    with pytest.raises(ConfigError, match="not a folder"):
        to_mat(net, tmp_path)
