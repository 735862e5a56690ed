"""Tests of agvtrack.nn.train: trainlm semantics, stop reasons, algorithms, lean memory."""

from __future__ import annotations

import numpy as np
import pytest

from agvtrack.errors import ConfigError
from agvtrack.nn import (
    ALGORITHMS,
    MLP,
    Division,
    Evaluation,
    LMOptions,
    Stop,
    TrainingRecord,
    train,
)


def _teacher(sizes=(3, 4, 1), seed=7):
    net = MLP(list(sizes), seed=seed, input_processing=(), output_processing=())
    net.configured = True
    return net


@pytest.fixture(scope="module")
def problem():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (60, 3))
    teacher = _teacher()
    y = teacher(x)
    student = teacher.copy()
    student.params += 0.05 * rng.standard_normal(student.n_params)
    noisy = y + 0.05 * rng.standard_normal(y.shape)
    return x, y, noisy, teacher, student


@pytest.fixture(scope="module")
def overfit():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (40, 3))
    y = np.sin(3 * x[:, 0]) + 0.3 * rng.standard_normal(40)
    return x, y


def test_lm_reaches_exact_fit_of_a_same_architecture_target(problem):
    x, y, _, _, student = problem
    net, rec = train(
        student,
        x,
        y,
        stop=Stop(goal=1e-20, min_grad=0.0),
        division=Division(method="none"),
        configure=False,
    )
    assert rec.stop == "Performance goal met."
    assert rec.perf[-1] <= 1e-20
    assert net.performance(x, y) == pytest.approx(rec.best_perf, rel=1e-9)
    assert rec.num_epochs < 30


def test_first_lm_epoch_is_matlabs_update(problem):
    x, y, _, _, student = problem
    net, rec = train(
        student, x, y, stop=Stop(epochs=1), division=Division(method="none"), configure=False
    )
    jac = student.jacobian(x)  # d y / d theta; processing is the identity here
    e = (y - student(x)).ravel()
    n = e.size
    expected = student.params + np.linalg.solve(
        jac.T @ jac / n + 1e-3 * np.eye(student.n_params), jac.T @ e / n
    )
    np.testing.assert_allclose(net.params, expected, rtol=1e-10, atol=1e-13)
    assert rec.mu.tolist() == [1e-3, pytest.approx(1e-4)]
    assert rec.gradient[0] == pytest.approx(np.linalg.norm(student.gradient(x, y)), rel=1e-12)
    assert rec.gradient[0] == pytest.approx(2 * np.linalg.norm(jac.T @ e / n), rel=1e-12)
    assert rec.epoch.tolist() == [0, 1] and rec.num_epochs == 1


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_each_algorithm_decreases_the_error(problem, algorithm):
    x, y, _, _, student = problem
    net, rec = train(
        student,
        x,
        y,
        algorithm,
        stop=Stop(epochs=10),
        division=Division(method="none"),
        configure=False,
    )
    first_order = algorithm in ("gd", "gdm", "gda", "gdx", "adam")
    # ten first-order steps of size 0.01 (0.001 for Adam) lower the MSE by a quarter or more
    # (measured: to 0.46-0.73 of the start); the second-order methods by over 90 %
    assert rec.best_perf < (0.8 if first_order else 0.1) * rec.perf[0]
    assert net.performance(x, y) == pytest.approx(rec.best_perf, rel=1e-9)
    assert rec.perf[rec.best_epoch] == rec.best_perf


@pytest.mark.parametrize("algorithm", ["gd", "gdm", "adam"])
def test_first_first_order_epoch_is_the_textbook_update(problem, algorithm):
    # traingd: theta - lr g; traingdm from zero velocity: theta - (1 - mc) lr g; Adam's first
    # bias-corrected step: theta - lr g / (|g| + eps)
    x, y, _, _, student = problem
    net, _ = train(
        student,
        x,
        y,
        algorithm,
        stop=Stop(epochs=1),
        division=Division(method="none"),
        configure=False,
    )
    g = student.gradient(x, y)
    step = {"gd": 0.01 * g, "gdm": 0.1 * 0.01 * g, "adam": 1e-3 * g / (np.abs(g) + 1e-8)}
    np.testing.assert_allclose(net.params, student.params - step[algorithm], rtol=1e-12, atol=1e-15)


