"""The paper's printed weights, analysed: what the two networks compute on the whole input box.

Whatever mapminmax settings the paper used, they map the data onto [-1, 1]^3, so what the
networks do on that box is all they can do as controllers.
"""

import itertools

import numpy as np
from scipy.optimize import minimize

from agvtrack.nn import paper_weights as pw


def _box_points(n: int = 60_000) -> np.ndarray:
    rng = np.random.default_rng(0)
    corners = np.array(list(itertools.product([-1.0, 1.0], repeat=3)))
    return np.vstack([rng.uniform(-1.0, 1.0, (n, 3)), corners])


def test_orientation_net_is_the_sum_of_its_inputs_on_the_box():
    net = pw.orientation_net()
    x = _box_points()
    gap = np.abs(net(x).ravel() - x.sum(axis=1))

    # Polish the worst samples with a bounded local search to find the true maximum gap.
    def negative_gap(p: np.ndarray) -> float:
        return -abs(float(net(p[None, :]).ravel()[0]) - float(p.sum()))

    starts = x[np.argsort(gap)[-5:]]
    polished = [
        -minimize(negative_gap, s, bounds=[(-1.0, 1.0)] * 3, method="L-BFGS-B").fun for s in starts
    ]
    worst = max(gap.max(), *polished)
    assert 0.04 < worst <= 0.0421


def test_velocity_net_is_a_constant_minus_one_on_the_box():
    # A purelin hidden layer makes the net tansig(c·x + d) with c = LW·IW, d = LW·b1 + b2.
    c = (pw.VELOCITY_LW @ pw.VELOCITY_IW).ravel()
    d = float((pw.VELOCITY_LW @ pw.VELOCITY_B1 + pw.VELOCITY_B2)[0])
    np.testing.assert_allclose(c, [152.05, 0.0, 79.83], atol=0.005)
    np.testing.assert_allclose(d, -433.18, atol=0.005)
    # The largest argument on the box is sum|c| + d < -200: tansig is -1 to the last bit there.
    assert np.abs(c).sum() + d < -200.0
    x = _box_points()
    np.testing.assert_array_equal(pw.velocity_net()(x).ravel(), -1.0)
