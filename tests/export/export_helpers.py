"""Networks and closed-loop records shared by the export tests (helpers, not tests)."""

from __future__ import annotations

import numpy as np

from agvtrack.control.base import Observation
from agvtrack.nn import MLP
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle

TRANSFER_SETS = [
    ("tansig", "purelin"),
    ("logsig", "purelin"),
    ("purelin", "tansig"),
    ("poslin", "logsig"),
    ("tansig", "logsig", "purelin"),
    ("poslin", "tansig", "logsig", "purelin"),
]


def make_network(transfer, seed: int = 0, constant_rows: bool = True) -> MLP:
    """A configured 3-input, 2-output network; with ``constant_rows`` one input and one output
    are constant on the fitting data, so ``removeconstantrows`` drops them."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(60, 3)) * [1.0, 2.0, 0.5] + [0.3, -1.0, 4.0]
    Y = np.c_[np.sin(X[:, 0]) + X[:, 2], 0.2 * X[:, 1] ** 2]
    if constant_rows:
        X[:, 1] = 2.5
        Y = np.c_[Y[:, 0], np.full(60, -7.0), Y[:, 1]]
    hidden = [5, 4, 3][: len(transfer) - 1]
    net = MLP([3, *hidden, Y.shape[1]], list(transfer), seed=seed).configure(X, Y)
    # Move the weights away from their initial values so that every entry matters.
    net.set_params(net.get_params() + 0.3 * rng.normal(size=net.n_params))
    return net


def test_inputs(n: int = 300, seed: int = 1) -> np.ndarray:
    """Random inputs inside and well outside the fitting range."""
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)) * [3.0, 4.0, 2.0] + [0.3, -1.0, 4.0]


test_inputs.__test__ = False  # a helper, not a test


def assert_close(got: np.ndarray, want: np.ndarray, rtol: float = 1e-12) -> None:
    """``|got − want| <= rtol · max|want|`` per output column (relative to its magnitude)."""
    assert got.shape == want.shape
    scale = np.max(np.abs(want), axis=0)
    ratio = np.abs(got - want) / np.where(scale > 0, scale, 1.0)
    assert np.all(np.isfinite(got)) and np.max(ratio) <= rtol, (
        f"max relative error {np.max(ratio):.3g}"
    )


def closed_loop(controller, steps: int, actuator_limit: float = 10.0):
    """Run ``controller`` on the default plant tracking the paper's circle from an offset start.

    The actuator clips at ``actuator_limit`` and the clipped voltages are fed back through
    ``controller.applied``. Returns the controller inputs ``(T, 4)`` = (θ_ref, θ, v_ref, v) and
    its outputs ``(T, 2)``.
    """
    vehicle, reference = Vehicle(), Circle()
    state = vehicle.initial_state(0.0, -0.3, 0.4)[None]
    controller.reset(1)
    dt = controller.sample_time
    inputs, outputs = [], []
    for k in range(steps):
        t = k * dt
        ref = reference.sample(np.asarray(t))
        voltages = controller.step(Observation(t=t, state=state, reference=ref))
        applied = np.clip(voltages, -actuator_limit, actuator_limit)
        controller.applied(applied)
        inputs.append([float(ref.theta), state[0, 2], float(ref.v), state[0, 3]])
        outputs.append(voltages[0].copy())
        for _ in range(4):  # explicit Euler substeps: the plant only has to be plausible here
            state = state + (dt / 4) * vehicle.derivative(state, applied)
    return np.array(inputs), np.array(outputs)


def loop_nets() -> tuple[MLP, MLP]:
    """The orientation and velocity networks of a neural two-loop controller."""
    rng = np.random.default_rng(5)
    X = rng.normal(size=(120, 3)) * [0.5, 0.5, 2.0]
    orientation = MLP([3, 7, 1], seed=2).configure(X, X @ [40.0, 30.0, 10.0])
    velocity = MLP([3, 10, 1], ["purelin", "tansig"], seed=3).configure(
        X, np.tanh(X @ [0.3, 0.2, 0.1])
    )
    return orientation, velocity