def test_stop_epochs_and_check_order(problem):
    x, y, _, _, student = problem
    _, rec = train(
        student,
        x,
        y,
        stop=Stop(epochs=3, min_grad=0.0),
        division=Division(method="none"),
        configure=False,
    )
    assert rec.stop == "Maximum epoch reached." and rec.epoch.tolist() == [0, 1, 2, 3]
    _, rec = train(
        student,
        x,
        y,
        stop=Stop(epochs=0, min_grad=1e9),
        division=Division(method="none"),
        configure=False,
    )
    assert rec.stop == "Maximum epoch reached."  # epochs is checked before min_grad
    _, rec = train(
        student,
        x,
        y,
        stop=Stop(epochs=0, goal=1e9),
        division=Division(method="none"),
        configure=False,
    )
    assert rec.stop == "Performance goal met."  # goal first of all


def test_stop_time_min_grad_and_user(problem):
    x, y, _, _, student = problem
    _, rec = train(
        student, x, y, stop=Stop(time=0.0), division=Division(method="none"), configure=False
    )
    assert rec.stop == "Maximum time elapsed." and rec.num_epochs == 0
    _, rec = train(
        student, x, y, stop=Stop(min_grad=1e9), division=Division(method="none"), configure=False
    )
    assert rec.stop == "Minimum gradient reached." and rec.num_epochs == 0
    _, rec = train(
        student,
        x,
        y,
        division=Division(method="none"),
        configure=False,
        progress=lambda r: r["epoch"] == 2,
    )
    assert rec.stop == "User stop." and rec.num_epochs == 2


def test_stop_mu_max_at_the_noisy_least_squares_minimum(problem):
    x, _, noisy, teacher, _ = problem
    _, rec = train(
        teacher,
        x,
        noisy,
        stop=Stop(min_grad=0.0, epochs=400),
        division=Division(method="none"),
        configure=False,
    )
    assert rec.stop == "Maximum MU reached."
    assert rec.mu[-1] >= 1e10
    # the last epoch found no decrease: the weights and performance did not change
    assert rec.perf[-1] == rec.perf[-2]


def test_validation_stop_returns_best_validation_network(overfit):
    x, y = overfit
    net, rec = train(MLP([3, 15, 1], seed=1), x, y, division=Division(seed=1))
    assert rec.stop == "Validation stop."
    assert rec.stop_message == (
        "Stopped: validation performance did not improve for 6 epochs in a row."
    )
    assert rec.val_fail[-1] == 6
    assert rec.best_epoch == rec.num_epochs - 6
    assert rec.vperf[-1] > rec.best_vperf
    val = rec.val_ind
    assert net.performance(x[val], y[val]) == pytest.approx(rec.best_vperf, rel=1e-10)
    assert net.performance(x[rec.test_ind], y[rec.test_ind]) == pytest.approx(
        rec.best_tperf, rel=1e-10
    )
    assert (rec.train_ind.size, rec.val_ind.size, rec.test_ind.size) == (28, 6, 6)


def test_seeded_training_is_reproducible(overfit):
    x, y = overfit
    a, ra = train(MLP([3, 5, 1], seed=2), x, y, stop=Stop(epochs=15), division=Division(seed=4))
    b, rb = train(MLP([3, 5, 1], seed=2), x, y, stop=Stop(epochs=15), division=Division(seed=4))
    np.testing.assert_array_equal(a.params, b.params)
    np.testing.assert_array_equal(ra.perf, rb.perf)
    np.testing.assert_array_equal(ra.val_ind, rb.val_ind)
    _, rc = train(MLP([3, 5, 1], seed=2), x, y, stop=Stop(epochs=15), division=Division(seed=5))
    assert not np.array_equal(rc.val_ind, ra.val_ind)


