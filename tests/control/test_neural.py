"""Neural channels and controllers: batched per-member networks, features, online LM."""

from __future__ import annotations

import numpy as np
import pytest

from agvtrack.control import make_controller
from agvtrack.control.fopid import FOPIDChannel, FOPIDController
from agvtrack.control.neural import (
    FeatureExtractor,
    NeuralChannel,
    NeuralController,
    OnlineLMSettings,
    OnlineNeuralController,
    _OnlineLoop,
    forward_members,
    jacobian_members,
)
from agvtrack.errors import ConfigError
from agvtrack.experiments.closed_loop import ClosedLoopProblem
from agvtrack.experiments.dataset import record_teacher
from agvtrack.experiments.paper import ExperimentConfig, train_network
from agvtrack.nn import MLP
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle

# slow: trains networks (teacher data, Levenberg-Marquardt, online updates)
pytestmark = pytest.mark.slow

TOPOLOGIES = [((3, 7, 1), ("tansig", "purelin")), ((3, 10, 1), ("purelin", "tansig"))]


def _configured(sizes, transfer, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(50, 3))
    y = x @ np.array([1.0, -2.0, 0.5]) + 3.0
    return MLP(sizes, transfer, seed=seed).configure(x, y)


@pytest.mark.parametrize(("sizes", "transfer"), TOPOLOGIES)
def test_per_member_forward_and_jacobian_equal_separate_networks(sizes, transfer):
    net = _configured(sizes, transfer)
    rng = np.random.default_rng(1)
    b, p = 5, 7
    theta = net.params + 0.3 * rng.normal(size=(b, net.n_params))
    xp = rng.uniform(-1, 1, (b, p, 3))
    y = forward_members(net, theta, xp)
    jac, y2 = jacobian_members(net, theta, xp)
    for i in range(b):
        single = net.copy()
        single.set_params(theta[i])
        np.testing.assert_allclose(y[i], single.forward_normalized(xp[i]), rtol=0, atol=1e-13)
        np.testing.assert_allclose(jac[i], single.jacobian(xp[i], processed=True), atol=1e-12)
    np.testing.assert_array_equal(y, y2)


def test_channel_per_member_outputs_equal_shared_networks():
    net = _configured((3, 7, 1), ("tansig", "purelin"))
    rng = np.random.default_rng(2)
    theta = net.params + 0.1 * rng.normal(size=(3, net.n_params))
    per_member = NeuralChannel(net, "delays", params=theta)
    per_member.reset(3)
    singles = []
    for i in range(3):
        n = net.copy()
        n.set_params(theta[i])
        ch = NeuralChannel(n, "delays")
        ch.reset(3)
        singles.append(ch)
    for _ in range(5):
        e = rng.normal(size=3)
        u = per_member.step(e, 0.01)
        for i, ch in enumerate(singles):
            np.testing.assert_allclose(u[i], ch.step(e, 0.01)[i], atol=1e-12)


def test_fopid_terms_recombine_to_the_fopid_output():
    gains = dict(kp=3.0, ki=2.0, kd=0.4, lam=0.8, mu=0.6, derivative_filter=0.05)
    law = FOPIDChannel(**gains)
    feats = FOPIDChannel(**gains)
    law.reset(4)
    feats.reset(4)
    rng = np.random.default_rng(3)
    for _ in range(200):
        e = rng.normal(size=4)
        u = law.step(e, 0.01)
        te, ti, td = feats.terms(e, 0.01)
        np.testing.assert_array_equal(te, e)
        np.testing.assert_allclose(u, 3.0 * te + 2.0 * ti + 0.4 * td, rtol=1e-12, atol=1e-12)


def test_delay_features_shift():
    ex = FeatureExtractor("delays")
    ex.reset(2)
    np.testing.assert_array_equal(ex.step(np.array([1.0, 2.0]), 0.01), [[1, 0, 0], [2, 0, 0]])
    ex.step(np.array([3.0, 4.0]), 0.01)
    np.testing.assert_array_equal(ex.step(np.array([5.0, 6.0]), 0.01), [[5, 3, 1], [6, 4, 2]])
    with pytest.raises(ConfigError, match="controller.features"):
        FeatureExtractor("pixels")


@pytest.fixture(scope="module")
def trained():
    """Teacher data of short runs and the two networks trained on them."""
    vehicle = Vehicle()
    data = record_teacher(
        FOPIDController.default("paper"), vehicle, duration=3.0, members_per_reference=2, seed=0
    )
    config = ExperimentConfig.model_validate({"data": {"stride": 1}})
    nets, mse = {}, {}
    for i, loop in enumerate(("heading", "speed")):
        tn = train_network(data, loop, config, seed=6 + i)
        assert tn.stats["stop"] == "Performance goal met."
        nets[loop], mse[loop] = tn.net, tn.record.best_tperf
    return data, nets, mse


