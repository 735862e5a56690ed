"""Tests of agvtrack.nn: network, derivatives, processing, initialisation, division, files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agvtrack.errors import ModelFileError
from agvtrack.io import write_json
from agvtrack.nn import (
    MLP,
    MapMinMax,
    divideblock,
    divideind,
    dividerand,
    mapminmax,
    nguyen_widrow,
    removeconstantrows,
)
from agvtrack.nn.paper_weights import (
    ORIENTATION_B1,
    ORIENTATION_B2,
    ORIENTATION_IW,
    ORIENTATION_LW,
    orientation_net,
    velocity_net,
)

TRANSFERS = ["tansig", "logsig", "purelin", "poslin"]


def _data(p=40, n_in=3, n_out=1, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-2.0, 3.0, (p, n_in))
    y = np.column_stack([np.sin(x[:, 0]) + 0.5 * x[:, 1] * x[:, -1] + k for k in range(n_out)])
    y = y * 3.0 + 1.0
    return x, y


def _fd_jacobian(net, xp, h=1e-6):
    theta = net.params.copy()
    cols = []
    for i in range(theta.size):
        tp, tm = theta.copy(), theta.copy()
        tp[i] += h
        tm[i] -= h
        cols.append(
            ((net.forward_normalized(xp, tp) - net.forward_normalized(xp, tm)) / (2 * h)).ravel()
        )
    return np.column_stack(cols)


# ---------------------------------------------------------------- derivatives


@pytest.mark.parametrize("hidden", TRANSFERS)
@pytest.mark.parametrize("output", TRANSFERS)
def test_jacobian_matches_finite_differences(hidden, output):
    x, y = _data(n_out=2)
    net = MLP([3, 5, 2], [hidden, output], seed=3).configure(x, y)
    xp = net.process_inputs(x)
    jac = net.jacobian(x)
    assert jac.shape == (x.shape[0] * 2, net.n_params)
    np.testing.assert_allclose(jac, _fd_jacobian(net, xp), rtol=0, atol=1e-7)


def test_jacobian_two_hidden_layers_matches_finite_differences():
    x, y = _data(n_out=2)
    net = MLP([3, 6, 4, 2], ["tansig", "logsig", "purelin"], seed=5).configure(x, y)
    jac = net.jacobian(x)
    np.testing.assert_allclose(jac, _fd_jacobian(net, net.process_inputs(x)), atol=1e-7)
    # rows are sample-major: row p*M + m is output m of sample p
    single = net.jacobian(x[3:4])
    np.testing.assert_allclose(single, jac[6:8], rtol=1e-13, atol=1e-16)


@pytest.mark.parametrize("normalization", ["none", "standard"])
def test_gradient_is_jacobian_transpose_residual_and_finite_difference(normalization):
    x, y = _data(n_out=2)
    net = MLP([3, 4, 2], seed=1).configure(x, y)
    scale = net.output_scale(normalization)
    e = (net.process_targets(y) - net.forward_normalized(net.process_inputs(x))) * scale
    jac = net.jacobian(x) * np.tile(scale, x.shape[0])[:, None]
    g = net.gradient(x, y, normalization)
    np.testing.assert_allclose(g, -2.0 / e.size * jac.T @ e.ravel(), rtol=1e-12, atol=1e-14)
    theta = net.params.copy()
    fd = np.empty_like(theta)
    for i in range(theta.size):
        vals = []
        for sign in (1.0, -1.0):
            net.params[:] = theta
            net.params[i] += sign * 1e-6
            vals.append(net.performance(x, y, normalization))
        fd[i] = (vals[0] - vals[1]) / 2e-6
    net.params[:] = theta
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)


def test_hessian_matches_second_differences_and_gauss_newton_at_zero_residual():
    x, y = _data(p=30)
    net = MLP([3, 3, 1], seed=2).configure(x, y)
    hess = net.hessian(x, y)
    np.testing.assert_array_equal(hess, hess.T)
    theta = net.params.copy()
    h = 1e-4
    rng = np.random.default_rng(0)
    for _ in range(4):
        i, j = rng.integers(0, theta.size, 2)
        vals = {}
        for si in (1, -1):
            for sj in (1, -1):
                net.params[:] = theta
                net.params[i] += si * h
                net.params[j] += sj * h
                vals[si, sj] = net.performance(x, y)
        net.params[:] = theta
        fd = (vals[1, 1] - vals[1, -1] - vals[-1, 1] + vals[-1, -1]) / (4 * h * h)
        assert hess[i, j] == pytest.approx(fd, rel=1e-5, abs=1e-7)
    # targets produced by the network itself: residuals vanish, H = (2/N) J'J exactly (the
    # residual-curvature term is round-off; measured 5e-12 of the largest entry)
    y_self = net(x)
    scale = net.output_scale()[0]
    jac = net.jacobian(x) * scale
    gn = 2.0 / x.shape[0] * jac.T @ jac
    np.testing.assert_allclose(net.hessian(x, y_self), gn, rtol=0, atol=1e-10 * abs(gn).max())


# ---------------------------------------------------------------- structure


def test_parameter_vector_in_matlab_getwb_order_with_writable_views():
    net = MLP([3, 7, 1], seed=0)
    assert net.n_params == 36
    w1, w2 = net.weights
    b1, b2 = net.biases
    assert w1.shape == (7, 3) and w2.shape == (1, 7)
    np.testing.assert_array_equal(net.params[:7], b1)
    np.testing.assert_array_equal(net.params[7:28], w1.ravel(order="F"))
    np.testing.assert_array_equal(net.params[28:29], b2)
    np.testing.assert_array_equal(net.params[29:], w2.ravel(order="F"))
    w1[2, 1] = 123.0
    assert net.params[7 + 1 * 7 + 2] == 123.0


def test_call_returns_original_units_through_processing():
    x, y = _data(n_out=1)
    net = MLP([3, 4, 1], seed=1).configure(x, y)
    (mm_in,) = [s for s in net.input_chain.steps if s.name == "mapminmax"]
    (mm_out,) = [s for s in net.output_chain.steps if s.name == "mapminmax"]
    xn = (x - x.min(0)) * 2.0 / (x.max(0) - x.min(0)) - 1.0
    np.testing.assert_allclose(mm_in.apply(x), xn, rtol=1e-14, atol=1e-15)
    w, v = net.weights
    b, c = net.biases
    yn = np.tanh(xn @ w.T + b) @ v.T + c
    expected = (yn + 1.0) * (y.max() - y.min()) / 2.0 + y.min()
    np.testing.assert_allclose(net(x), expected, rtol=1e-13)
    assert mm_out.gain[0] == pytest.approx(2.0 / (y.max() - y.min()))
    np.testing.assert_allclose(net(x[0]), expected[0], rtol=1e-13)


def test_constant_input_is_removed_and_shrinks_first_layer():
    x, y = _data()
    x = np.column_stack([x[:, 0], np.full(x.shape[0], 4.5), x[:, 2]])
    net = MLP([3, 5, 1], seed=0).configure(x, y)
    assert net.sizes == (2, 5, 1)
    assert net.n_params == 5 * 3 + 6
    assert net(x).shape == (x.shape[0], 1)


def test_bad_construction_raises_clear_errors():
    with pytest.raises(ValueError, match="layer_sizes"):
        MLP([3])
    with pytest.raises(ValueError, match="transfer: got 1 names"):
        MLP([3, 4, 1], ["tansig"])
    with pytest.raises(ValueError, match="'softplus'"):
        MLP([3, 4, 1], ["softplus", "purelin"])
    net = MLP([3, 4, 1])
    with pytest.raises(ValueError, match=r"X: got shape \(5, 2\); expected \(P, 3\)"):
        net(np.zeros((5, 2)))


# ---------------------------------------------------------------- processing


def test_mapminmax_matches_matlab_semantics():
    # MATLAB's example x1 = [1 2 4; 1 1 1; 3 2 2; 0 0 0] (features as rows) -> samples as rows
    x1 = np.array([[1, 2, 4], [1, 1, 1], [3, 2, 2], [0, 0, 0]], dtype=float).T
    y1, ps = mapminmax(x1)
    expected = np.array([[-1, -1 / 3, 1], [1, 1, 1], [1, -1, -1], [0, 0, 0]]).T
    np.testing.assert_allclose(y1, expected, rtol=0, atol=1e-15)
    # constant features: gain 1 and xoffset = ymin, i.e. passed unchanged
    np.testing.assert_array_equal(ps.gain[[1, 3]], [1.0, 1.0])
    np.testing.assert_array_equal(ps.xoffset[[1, 3]], [-1.0, -1.0])
    np.testing.assert_allclose(ps.reverse(y1), x1, atol=1e-15)
    x2 = np.array([[5, 2, 3], [1, 1, 1], [6, 7, 3], [0, 0, 0]], dtype=float).T
    np.testing.assert_allclose(ps.apply(x2)[:, 0], [5 / 3, -1 / 3, 1 / 3])
    a = np.array([[1, 2, 3], [4, 5, 6]], dtype=float).T
    b, ps01 = mapminmax(a, 0, 1)
    np.testing.assert_allclose(b, [[0, 0], [0.5, 0.5], [1, 1]])
    assert MapMinMax.from_dict(ps01.to_dict()).apply(a).tolist() == b.tolist()


def test_removeconstantrows_matches_matlab_semantics():
    x1 = np.array([[1, 2, 4], [1, 1, 1], [3, 2, 2], [0, 0, 0]], dtype=float).T
    y, ps = removeconstantrows(x1)
    np.testing.assert_array_equal(ps.remove, [1, 3])
    np.testing.assert_array_equal(y, x1[:, [0, 2]])
    back = ps.reverse(y)
    np.testing.assert_array_equal(back, x1)
    _, loose = removeconstantrows(x1, max_range=1.0)
    np.testing.assert_array_equal(loose.remove, [1, 2, 3])  # spread of row 3 is exactly 1


# ---------------------------------------------------------------- initialisation


@pytest.mark.parametrize(("transfer", "half_active"), [("tansig", 2.0), ("logsig", 4.0)])
def test_nguyen_widrow_row_norms_and_biases(transfer, half_active):
    for hidden, n_in in ((7, 3), (10, 2), (4, 1)):
        net = MLP([n_in, hidden, 1], [transfer, "purelin"], seed=11)
        w = net.weights[0]
        mag = 0.7 * hidden ** (1.0 / n_in)
        np.testing.assert_allclose(np.linalg.norm(w, axis=1), half_active * mag, rtol=1e-13)
        # both active regions ([-2, 2] and [-4, 4]) are centred on 0
        spread = half_active * mag * np.linspace(-1, 1, hidden) * np.sign(w[:, 0])
        np.testing.assert_allclose(net.biases[0], spread, rtol=1e-13, atol=1e-15)
        # purelin output layer: infinite active range -> rands in [-1, 1]
        assert np.all(np.abs(net.weights[1]) <= 1.0) and np.all(np.abs(net.biases[1]) <= 1.0)


def test_nguyen_widrow_source_range_conversion_and_constant_sources():
    pr = np.array([[0.0, 10.0], [-3.0, 1.0], [2.0, 2.0]])
    w, b = nguyen_widrow(5, pr, (-2.0, 2.0), np.random.default_rng(4))
    w_std, b_std = nguyen_widrow(5, [[-1, 1], [-1, 1]], (-2.0, 2.0), np.random.default_rng(4))
    np.testing.assert_array_equal(w[:, 2], 0.0)
    p = np.random.default_rng(1).uniform([0, -3], [10, 1], (20, 2))
    p_unit = 2.0 * (p - pr[:2, 0]) / (pr[:2, 1] - pr[:2, 0]) - 1.0
    np.testing.assert_allclose(p @ w[:, :2].T + b, p_unit @ w_std.T + b_std, rtol=1e-12, atol=1e-12)


def test_seeded_initialisation_is_reproducible():
    a, b, c = MLP([3, 7, 1], seed=5), MLP([3, 7, 1], seed=5), MLP([3, 7, 1], seed=6)
    np.testing.assert_array_equal(a.params, b.params)
    assert not np.array_equal(a.params, c.params)


# ---------------------------------------------------------------- division


def test_dividerand_counts_disjoint_and_seeded():
    tr, va, te = dividerand(4000, seed=1)
    assert (tr.size, va.size, te.size) == (2800, 600, 600)
    allidx = np.concatenate([tr, va, te])
    np.testing.assert_array_equal(np.sort(allidx), np.arange(4000))
    again = dividerand(4000, seed=1)
    other = dividerand(4000, seed=2)
    np.testing.assert_array_equal(again[1], va)
    assert not np.array_equal(other[1], va)
    btr, bva, bte = divideblock(10)
    # 10·0.15 = 1.5 rounds (MATLAB-style, half away from zero) to 2
    np.testing.assert_array_equal(btr, np.arange(6))
    np.testing.assert_array_equal(bva, [6, 7])
    np.testing.assert_array_equal(bte, [8, 9])
    with pytest.raises(ValueError, match=r"val_ind: indices must lie in \[0, 5\)"):
        divideind(5, [0, 1], [5])
    with pytest.raises(ValueError, match="ratios"):
        dividerand(10, -0.1, 0.5, 0.5)


def test_division_of_tiny_sets_stays_disjoint():
    # 3 samples at 0/50/50: validation and test both round 1.5 up to 2, more than there are
    for tr, va, te in (divideblock(3, 0.0, 0.5, 0.5), dividerand(3, 0.0, 0.5, 0.5, seed=0)):
        assert (tr.size, va.size, te.size) == (0, 2, 1)
        np.testing.assert_array_equal(np.sort(np.concatenate([tr, va, te])), np.arange(3))
    np.testing.assert_array_equal(divideblock(3, 0.0, 0.5, 0.5)[2], [2])


# ---------------------------------------------------------------- files


def test_save_load_round_trip_is_exact(tmp_path):
    x, y = _data(n_out=2)
    x = np.column_stack([x, np.ones(x.shape[0])])
    net = MLP([4, 5, 2], ["logsig", "purelin"], seed=9).configure(x, y)
    path = tmp_path / "net.json"
    net.save(path)
    back = MLP.load(path)
    np.testing.assert_array_equal(back.params, net.params)
    assert back.sizes == net.sizes == (3, 5, 2)
    assert back.transfer == net.transfer
    np.testing.assert_array_equal(back(x), net(x))
    doc = json.loads(path.read_text())
    assert doc["kind"] == "mlp" and doc["schema_version"] == 1


def _write_doc(tmp_path, mutate):
    net = MLP([3, 4, 1], seed=0)
    doc = {"schema_version": 1, "kind": "mlp", **net.to_dict()}
    mutate(doc)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d.update(kind="run"), "kind is 'run'; expected 'mlp'"),
        (lambda d: d.update(schema_version=7), "schema_version is 7"),
        (lambda d: d.update(weights=d["weights"][:-1]), "weights: got 20 numbers"),
        (lambda d: d.update(transfer=["tansig", "swish"]), "'swish'"),
        (lambda d: d.pop("weights"), "missing field 'weights'"),
        (
            lambda d: d["input_processing"]["settings"].update(xrows=5),
            "input_processing: maps 5",
        ),
    ],
)
def test_malformed_model_files_raise_model_file_error(tmp_path, mutate, message):
    path = _write_doc(tmp_path, mutate)
    with pytest.raises(ModelFileError, match=message.replace("(", r"\(")):
        MLP.load(path)


def test_not_json_and_missing_file_raise_model_file_error(tmp_path):
    bad = tmp_path / "x.json"
    bad.write_text("{not json")
    with pytest.raises(ModelFileError, match="not a valid JSON"):
        MLP.load(bad)
    with pytest.raises(ModelFileError, match="no such file"):
        MLP.load(tmp_path / "missing.json")
    write_json(tmp_path / "list.json", {"layer_sizes": "abc"}, kind="mlp")
    with pytest.raises(ModelFileError, match="layer_sizes"):
        MLP.load(tmp_path / "list.json")


# ---------------------------------------------------------------- paper networks


def test_orientation_net_matches_hand_evaluation():
    net = orientation_net()
    assert net.layer_sizes == (3, 7, 1) and net.transfer == ["tansig", "purelin"]
    assert net.n_params == 36
    np.testing.assert_array_equal(net.weights[1][0], ORIENTATION_LW[0])
    x = np.array([[0.3, -0.2, 0.5], [-1.0, 0.1, 0.0]])
    hidden = np.tanh(x @ ORIENTATION_IW.T + ORIENTATION_B1)
    expected = hidden @ ORIENTATION_LW[0] + ORIENTATION_B2[0]
    np.testing.assert_allclose(net(x)[:, 0], expected, rtol=1e-14)
    assert net(x)[0, 0] == pytest.approx(
        sum(
            w * np.tanh(sum(a * b for a, b in zip(row, x[0], strict=True)) + bias)
            for w, row, bias in zip(ORIENTATION_LW[0], ORIENTATION_IW, ORIENTATION_B1, strict=True)
        )
        + 4.4342,
        rel=1e-13,
    )


def test_velocity_net_ignores_its_second_input_and_applies_settings():
    net = velocity_net()
    assert net.layer_sizes == (3, 10, 1) and net.transfer == ["purelin", "tansig"]
    x = np.array([[0.2, -5.0, 0.1], [0.2, 7.0, 0.1]])
    out = net(x)
    assert out[0, 0] == out[1, 0]
    assert -1.0 <= out[0, 0] <= 1.0
    settings = {"xmin": [-1, -1, -2], "xmax": [1, 1, 2]}
    scaled = velocity_net(input_settings=settings, output_settings={"xmin": [0], "xmax": [12]})
    xs = x.copy()
    xs[:, 2] = x[:, 2] * 2.0  # third input range [-2, 2] maps to [-1, 1]
    np.testing.assert_allclose(scaled(xs), (out + 1.0) * 6.0, rtol=1e-13)


def test_from_matlab_accepts_flat_output_weights_and_rejects_mismatch():
    a = MLP.from_matlab(ORIENTATION_IW, ORIENTATION_B1, ORIENTATION_LW.ravel(), ORIENTATION_B2)
    np.testing.assert_array_equal(a.weights[1], ORIENTATION_LW)
    with pytest.raises(ValueError, match="layer 2"):
        MLP.from_weights([ORIENTATION_IW, np.ones((1, 6))], [ORIENTATION_B1, [0.0]], ["tansig"] * 2)