@pytest.mark.parametrize("algorithm", ["lm", "br", "gd"])
def test_lean_memory_takes_the_same_steps_as_full(overfit, algorithm):
    x, y = overfit
    full_net, full = train(
        MLP([3, 5, 1], seed=2), x, y, algorithm, stop=Stop(epochs=8), division=Division(seed=1)
    )
    lean_net, lean = train(
        MLP([3, 5, 1], seed=2),
        x,
        y,
        algorithm,
        stop=Stop(epochs=8),
        division=Division(seed=1),
        evaluation=Evaluation(memory="lean", block_size=7),
    )
    np.testing.assert_allclose(lean_net.params, full_net.params, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(lean.perf, full.perf, rtol=1e-9)
    np.testing.assert_array_equal(lean.mu, full.mu)


def test_performance_units_and_both_mses_recorded(overfit):
    x, y = overfit
    y = 10.0 * y + 3.0
    net, rec = train(
        MLP([3, 4, 1], seed=2), x, y, stop=Stop(epochs=3), division=Division(method="none")
    )
    gain = net.output_chain.steps[-1].gain[0]
    assert rec.performance_units == "original"
    np.testing.assert_allclose(rec.perf, rec.perf_original, rtol=1e-14)
    np.testing.assert_allclose(rec.perf_original * gain**2, rec.perf_normalized, rtol=1e-12)
    assert rec.perf[-1] == pytest.approx(net.performance(x, y), rel=1e-12)
    _, rec_std = train(
        MLP([3, 4, 1], seed=2),
        x,
        y,
        stop=Stop(epochs=3),
        division=Division(method="none"),
        evaluation=Evaluation(normalization="standard"),
    )
    np.testing.assert_allclose(rec_std.perf, rec_std.perf_normalized, rtol=1e-14)
    # a single output: the two unit systems only rescale mu, so epoch 0 agrees
    assert rec_std.perf[0] == pytest.approx(rec.perf_normalized[0], rel=1e-14)


@pytest.mark.parametrize("algorithm", ["newton", "gauss-newton"])
def test_divergence_is_reported_not_silent(problem, algorithm):
    x, y, _, teacher, _ = problem
    bad = teacher.copy()
    bad.params[:] = 1e200
    net, rec = train(bad, x, y, algorithm, division=Division(method="none"), configure=False)
    assert rec.stop == "Diverged."
    assert "non-finite" in rec.stop_detail
    assert np.all(np.isfinite(net.params))


def test_bayesian_regularisation_estimates(overfit):
    x, y = overfit
    net, rec = train(
        MLP([3, 15, 1], seed=1), x, y, "br", stop=Stop(epochs=60), division=Division(method="none")
    )
    gamma = rec.extra["gamma"]
    assert 0.0 < gamma[-1] < net.n_params
    assert np.all(rec.extra["alpha"] > 0) and np.all(rec.extra["beta"] > 0)
    ssw = float(net.params @ net.params)
    assert rec.extra["ssw"][-1] == pytest.approx(ssw, rel=1e-12)
    lm_net, _ = train(
        MLP([3, 15, 1], seed=1), x, y, "lm", stop=Stop(epochs=60), division=Division(method="none")
    )
    assert ssw < float(lm_net.params @ lm_net.params)


def test_record_round_trip_and_saved_with_network(tmp_path, overfit):
    x, y = overfit
    net, rec = train(MLP([3, 4, 1], seed=2), x, y, stop=Stop(epochs=5), division=Division(seed=0))
    back = TrainingRecord.from_dict(rec.to_dict())
    for name in ("perf", "vperf", "tperf", "mu", "gradient", "time"):
        np.testing.assert_array_equal(getattr(back, name), getattr(rec, name))
    assert back.stop == rec.stop and back.best_epoch == rec.best_epoch
    net.save(tmp_path / "n.json")
    loaded = MLP.load(tmp_path / "n.json")
    np.testing.assert_array_equal(loaded.training_record.val_ind, rec.val_ind)
    assert loaded.training_record.num_epochs == 5


def test_bad_options_raise_config_errors(overfit):
    x, y = overfit
    net = MLP([3, 4, 1])
    with pytest.raises(ConfigError, match="algorithm: got 'sgd'"):
        train(net, x, y, "sgd")
    with pytest.raises(ConfigError, match="division"):
        train(net, x, y, division=Division(method="halves"))
    with pytest.raises(ConfigError, match="epochs"):
        train(net, x, y, stop=Stop(epochs=-1))
    with pytest.raises(ConfigError, match="mu_dec"):
        train(net, x, y, options=LMOptions(mu_dec=2.0))
    with pytest.raises(ValueError, match="Y: got shape"):
        train(net, x, y[:-1])
    assert not net.configured  # train works on a copy


# ---------------------------------------------------------------------- damping rules, geodesic
LM_VARIANTS = [
    {"damping": "delayed"},
    {"damping": "nielsen"},
    {"damping": "matlab", "geodesic": True},
    {"damping": "delayed", "geodesic": True},
    {"damping": "nielsen", "geodesic": True},
]


def _variant_id(options):
    return options["damping"] + ("-geodesic" if options.get("geodesic") else "")


@pytest.mark.parametrize("options", LM_VARIANTS, ids=_variant_id)
def test_lm_variants_reach_an_exact_fit(problem, options):
    x, y, _, _, student = problem
    net, rec = train(
        student,
        x,
        y,
        stop=Stop(goal=1e-20, min_grad=0.0),
        division=Division(method="none"),
        configure=False,
        options=LMOptions(**options),
    )
    assert rec.stop == "Performance goal met."
    assert rec.perf[-1] <= 1e-20 and rec.num_epochs < 40
    assert net.performance(x, y) == pytest.approx(rec.best_perf, rel=1e-9)
    assert np.all(np.diff(rec.perf) < 0)  # every epoch took a step that lowered the MSE
    assert rec.parameters["damping"] == options["damping"]


def test_delayed_damping_divides_by_three_and_doubles(problem):
    x, _, noisy, teacher, _ = problem
    _, rec = train(
        teacher,
        x,
        noisy,
        stop=Stop(epochs=30),
        options=LMOptions(damping="delayed"),
        division=Division(method="none"),
        configure=False,
    )
    ratios = rec.mu[1:] / rec.mu[:-1]
    # each epoch: k rejected trials (×2 each), then one accepted (÷3)
    k = np.log2(ratios * 3.0)
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)
    assert np.round(k).min() >= 0 and np.round(k).max() >= 1 and rec.mu[0] == 1e-3
    # honest count: k + 1 trial evaluations in each epoch
    np.testing.assert_array_equal(np.diff(rec.extra["nfev"]), np.round(k) + 1)
    assert rec.parameters["mu_dec"] == pytest.approx(1 / 3) and rec.parameters["mu_inc"] == 2.0