def test_neural_channel_reproduces_teacher_on_held_out_runs(trained):
    data, nets, mse = trained
    test = data.test_members
    for loop in ("heading", "speed"):
        opts = data.info["feature_options"][loop]
        ch = NeuralChannel(nets[loop], "fopid", opts)
        ch.reset(int(test.sum()))
        errors = data.errors[loop][test]
        out = np.empty_like(errors)
        for k in range(errors.shape[1]):
            out[:, k] = ch.step(errors[:, k], 0.01)
            # the channel's online features are exactly the recorded ones
            np.testing.assert_allclose(
                ch.last_features, data.features[loop][test][:, k], rtol=0, atol=1e-12
            )
        err = out - data.targets[loop][test]
        # the channel, run sample by sample on held-out errors, scores the trained test MSE
        np.testing.assert_allclose(np.mean(err**2), mse[loop], rtol=1e-9)
        # measured with the default gains of 2026-12-12: 1.6e-7 (heading) and 5.3e-8 (speed) of
        # the target variance, so the bound keeps a margin of more than 6x
        assert np.mean(err**2) < 1e-6 * np.var(data.targets[loop][test])


def test_from_config_and_registry_load_saved_networks(trained, tmp_path):
    _, nets, _ = trained
    nets["heading"].save(tmp_path / "o.json")
    nets["speed"].save(tmp_path / "v.json")
    a = NeuralController(nets["heading"], nets["speed"])
    b = make_controller(
        {
            "name": "nn",
            "orientation": str(tmp_path / "o.json"),
            "velocity": str(tmp_path / "v.json"),
        },
        Vehicle().params,
    )
    ra = simulate(Vehicle(), a, Circle(duration=1.0))
    rb = simulate(Vehicle(), b, Circle(duration=1.0))
    np.testing.assert_array_equal(ra.voltages, rb.voltages)
    with pytest.raises(ConfigError, match="controller.velocity"):
        NeuralController.from_config(orientation=tmp_path / "o.json")


def test_online_updates_never_raise_the_window_error(trained):
    _, nets, _ = trained
    weak = {k: v.copy() for k, v in nets.items()}
    rng = np.random.default_rng(5)
    for net in weak.values():
        net.set_params(net.params + 0.2 * rng.normal(size=net.n_params))
    settings = OnlineLMSettings(window=60, update_period=5, min_samples=20, max_step_norm=0.3)
    ctrl = OnlineNeuralController(
        weak["heading"], weak["speed"], FOPIDController.default("paper"), settings
    )
    simulate(
        Vehicle(),
        ctrl,
        Circle(duration=2.0),
        batch_size=2,
        pose_offset=np.array([[0, 0, 0.1], [0.05, 0, -0.1]]),
    )
    log = ctrl.log_arrays()
    assert len(log["t"]) > 10
    for loop in ("heading", "speed"):
        acc = log[f"{loop}_accepted"]
        before, after = log[f"{loop}_mse_before"], log[f"{loop}_mse_after"]
        assert acc.any()
        assert np.all(after[acc] < before[acc])
        np.testing.assert_array_equal(after[~acc], before[~acc])
    # independent check of one update with MLP's own forward pass
    loop = _OnlineLoop(ctrl.heading, settings, 2)
    loop.features[:] = rng.normal(size=loop.features.shape) * 0.1
    loop.targets[:] = rng.normal(size=loop.targets.shape)
    loop.count = settings.window
    theta = ctrl.heading.params.copy()
    new, row = loop.update(theta)
    for i in range(2):
        net = ctrl.orientation.copy()
        x, y = loop.features[i], loop.targets[i]
        net.set_params(theta[i])
        old = net.performance(x, y)
        net.set_params(new[i])
        assert net.performance(x, y) <= old
        np.testing.assert_allclose(row["mse_before"][i], old, rtol=1e-10)
        assert np.linalg.norm(new[i] - theta[i]) <= settings.max_step_norm * (1 + 1e-12)


def test_closed_loop_jacobian_is_one_batched_run_of_member_simulations(trained):
    _, nets, _ = trained
    ctrl = NeuralController(nets["heading"], nets["speed"])
    problem = ClosedLoopProblem(
        ctrl, Vehicle(), Circle(duration=1.0), duration=1.0, subsample=5, fd_step=1e-6
    )
    theta = ctrl.get_params()
    jac = problem.jacobian(theta)
    assert problem.n_sims == 1 and problem.n_members == theta.size + 1
    strongest = np.argsort(np.linalg.norm(jac, axis=0))[::-1]
    for i in (strongest[0], strongest[1], strongest[theta.size // 2]):
        h = 1e-5 * max(1.0, abs(theta[i]))
        tp, tm = theta.copy(), theta.copy()
        tp[i] += h
        tm[i] -= h
        central = (problem.residuals(tp) - problem.residuals(tm)) / (2 * h)
        np.testing.assert_allclose(jac[:, i], central, rtol=1e-3, atol=1e-4 * np.abs(central).max())
