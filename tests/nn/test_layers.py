"""The one MLP implementation (agvtrack.nn.layers): stacked members against independent answers."""

from __future__ import annotations

import numpy as np
import pytest

from agvtrack.nn import MLP, layers
from agvtrack.nn.batched import forward_members, jacobian_members, unpack_members
from agvtrack.nn.network import parameter_layout
from agvtrack.nn.transfer import get_transfer

STRUCTURES = [
    ((3, 7, 1), ("tansig", "purelin")),
    ((3, 10, 1), ("purelin", "tansig")),
    ((4, 5, 3, 2), ("logsig", "tansig", "purelin")),
]


def _by_hand(sizes, transfer, theta_row, x):
    """``f_L(W_L ... f_1(W_1 x + b_1) ... + b_L)`` from the getwb layout written out directly."""
    a = x
    off = 0
    for (n_in, n_out), name in zip(zip(sizes[:-1], sizes[1:], strict=True), transfer, strict=True):
        b = theta_row[off : off + n_out]
        off += n_out
        # column-major: W[k, j] at offset j·n_out + k
        w = np.empty((n_out, n_in))
        for j in range(n_in):
            for k in range(n_out):
                w[k, j] = theta_row[off + j * n_out + k]
        off += n_in * n_out
        n = w @ a + b
        a = {
            "tansig": np.tanh(n),
            "purelin": n,
            "logsig": 1.0 / (1.0 + np.exp(-n)),
        }[name]
    return a


@pytest.mark.parametrize(("sizes", "transfer"), STRUCTURES)
def test_stacked_forward_equals_the_layer_equations_written_out(sizes, transfer):
    rng = np.random.default_rng(0)
    net = MLP(sizes, transfer, seed=0)
    theta = rng.normal(size=(4, net.n_params))
    xp = rng.uniform(-1, 1, (4, 6, sizes[0]))
    y = forward_members(net, theta, xp)
    for i in range(4):
        for p in range(6):
            np.testing.assert_allclose(
                y[i, p], _by_hand(sizes, transfer, theta[i], xp[i, p]), rtol=0, atol=1e-13
            )


@pytest.mark.parametrize(("sizes", "transfer"), STRUCTURES)
def test_stacked_jacobian_matches_central_differences_per_member(sizes, transfer):
    rng = np.random.default_rng(1)
    net = MLP(sizes, transfer, seed=1)
    b, p, m = 3, 5, sizes[-1]
    theta = 0.7 * rng.normal(size=(b, net.n_params))
    xp = rng.uniform(-1, 1, (b, p, sizes[0]))
    scale = rng.uniform(0.5, 2.0, m)
    jac, y = jacobian_members(net, theta, xp, scale)
    assert jac.shape == (b, p * m, net.n_params)
    h = 1e-6
    for i in range(b):
        for k in range(net.n_params):
            up, down = theta.copy(), theta.copy()
            up[i, k] += h
            down[i, k] -= h
            diff = (forward_members(net, up, xp)[i] - forward_members(net, down, xp)[i]) / (2 * h)
            np.testing.assert_allclose(jac[i, :, k], (diff * scale).reshape(-1), atol=1e-8)
    np.testing.assert_array_equal(y, forward_members(net, theta, xp))


def test_plain_network_is_the_stack_of_one_bit_for_bit():
    rng = np.random.default_rng(2)
    net = MLP((3, 7, 1), seed=2)
    xp = rng.uniform(-1, 1, (50, 3))
    theta = net.params[None]
    np.testing.assert_array_equal(
        net.forward_normalized(xp), forward_members(net, theta, xp[None])[0]
    )
    np.testing.assert_array_equal(
        net.jacobian(xp, processed=True), jacobian_members(net, theta, xp[None])[0][0]
    )
    tfs = [get_transfer(t) for t in net.transfer]
    buffered = net._forward(xp, None, net._forward_buffers(64))[1][-1]
    np.testing.assert_array_equal(
        buffered, layers.forward(net.sizes, tfs, theta, xp[None])[1][-1][0]
    )


def test_parameter_layout_is_matlab_getwb_order():
    # [b1 (7), IW (7×3), b2 (1), LW (1×7)] for a 3-7-1 network: 36 numbers
    assert parameter_layout((3, 7, 1)) == [(0, 7, 7, 3), (28, 29, 1, 7)]
    assert layers.n_params((3, 7, 1)) == 36
    assert layers.parameter_layout is parameter_layout


def test_member_views_write_through_and_match_the_plain_views():
    net = MLP((3, 4, 2), seed=3)
    theta = np.tile(net.params, (2, 1))
    ws, bs = unpack_members(net, theta)
    for w, w_plain, b, b_plain in zip(ws, net.weights, bs, net.biases, strict=True):
        np.testing.assert_array_equal(w[1], w_plain)
        np.testing.assert_array_equal(b[0], b_plain)
    ws[0][1, 2, 1] = 42.0
    # W_1[2, 1] is at offset bias(4) + 1·4 + 2 of member 1
    assert theta[1, 4 + 1 * 4 + 2] == 42.0
    with pytest.raises(ValueError, match=r"expected \(B, "):
        forward_members(net, theta[:, :-1], np.zeros((2, 1, 3)))