def test_first_geodesic_epoch_is_velocity_plus_half_acceleration(problem):
    x, y, _, _, student = problem
    h = 0.1
    net, rec = train(
        student,
        x,
        y,
        stop=Stop(epochs=1),
        options=LMOptions(geodesic=True, geodesic_alpha=np.inf),
        division=Division(method="none"),
        configure=False,
    )
    jac = student.jacobian(x)  # d y / d theta (identity processing)
    e = (y - student(x)).ravel()
    n = e.size
    lhs = jac.T @ jac / n + 1e-3 * np.eye(student.n_params)
    v = np.linalg.solve(lhs, jac.T @ e / n)
    probe = student.copy()
    probe.set_params(student.params + h * v)
    e_h = (y - probe(x)).ravel()
    r_vv = (2.0 / h) * ((e_h - e) / h + jac @ v)  # d e / d theta = −jac
    a = np.linalg.solve(lhs, jac.T @ r_vv / n)
    np.testing.assert_allclose(net.params, student.params + v + 0.5 * a, rtol=1e-8, atol=1e-12)
    assert 0 < 2 * np.linalg.norm(a) / np.linalg.norm(v) < 0.75  # the default α accepts it
    assert rec.extra["nfev"].tolist() == [0, 2]  # one probe, one trial


def test_tiny_geodesic_alpha_rejects_every_trial(problem):
    x, y, _, _, student = problem
    net, rec = train(
        student,
        x,
        y,
        options=LMOptions(geodesic=True, geodesic_alpha=1e-300),
        division=Division(method="none"),
        configure=False,
    )
    # every acceleration fails 2‖a‖/‖v‖ <= α: each trial is rejected without evaluating it and
    # μ grows ×10 from 1e-3 past mu_max = 1e10 (14 values of μ, one probe each)
    assert rec.stop == "Maximum MU reached." and rec.num_epochs == 1
    assert rec.mu[-1] > 1e10 and rec.extra["nfev"].tolist() == [0, 14]
    np.testing.assert_array_equal(net.params, student.params)
    assert rec.perf[1] == rec.perf[0]


@pytest.mark.parametrize(
    "options",
    [{"damping": "delayed", "geodesic": True}, {"damping": "nielsen"}],
    ids=_variant_id,
)
def test_lean_memory_agrees_with_full_for_the_variants(overfit, options):
    x, y = overfit
    full_net, full = train(
        MLP([3, 5, 1], seed=2),
        x,
        y,
        stop=Stop(epochs=8),
        options=LMOptions(**options),
        division=Division(seed=1),
    )
    lean_net, lean = train(
        MLP([3, 5, 1], seed=2),
        x,
        y,
        stop=Stop(epochs=8),
        options=LMOptions(**options),
        division=Division(seed=1),
        evaluation=Evaluation(memory="lean", block_size=7),
    )
    np.testing.assert_allclose(lean_net.params, full_net.params, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(lean.perf, full.perf, rtol=1e-9)
    np.testing.assert_allclose(lean.mu, full.mu, rtol=1e-12)
    np.testing.assert_array_equal(lean.extra["nfev"], full.extra["nfev"])


def test_bad_damping_options_raise_config_errors(overfit):
    x, y = overfit
    net = MLP([3, 4, 1])
    with pytest.raises(ConfigError, match="damping: got 'fast'"):
        train(net, x, y, options=LMOptions(damping="fast"))
    with pytest.raises(ConfigError, match="mu_inc/mu_dec"):
        train(net, x, y, options=LMOptions(damping="nielsen", mu_inc=3.0))
    with pytest.raises(ConfigError, match="damping"):
        train(net, x, y, "br", options=LMOptions(damping="delayed"))
    with pytest.raises(ConfigError, match="^options: got LMOptions"):
        train(net, x, y, "gd", options=LMOptions(geodesic=True))  # another family's options
    with pytest.raises(ConfigError, match="^options.geodesic: got"):
        train(net, x, y, "gd", options={"geodesic": True})  # unknown to GDOptions
    with pytest.raises(ConfigError, match="geodesic_alpha"):
        train(net, x, y, options=LMOptions(geodesic=True, geodesic_alpha=0.0))


@pytest.mark.slow
def test_cli_damping_and_geodesic_options(tmp_path, overfit):
    import json

    from typer.testing import CliRunner

    from agvtrack.cli import app

    x, y = overfit
    data = tmp_path / "d.csv"
    rows = ["x1,x2,x3,y"] + [
        f"{a!r},{b!r},{c!r},{t!r}" for (a, b, c), t in zip(x.tolist(), y.tolist(), strict=True)
    ]
    data.write_text("\n".join(rows) + "\n")
    base = ["train", "--data", str(data), "--inputs", "x1,x2,x3", "--targets", "y"]
    base += ["--hidden", "4", "--epochs", "5", "--seed", "3"]
    runner = CliRunner()
    out = tmp_path / "run"
    result = runner.invoke(app, [*base, "--damping", "delayed", "--geodesic", "--out", str(out)])
    assert result.exit_code == 0, result.output
    record = json.loads((out / "record.json").read_text())["record"]
    assert record["parameters"]["damping"] == "delayed" and record["parameters"]["geodesic"]
    net, rec = train(
        MLP([3, 4, 1], seed=3),
        x,
        y,
        stop=Stop(epochs=5),
        options=LMOptions(damping="delayed", geodesic=True),
        division=Division(seed=3),
    )
    np.testing.assert_allclose(record["perf"], rec.perf, rtol=1e-12)
    bad = runner.invoke(app, [*base, "--damping", "fast", "--out", str(tmp_path / "bad")])
    assert bad.exit_code == 2 and "--damping" in bad.output and "nielsen" in bad.output


# ---------------------------------------------------------------------- reused work, same bits
def _plain_passes(monkeypatch):
    """Make training evaluate every forward pass afresh (no buffers, no reuse)."""
    from agvtrack.nn import network, objective

    monkeypatch.setattr(
        network._ForwardBuffers, "forward", lambda self, net, xp, theta: net._forward(xp, theta)
    )
    monkeypatch.setattr(
        objective.Objective,
        "_train_forward",
        lambda self, theta: self.net._forward(self.sets[0][0], theta),
    )


@pytest.mark.parametrize(
    "options",
    [
        ({}, "full"),
        ({"damping": "delayed", "geodesic": True}, "full"),
        ({"damping": "nielsen"}, "lean"),
    ],
    ids=["trainlm", "delayed-geodesic", "nielsen-lean"],
)
def test_buffered_and_reused_passes_give_the_same_bits(monkeypatch, options):
    options, memory = options
    # training keeps forward passes in preallocated buffers and reuses an accepted trial's pass
    # for the Jacobian: none of it may change a bit
    rng = np.random.default_rng(3)
    x = rng.uniform(-1, 1, (300, 3))
    y = np.sin(x[:, 0]) + 0.5 * x[:, 1] * x[:, 2]
    kwargs = {
        "stop": Stop(epochs=25),
        "options": LMOptions(**options),
        "evaluation": Evaluation(memory=memory, block_size=64),
    }
    fast = [
        train(MLP([3, 7, 1], seed=s), x, y, division=Division(seed=s), **kwargs) for s in range(5)
    ]
    with monkeypatch.context() as patch:
        _plain_passes(patch)
        plain = [
            train(MLP([3, 7, 1], seed=s), x, y, division=Division(seed=s), **kwargs)
            for s in range(5)
        ]
    for (net_a, rec_a), (net_b, rec_b) in zip(fast, plain, strict=True):
        np.testing.assert_array_equal(net_a.params, net_b.params)
        for column in ("perf", "vperf", "tperf", "mu", "gradient", "val_fail"):
            np.testing.assert_array_equal(getattr(rec_a, column), getattr(rec_b, column))
        np.testing.assert_array_equal(rec_a.extra["nfev"], rec_b.extra["nfev"])
        assert rec_a.stop == rec_b.stop and rec_a.best_epoch == rec_b.best_epoch


def test_progress_callback_receives_every_record_row(problem):
    # the row of the stopping epoch too: a progress bar would otherwise show the values of the
    # epoch before, and a run stopped at epoch 0 would never call back at all
    x, y, _, _, student = problem
    for options in ({"epochs": 3, "min_grad": 0.0}, {"epochs": 0}, {"goal": 1e9}):
        rows = []
        _, rec = train(
            student,
            x,
            y,
            division=Division(method="none"),
            configure=False,
            progress=rows.append,
            stop=Stop(**options),
        )
        assert [r["epoch"] for r in rows] == rec.epoch.tolist()
        assert [r["perf"] for r in rows] == rec.perf.tolist()


def test_ratios_must_be_three_numbers(overfit):
    # (train, val) alone would silently keep test_ratio = 0.15 and give a 70/17/13 split
    x, y = overfit
    for division in ("random", "block"):
        for ratios in ((0.8, 0.2), (0.7, 0.1, 0.1, 0.1)):
            with pytest.raises(ConfigError, match="ratios: got"):
                train(
                    MLP([3, 4, 1], seed=0),
                    x,
                    y,
                    stop=Stop(epochs=1),
                    division=Division(method=division, ratios=ratios),
                )


def test_infinite_options_survive_the_json_round_trip(tmp_path, overfit):
    x, y = overfit
    net, rec = train(
        MLP([3, 4, 1], seed=2), x, y, "br", stop=Stop(epochs=2), division=Division(seed=0)
    )
    assert rec.parameters["time"] == np.inf and rec.parameters["max_fail"] == np.inf
    net.save(tmp_path / "n.json")
    back = MLP.load(tmp_path / "n.json").training_record.parameters
    assert back == rec.parameters
    assert isinstance(back["time"], float) and isinstance(back["max_fail"], float)


def test_every_matlab_stop_string_has_a_sentence_and_survives_a_record_without_settings():
    from agvtrack.nn.record import STOP_REASONS, STOP_SENTENCES, stop_sentence

    assert set(STOP_SENTENCES) == set(STOP_REASONS)
    settings = {"epochs": 1000, "goal": 1e-5, "max_fail": 6.0, "min_grad": 1e-7, "mu_max": 1e10}
    settings["time"] = 30.0
    for key, matlab in STOP_REASONS.items():
        with_numbers, without = stop_sentence(matlab, settings), stop_sentence(matlab)
        assert with_numbers.startswith("Stopped") and with_numbers.endswith("."), key
        assert without.startswith("Stopped") and "{" not in without and "(" not in without, key
    assert stop_sentence("Performance goal met.", settings).endswith("goal (1e-5).")
    assert stop_sentence("Maximum epoch reached.", settings).endswith("epochs (1000) was reached.")
    assert stop_sentence("something else") == "something else"
